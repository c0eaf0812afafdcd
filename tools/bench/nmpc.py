"""NMPC benchmark: solve time per control step for each back-end, closed loop against the plant.

Usage:
    python tools/bench/nmpc.py [--duration S] [--horizons 20 40] [--json FILE] [--no-acados] [--no-append]

For each horizon (N intervals over 2 s), every back-end flies its own copy of the truthful plant from rest
with the cable at 10 deg to a reference 5 m away, at 50 Hz, fed the true state. The loops run interleaved,
one control step each in turn, so all back-ends see the same machine load and their ratios mean something
on a shared machine. Reports median, p99 and max solve time, the closed-loop cost (the stage cost of
Eq. 14 summed along the flown trajectory) and both relative to IPOPT. acados (PyPI comma-deps-acados)
runs the same OCP in its own Python 3.12 venv (tools/bench/acados_peer.py), its bundled CasADi clashing
with ours in one process. Appends the table to docs/benchmarks.md; --json writes
{backend: {N: {median_ms, p99_ms, max_ms, closed_loop_cost}}}. Pinned to one thread.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from record import ROOT, append_section  # noqa: E402

from cableflight.config import CableConfig, Config  # noqa: E402
from cableflight.control.nmpc import SolverOptions, make_nmpc  # noqa: E402
from cableflight.control.ocp import OcpSpec, spec_from_config  # noqa: E402
from cableflight.sim.closed_loop import ClosedLoop, ClosedLoopRun, Waypoint  # noqa: E402
from cableflight.sim.feedback import FEEDBACK_MODELS  # noqa: E402
from cableflight.sim.plant import Plant, PlantParams, PlantState  # noqa: E402

BACKENDS = ("rti", "rti-hpipm", "ipopt")
CONTROL_PERIOD_S = 0.02
STEP_M = 5.0
CABLE_START_DEG = 10.0


def spec_for(intervals: int) -> OcpSpec:
    base = spec_from_config(Config(cable=CableConfig(length_m=3.8)))
    return replace(base, intervals=intervals, dt_s=2.0 / intervals)


def fresh_loop(backend: str, spec: OcpSpec) -> ClosedLoop:
    controller = make_nmpc(backend, spec, SolverOptions(compile=True))
    plant = Plant(PlantParams(), PlantState.at_rest([0.0, 0.0, 10.0], theta_L_rad=np.radians(CABLE_START_DEG)))
    return ClosedLoop(controller, plant, [Waypoint((STEP_M, 0.0, 10.0))], CONTROL_PERIOD_S, FEEDBACK_MODELS["truth"])


def run_interleaved(intervals: int, duration_s: float) -> dict[str, ClosedLoopRun]:
    spec = spec_for(intervals)
    started = time.perf_counter()
    loops = {name: fresh_loop(name, spec) for name in BACKENDS}
    print(f"N = {intervals}: set up (compiling on a first run) in {time.perf_counter() - started:.1f} s",
          file=sys.stderr)
    for _ in range(round(duration_s / CONTROL_PERIOD_S)):
        for loop in loops.values():
            loop.step()
    return {name: loop.run for name, loop in loops.items()}


def summary(run: ClosedLoopRun) -> dict[str, float]:
    t = np.asarray(run.solve_times_s) * 1e3
    return {"median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)), "max_ms": float(t.max()),
            "closed_loop_cost": run.cost, "failures": run.failures,
            "max_swing_deg": float(run.swing_deg().max())}


def acados_peer(horizons: list[int], duration_s: float) -> dict[str, dict[str, float]] | None:
    """Run tools/bench/acados_peer.py in its own venv; None (with the reason on stderr) if it cannot run."""
    script = Path(__file__).with_name("acados_peer.py")
    try:
        python = subprocess.run([sys.executable, str(script), "--venv-python"], check=True, capture_output=True,
                                text=True, timeout=1800).stdout.strip()
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp, "acados.json")
            # acados and its build print to stdout, so the numbers come back through a file.
            subprocess.run([python, str(script), "--horizons", *map(str, horizons), "--duration", str(duration_s),
                            "--out", str(out)], check=True, capture_output=True, text=True, timeout=3600, cwd=ROOT)
            result: dict[str, dict[str, float]] = json.loads(out.read_text())
    except (OSError, subprocess.SubprocessError, ValueError) as exc:
        detail = (getattr(exc, "stderr", "") or "").strip().splitlines()[-1:]
        print(f"acados peer not run: {exc} {detail}", file=sys.stderr)
        return None
    return result


def table(results: dict[str, dict[int, dict[str, float]]], horizons: list[int]) -> str:
    lines = ["| back-end | N | median ms | p99 ms | max ms | median vs ipopt | closed-loop cost | cost vs ipopt "
             "| max swing deg |", "|---|---|---|---|---|---|---|---|---|"]
    for n in horizons:
        ipopt = results["ipopt"][n]
        for name, per_n in results.items():
            if n not in per_n:
                continue
            r = per_n[n]
            lines.append(f"| {name} | {n} | {r['median_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_ms']:.2f} | "
                         f"{ipopt['median_ms'] / r['median_ms']:.1f}x faster | {r['closed_loop_cost']:.3f} | "
                         f"{100 * (r['closed_loop_cost'] / ipopt['closed_loop_cost'] - 1):+.2f} % | "
                         f"{r['max_swing_deg']:.1f} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per loop (default 10)")
    parser.add_argument("--horizons", type=int, nargs="+", default=[20, 40])
    parser.add_argument("--json", type=Path, metavar="FILE")
    parser.add_argument("--no-acados", action="store_true")
    parser.add_argument("--no-append", action="store_true")
    args = parser.parse_args()
    results: dict[str, dict[int, dict[str, float]]] = {name: {} for name in BACKENDS}
    for n in args.horizons:
        for name, run in run_interleaved(n, args.duration).items():
            results[name][n] = summary(run)
    if not args.no_acados and (peer := acados_peer(args.horizons, args.duration)) is not None:
        results["acados"] = {int(n): r for n, r in peer.items()}
    text = table(results, args.horizons)
    if "acados" in results:
        inner = ", ".join(f"N = {n}: median {r['solver_median_ms']:.3f} ms, p99 {r['solver_p99_ms']:.3f} ms"
                          for n, r in results["acados"].items())
        text += f"\nacados's own solve time (time_tot, without the Python calls around it): {inner}.\n"
        ratios = ", ".join(f"N = {n}: {results['rti'][n]['median_ms'] / r['solver_median_ms']:.1f}x"
                           for n, r in results["acados"].items() if n in results["rti"])
        text += f"rti's median over acados's C solve median (the factor left to chase): {ratios}.\n"
    print(text)
    if args.json:
        args.json.write_text(json.dumps({b: {str(n): r for n, r in per.items()} for b, per in results.items()},
                                        indent=2))
    if not args.no_append:
        append_section("benchmarks.md", "NMPC solve time, closed loop",
                       f"Step of {STEP_M:.0f} m from rest, cable at {CABLE_START_DEG:.0f} deg, "
                       f"{args.duration:.0f} s at {1 / CONTROL_PERIOD_S:.0f} Hz against the plant, true state fed "
                       "back; horizon 2 s. Loops interleaved step by step; acados (if listed) in its own process "
                       "just after.", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
