"""Estimator benchmark: per-update time and sustained event rate, side by side with the reference.

Usage:
    python tools/bench/estimator.py [--duration S] [--seed K] [--no-append]

Simulates an indoor and an outdoor scene, then runs the incremental estimator and the paper-faithful
reference (everything rebuilt each window, KD-tree clustering, a fresh Bezier QP solved by OSQP every
time, as the paper does) over the same updates, in alternating blocks. Alternating puts both under the
same machine load, so their ratio means something on a shared machine. A third run replays the outdoor
events three times faster (a busier scene) for the sustained rate. Prints a markdown table and appends
it to docs/benchmarks.md with the machine and the command. Pinned to one thread: the targets are for
one core.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from record import append_section  # noqa: E402

from cableflight.estimation.attitude import AttitudeTrack  # noqa: E402
from cableflight.estimation.offline import StageClock, iter_updates  # noqa: E402
from cableflight.estimation.pipeline import CableEstimator  # noqa: E402
from cableflight.estimation.reference import reference_estimator  # noqa: E402
from cableflight.events.types import EventArray  # noqa: E402
from cableflight.sim.scenes import SimulatedScene, make_scene, simulate  # noqa: E402

# Updates run in alternating blocks this long (0.1 s of events): both estimators see the same machine
# load, and each keeps its own data in the cache between its updates, as the estimator does in its own
# process in flight. Alternating update by update put the reference's 4 ms of work over 40 000 events
# between every two fast updates: the fast path measured 10 % slower (1.01-1.04 against 0.90-0.93 ms).
BLOCK = 20


def _speed_up(scene: SimulatedScene, factor: int) -> tuple[EventArray, AttitudeTrack]:
    """The same events and attitude replayed `factor` times faster."""
    events = scene.events.copy()
    events["t"] = events["t"] // factor
    track = AttitudeTrack.from_samples(scene.t_us // factor, *scene.attitude.T)
    return events, track


def _run(events: EventArray, track: AttitudeTrack, config: object) -> dict[str, dict[str, float]]:
    fast, ref = CableEstimator(config), reference_estimator(config)  # type: ignore[arg-type]
    clocks = {"fast": StageClock(), "reference": StageClock()}
    updates = list(iter_updates(events, fast.update_period_us))
    for lo in range(0, len(updates), BLOCK):
        for name, est in (("fast", fast), ("reference", ref)):
            for t_now, batch in updates[lo : lo + BLOCK]:
                clocks[name].start()
                est.update(batch, t_now, track, clocks[name])
                clocks[name].stop()
    span_s = (int(events["t"][-1]) - int(events["t"][0])) / 1e6
    out: dict[str, dict[str, float]] = {}
    for name, clock in clocks.items():
        total = np.asarray(clock.samples["total"])
        cloud = sum(np.asarray(clock.samples[s]) for s in ("window", "polarity_filter", "clustering", "line_fit"))
        bezier = np.asarray(clock.samples.get("bezier", [np.nan]))
        out[name] = {
            "median_us": float(np.median(total)),
            "p99_us": float(np.percentile(total, 99)),
            "cloud_median_us": float(np.median(cloud)),
            "bezier_median_us": float(np.median(bezier)),
            "events_per_s": events.shape[0] / span_s,
            "sustained_ev_s": events.shape[0] / (total.sum() / 1e6),
        }
    return out


def _table(results: dict[str, dict[str, dict[str, float]]]) -> str:
    head = (
        "| scene | events/s | update median / p99 (ms) | reference median / p99 (ms) | ratio | "
        "point cloud (ms) fast / ref | Bezier (ms) fast / ref | sustained (Mev/s) |\n"
        "|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for scene, r in results.items():
        f, ref = r["fast"], r["reference"]
        rows.append(
            f"| {scene} | {f['events_per_s'] / 1e6:.2f} M | {f['median_us'] / 1e3:.3f} / {f['p99_us'] / 1e3:.3f} | "
            f"{ref['median_us'] / 1e3:.3f} / {ref['p99_us'] / 1e3:.3f} | {ref['median_us'] / f['median_us']:.2f}x | "
            f"{f['cloud_median_us'] / 1e3:.3f} / {ref['cloud_median_us'] / 1e3:.3f} | "
            f"{f['bezier_median_us'] / 1e3:.3f} / {ref['bezier_median_us'] / 1e3:.3f} | "
            f"{f['sustained_ev_s'] / 1e6:.1f} |"
        )
    return head + "\n".join(rows) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-append", action="store_true", help="print only, do not touch docs/benchmarks.md")
    args = parser.parse_args()
    results: dict[str, dict[str, dict[str, float]]] = {}
    for name in ("indoor", "outdoor"):
        scene = simulate(make_scene(name, args.seed), args.duration, args.seed)
        track = AttitudeTrack.from_samples(scene.t_us, *scene.attitude.T)
        results[name] = _run(scene.events, track, scene.config)
        if name == "outdoor":
            events, fast_track = _speed_up(scene, 3)
            results["outdoor x3 (busier)"] = _run(events, fast_track, scene.config)
    table = _table(results)
    print(table)
    if not args.no_append:
        append_section("benchmarks.md", "Estimator",
                       "One thread; updates every 5 ms; fast and reference in alternating blocks of 20 updates.", table)
    return 0


if __name__ == "__main__":
    t0 = time.perf_counter()
    code = main()
    print(f"(took {time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    raise SystemExit(code)
