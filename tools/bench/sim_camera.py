"""The dry run's simulated camera: what a frame costs, rendered and stepped whole or only where it changed.

Usage:
    python tools/bench/sim_camera.py [--frames N] [--no-append]

The dry run's camera (`camera_for` on the dry run's configuration: plain ground, no sun) is driven along a
hover with a swinging cable (5 deg on the 1.7 m cable, its period, the vehicle wobbling 1-2 deg), one frame
every 5 ms as the dry run renders. Two cameras on the same poses, in alternating blocks of 20 frames so both
meet the same machine load: one renders and steps every pixel (what a frame with sky, textured ground or
a sun costs), one only the pixels where the cable and the load are and were (over plain ground). Both must
give the same events; the table has the frame times, their ratio and the events a second. Appends to
docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from record import append_section

from cableflight.sim.camera_process import camera_for
from cableflight.sim.dry_run import dry_run_config
from cableflight.sim.live_camera import LiveCamera

STEP_US = 5000
BLOCK = 20


def _pose(k: int, length_m: float) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                            tuple[float, float, float]]:
    period_s = 2 * math.pi * math.sqrt(length_m / 9.81)
    t = k * STEP_US / 1e6
    a = math.radians(5.0) * math.sin(2 * math.pi * t / period_s)
    attitude = (math.radians(1.0) * math.sin(t * 1.7), math.radians(2.0) * math.cos(t * 1.3), 0.1)
    return (0.01 * k, 0.0, 5.0), attitude, (math.sin(a), 0.2 * math.sin(a), -math.cos(a))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=1200, help="frames per camera (5 ms each)")
    parser.add_argument("--no-append", action="store_true", help="print only, do not touch docs/benchmarks.md")
    args = parser.parse_args()
    if args.frames < 2 * BLOCK:
        print(f"sim_camera.py: --frames must be at least {2 * BLOCK}", file=sys.stderr)
        return 2
    config = dry_run_config()
    whole, changed = camera_for(config, seed=0), camera_for(config, seed=0)
    whole.renderer.is_still = lambda pose: False  # type: ignore[method-assign]
    times: dict[str, list[float]] = {"whole": [], "changed": []}
    events: dict[str, list[np.ndarray]] = {"whole": [], "changed": []}
    cameras: tuple[tuple[str, LiveCamera], ...] = (("whole", whole), ("changed", changed))
    length = config.cable.length_m
    for start in range(0, args.frames, BLOCK):
        for name, camera in cameras if (start // BLOCK) % 2 == 0 else cameras[::-1]:
            for k in range(start, min(start + BLOCK, args.frames)):
                position, attitude, n = _pose(k, length)
                began = time.perf_counter()
                out = camera.step(STEP_US * (k + 1), position, attitude, n)
                times[name].append(time.perf_counter() - began)
                events[name].append(out)
    same = all(len(a) == len(b) and bool(np.all(a == b)) for a, b in zip(events["whole"], events["changed"],
                                                                          strict=True))
    span_s = args.frames * STEP_US / 1e6
    rows = []
    for name in ("whole", "changed"):
        t = np.array(times[name][BLOCK:]) * 1e3
        rate = sum(len(e) for e in events[name]) / span_s
        rows.append(f"| {name} | {np.median(t):.3f} ms | {np.percentile(t, 99):.3f} ms | "
                    f"{200 * np.mean(t) / 1e3:.2f} cores | {rate / 1e3:.0f} k |")
    ratio = np.median(times["whole"][BLOCK:]) / np.median(times["changed"][BLOCK:])
    table = ("| frames | median | p99 | at 200 frames/s | events/s |\n|---|---|---|---|---|\n" + "\n".join(rows)
             + f"\n\nwhole / changed median: {ratio:.2f}x; the same events: {'yes' if same else 'NO'}\n")
    print(table)
    if not args.no_append:
        append_section("benchmarks.md", "Dry run camera: a frame whole or only where it changed",
                       f"{args.frames} frames of 5 ms each, alternating blocks of {BLOCK}; plain ground, a 5 deg "
                       "swing on the 1.7 m cable, the vehicle wobbling 1-2 deg.", table)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
