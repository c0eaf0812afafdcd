"""Estimator accuracy on simulated scenes, several seeds each, against the simulator's ground truth.

Usage:
    python tools/bench/accuracy.py [--duration S] [--seeds 1 2 3] [--scenes indoor outdoor]
                                   [--cache DIR] [--no-append]
    python tools/bench/accuracy.py --matrix [--cells PATTERN ...] [--seeds 101 102]
                                   [--detectors pencil rules] [--cache DIR] [--no-append]

Prints RMSE of each angle and rate and the detection rate per scene and seed (all valid estimates,
warm-up included), and appends the table to docs/accuracy.md with the machine and the command.

Simulating a 4 s outdoor scene takes about 50 s; scoring it takes about 1 s. With --cache DIR each
scene is written there once as an ordinary recording (events.npz, truth.csv, attitude.csv, config.toml,
what `cableflight simulate-events` writes) and read back from it on later runs, through the same path
as `cableflight estimate`: comparing detector changes over 30 seeds then takes seconds, not half an hour.

--matrix scores the scene matrix (matrix.py): ground x height x motion outdoors, the indoor rig, and
scenes with no cable in view, each detector on the same recordings, every cell against its target.
--cells picks cells by shell pattern (`fine-*-cruise`, `indoor`); the whole matrix is hours on two
cores, so keep --cache. The table names the commit each row was scored at.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from matrix import CELLS, run_matrix
from record import append_section

from cableflight.commands import run_estimate
from cableflight.estimation.report import Accuracy, format_accuracy
from cableflight.sim.recording import write_recording
from cableflight.sim.scenes import make_scene, simulate


def _recording(name: str, seed: int, duration_s: float, cache: Path | None, work: Path) -> Path:
    """The directory holding scene `name` at `seed`, simulated and written there unless already cached.
    config.toml is written last, so a directory an interrupted run left without it is simulated again."""
    out = (cache if cache is not None else work) / f"{name}-seed{seed}-{duration_s:g}s"
    if cache is None or not (out / "config.toml").exists():
        write_recording(simulate(make_scene(name, seed), duration_s, seed), out)
    return out


def _score(out: Path) -> tuple[Accuracy, float]:
    """Accuracy of the estimate of one recording, read as `cableflight estimate` reads it, and its event rate."""
    run = run_estimate(out / "events.npz", out / "config.toml", out / "attitude.csv", out / "truth.csv")
    if run.accuracy is None:
        raise SystemExit(f"{out}: no truth to score against")
    t = run.recording.events["t"]
    rate = t.shape[0] / max(float(t[-1] - t[0]) / 1e6, 1e-9) if t.shape[0] else 0.0
    return run.accuracy, rate


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--scenes", nargs="+", choices=("indoor", "outdoor"), default=["indoor", "outdoor"])
    parser.add_argument("--cache", type=Path, help="keep the simulated recordings here and reuse them")
    parser.add_argument("--no-append", action="store_true")
    parser.add_argument("--matrix", action="store_true", help="score the scene matrix (see matrix.py)")
    parser.add_argument("--cells", nargs="+", default=["*"], metavar="PATTERN",
                        help=f"matrix cells by shell pattern, of: {', '.join(CELLS)}")
    parser.add_argument("--detectors", nargs="+", choices=("pencil", "rules"), default=["pencil", "rules"])
    args = parser.parse_args()
    if args.matrix:
        return run_matrix(args.cells, args.seeds, args.detectors, args.duration, args.cache, not args.no_append)
    rows: list[tuple[str, Accuracy]] = []
    rates: list[str] = []
    with tempfile.TemporaryDirectory() as work:
        for name in args.scenes:
            for seed in args.seeds:
                score, rate = _score(_recording(name, seed, args.duration, args.cache, Path(work)))
                rows.append((f"{name} seed {seed}", score))
                rates.append(f"{name} seed {seed}: {rate / 1e6:.2f} Mev/s")
                print(format_accuracy(rows[-1:]).splitlines()[-1], flush=True)
    text = format_accuracy(rows)
    print(text)
    if not args.no_append:
        preamble = f"{args.duration} s per scene, warm-up included. Event rates: {'; '.join(rates)}."
        append_section("accuracy.md", "Accuracy", preamble, f"```\n{text}\n```\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
