"""Estimator accuracy on simulated scenes, several seeds each, against the simulator's ground truth.

Usage:
    python tools/bench/accuracy.py [--duration S] [--seeds 1 2 3] [--no-append]

Prints RMSE of each angle and rate and the detection rate per scene and seed (all valid estimates,
warm-up included), and appends the table to docs/accuracy.md with the machine and the command.
"""

from __future__ import annotations

import argparse

from record import append_section

from cableflight.estimation.attitude import AttitudeTrack
from cableflight.estimation.offline import estimate_recording
from cableflight.estimation.report import TRUTH_HEADER, Accuracy, accuracy, format_accuracy
from cableflight.sim.scenes import make_scene, simulate


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--no-append", action="store_true")
    args = parser.parse_args()
    rows: list[tuple[str, Accuracy]] = []
    rates: list[str] = []
    for name in ("indoor", "outdoor"):
        for seed in args.seeds:
            scene = simulate(make_scene(name, seed), args.duration, seed)
            track = AttitudeTrack.from_samples(scene.t_us, *scene.attitude.T)
            table = estimate_recording(scene.events, scene.config, track)
            truth = dict(zip(TRUTH_HEADER, [scene.t_us / 1e6, *scene.truth.T], strict=True))
            rows.append((f"{name} seed {seed}", accuracy(table, truth)))
            rates.append(f"{name} seed {seed}: {scene.stats['events_per_s'] / 1e6:.2f} Mev/s")
            print(format_accuracy(rows[-1:]).splitlines()[-1], flush=True)
    text = format_accuracy(rows)
    print(text)
    if not args.no_append:
        preamble = f"{args.duration} s per scene, warm-up included. Event rates: {'; '.join(rates)}."
        append_section("accuracy.md", "Accuracy", preamble, f"```\n{text}\n```\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
