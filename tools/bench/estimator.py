"""Estimator benchmark: per-update time and sustained event rate, side by side with the reference.

Usage:
    python tools/bench/estimator.py [--duration S] [--seed K] [--no-append]
    python tools/bench/estimator.py --rates [0.2 1 2 3 5] [--duration S] [--seed K] [--no-append]

Simulates an indoor and an outdoor scene, then runs the incremental estimator and the paper-faithful
reference (everything rebuilt each window, KD-tree clustering, a fresh Bezier QP solved by OSQP every
time, as the paper does) over the same updates, in alternating blocks. Alternating puts both under the
same machine load, so their ratio means something on a shared machine. A third run replays the outdoor
events three times faster (a busier scene) for the sustained rate. Prints a markdown table and appends
it to docs/benchmarks.md with the machine and the command. Pinned to one thread: the targets are for
one core.

--rates measures update time against event rate over fine ground (1/f texture to the pixel, the
hard case): one fine-ground flight, its events thinned at random (or sped up, then thinned) to each
rate, the pencil detector, the rules detector and the paper-faithful reference side by side.

Each scene is measured in a fresh process, as the estimator runs in flight (its own worker process).
Measured in the process that had just simulated the scene (300 MB of renders allocated and freed),
both ran 10-17 % slower (same events, same code, 2 s outdoor: 0.84-0.86 against 0.74-0.76 ms, the
reference 4.1-4.3 against 3.7-3.8 ms; the ratio within run-to-run noise); --same-process measures so.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import multiprocessing  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from record import append_section  # noqa: E402

from cableflight.config import Config  # noqa: E402
from cableflight.estimation.attitude import AttitudeTrack  # noqa: E402
from cableflight.estimation.offline import StageClock, iter_updates  # noqa: E402
from cableflight.estimation.pipeline import CableEstimator  # noqa: E402
from cableflight.estimation.reference import reference_estimator  # noqa: E402
from cableflight.events.types import EventArray  # noqa: E402
from cableflight.sim.scenes import OutdoorVariant, SimulatedScene, make_scene, simulate  # noqa: E402

# Updates run in alternating blocks this long (0.1 s of events): both estimators see the same machine
# load, and each keeps its own data in the cache between its updates, as the estimator does in its own
# process in flight. Alternating update by update put the reference's 4 ms of work over 40 000 events
# between every two fast updates: the fast path measured 10 % slower (1.01-1.04 against 0.90-0.93 ms).
BLOCK = 20


def _speed_up(scene: SimulatedScene, factor: int) -> tuple[EventArray, np.ndarray]:
    """The same events and attitude times replayed `factor` times faster."""
    events = scene.events.copy()
    events["t"] = events["t"] // factor
    return events, scene.t_us // factor


def _measure(events: EventArray, t_us: np.ndarray, attitude: np.ndarray, config: Config,
             same_process: bool, rules_too: bool = False) -> dict[str, dict[str, float]]:
    """_run over these events, in a fresh process unless same_process."""
    if same_process:
        return _run(events, AttitudeTrack.from_samples(t_us, *attitude.T), config, rules_too)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.npz"
        np.savez(path, events=events, t_us=t_us, attitude=attitude)
        with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
            return pool.submit(_run_saved, str(path), config.model_dump_json(), rules_too).result()


def _run_saved(path: str, config_json: str, rules_too: bool) -> dict[str, dict[str, float]]:
    """_run over a scene saved by _measure (in the fresh process)."""
    data = np.load(path)
    track = AttitudeTrack.from_samples(data["t_us"], *data["attitude"].T)
    return _run(data["events"], track, Config.model_validate_json(config_json), rules_too)


def _at_rate(scene: SimulatedScene, rate: float, rng: np.random.Generator) -> tuple[EventArray, np.ndarray]:
    """The scene's events at about `rate` events/s: sped up by a whole factor if it has fewer, then
    thinned at random."""
    natural = scene.events.shape[0] / ((int(scene.t_us[-1]) - int(scene.t_us[0])) / 1e6)
    factor = max(1, int(np.ceil(rate / natural)))
    events, t_us = _speed_up(scene, factor) if factor > 1 else (scene.events, scene.t_us)
    keep = rng.random(events.shape[0]) < rate / (natural * factor)
    return events[keep], t_us


def _rates_table(results: dict[float, dict[str, dict[str, float]]]) -> str:
    head = (
        "| events/s | pencil median / p99 (ms) | rules median / p99 (ms) | reference median / p99 (ms) | "
        "reference / pencil | rules / pencil |\n|---|---|---|---|---|---|\n"
    )
    rows = []
    for rate, r in results.items():
        f, rules, ref = r["fast"], r["rules"], r["reference"]
        rows.append(
            f"| {f['events_per_s'] / 1e6:.2f} M (asked {rate / 1e6:g} M) | {f['median_us'] / 1e3:.3f} / "
            f"{f['p99_us'] / 1e3:.3f} | {rules['median_us'] / 1e3:.3f} / {rules['p99_us'] / 1e3:.3f} | "
            f"{ref['median_us'] / 1e3:.3f} / {ref['p99_us'] / 1e3:.3f} | {ref['median_us'] / f['median_us']:.1f}x | "
            f"{rules['median_us'] / f['median_us']:.1f}x |"
        )
    return head + "\n".join(rows) + "\n"


def _rates(args: argparse.Namespace) -> int:
    """Update time against event rate over fine ground (see the module's docstring)."""
    spec = make_scene("outdoor", args.seed, OutdoorVariant(ground="fine"))
    spec = dataclasses.replace(spec, config=spec.config.with_detector("pencil"))
    scene = simulate(spec, args.duration, args.seed)
    rng = np.random.default_rng(args.seed)
    results = {}
    for rate in args.rates:
        events, t_us = _at_rate(scene, rate * 1e6, rng)
        results[rate * 1e6] = _measure(events, t_us, scene.attitude, scene.config, args.same_process, rules_too=True)
    table = _rates_table(results)
    print(table)
    if not args.no_append:
        append_section("benchmarks.md", "Estimator against event rate, fine ground",
                       "One thread; updates every 5 ms; the three in alternating blocks of 20 updates, a fresh "
                       f"process per rate; outdoor seed {args.seed}, ground 'fine', {args.duration:g} s.", table)
    return 0


def _estimators(config: Config, rules_too: bool) -> dict[str, object]:
    """The estimator as configured, the reference, and with rules_too the rules detector as well."""
    out: dict[str, object] = {"fast": CableEstimator(config), "reference": reference_estimator(config)}
    if rules_too:
        out["rules"] = CableEstimator(config.with_detector("rules"))
    return out


def _run(events: EventArray, track: AttitudeTrack, config: Config, rules_too: bool = False
         ) -> dict[str, dict[str, float]]:
    estimators = _estimators(config, rules_too)
    clocks = {name: StageClock() for name in estimators}
    updates = list(iter_updates(events, CableEstimator(config).update_period_us))
    for lo in range(0, len(updates), BLOCK):
        for name, est in estimators.items():
            for t_now, batch in updates[lo : lo + BLOCK]:
                clocks[name].start()
                est.update(batch, t_now, track, clocks[name])  # type: ignore[attr-defined]
                clocks[name].stop()
    span_s = (int(events["t"][-1]) - int(events["t"][0])) / 1e6
    out: dict[str, dict[str, float]] = {}
    for name, clock in clocks.items():
        total = np.asarray(clock.samples["total"])
        stages = [s for s in ("window", "polarity_filter", "clustering", "line_fit") if s in clock.samples]
        cloud = sum(np.asarray(clock.samples[s]) for s in stages)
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
    parser.add_argument("--same-process", action="store_true",
                        help="measure in the process that simulated the scenes, not a fresh one")
    parser.add_argument("--rates", type=float, nargs="*", metavar="MEV_S",
                        help="update time against event rate over fine ground (default 0.2 1 2 3 5 Mev/s)")
    args = parser.parse_args()
    if args.rates is not None:
        args.rates = args.rates or [0.2, 1.0, 2.0, 3.0, 5.0]
        return _rates(args)
    results: dict[str, dict[str, dict[str, float]]] = {}
    for name in ("indoor", "outdoor"):
        scene = simulate(make_scene(name, args.seed), args.duration, args.seed)
        results[name] = _measure(scene.events, scene.t_us, scene.attitude, scene.config, args.same_process)
        if name == "outdoor":
            events, t_us = _speed_up(scene, 3)
            results["outdoor x3 (busier)"] = _measure(events, t_us, scene.attitude, scene.config, args.same_process)
    table = _table(results)
    print(table)
    if not args.no_append:
        where = "the simulating process" if args.same_process else "a fresh process per scene"
        append_section("benchmarks.md", "Estimator",
                       "One thread; updates every 5 ms; fast and reference in alternating blocks of 20 updates, "
                       f"in {where}.", table)
    return 0


if __name__ == "__main__":
    t0 = time.perf_counter()
    code = main()
    print(f"(took {time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    raise SystemExit(code)
