"""Estimator accuracy on simulated scenes, several seeds each, against the simulator's ground truth.

Usage:
    python tools/bench/accuracy.py [--duration S] [--seeds 1 2 3] [--scenes indoor outdoor]
                                   [--detectors pencil] [--cache DIR] [--no-append]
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
from functools import partial
from pathlib import Path

from matrix import CELLS, cached_recording, run_matrix, score_recording
from record import append_section

from cableflight.estimation.report import Accuracy, format_accuracy
from cableflight.sim.scenes import make_scene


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
    parser.add_argument("--detectors", nargs="+", choices=("pencil", "rules"),
                        help="each scored on the same recordings (default: both with --matrix, else the config's)")
    args = parser.parse_args()
    if args.matrix:
        return run_matrix(args.cells, args.seeds, args.detectors or ["pencil", "rules"], args.duration, args.cache,
                          not args.no_append)
    rows: list[tuple[str, Accuracy]] = []
    rates: list[str] = []
    with tempfile.TemporaryDirectory() as work:
        for name in args.scenes:
            for seed in args.seeds:
                root = args.cache if args.cache is not None else Path(work)
                recording = cached_recording(name, seed, args.duration, root, partial(make_scene, name))
                for detector in args.detectors or [None]:
                    scored = score_recording(recording, detector)
                    rate = scored.events_per_s
                    rows.append((f"{name} seed {seed}" + (f" {detector}" if detector else ""), scored.accuracy))
                    print(format_accuracy(rows[-1:]).splitlines()[-1], flush=True)
                rates.append(f"{name} seed {seed}: {rate / 1e6:.2f} Mev/s")
    text = format_accuracy(rows)
    print(text)
    if not args.no_append:
        preamble = f"{args.duration} s per scene, warm-up included. Event rates: {'; '.join(rates)}."
        append_section("accuracy.md", "Accuracy", preamble, f"```\n{text}\n```\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
