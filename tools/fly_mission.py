"""Fly a mission file through the MAVLink link with the NMPC: a small script, not the daemon.

Usage:
    cableflight sitl --speedup 10 &                      # or ArduPilot SITL, or a vehicle
    python tools/fly_mission.py missions/square-5m.plan --connect tcp:127.0.0.1:5760 [--config CONFIG]

It uploads the mission, switches to GUIDED, arms, takes off to the first item's height, then flies to
each reference point with the NMPC streaming attitude targets and climb rates, and lands. The cable state
comes from the simulated vehicle's CBL_* stream when there is one (there is no camera here; the daemon
has it), else the NMPC flies without swing feedback. It paces itself on the autopilot's ATTITUDE stream,
so it keeps up with a simulation run faster than real time. The NMPC model assumes ArduCopter's learnt
hover throttle carries the load (MOT_HOVER_LEARN, on by default). Prints a one-line JSON summary.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from cableflight.config import Config, load_config
from cableflight.control.model import hover_state
from cableflight.control.nmpc import make_nmpc
from cableflight.control.ocp import spec_from_config
from cableflight.errors import CableflightError
from cableflight.mavlink.attitude_target import AttitudeTarget
from cableflight.mavlink.autopilot import Autopilot
from cableflight.mavlink.mission_transfer import upload_mission
from cableflight.mission.files import read_flight_mission

REACHED_M, SETTLED_M_S = 0.3, 0.3
LEG_TIMEOUT_SIM_S = 60.0


async def fly(mission_path: Path, url: str, config: Config, max_rate_hz: float = 100.0) -> dict[str, object]:
    config = config.model_copy(update={"vehicle": config.vehicle.model_copy(update={"hover_learns_load": True})})
    mission = read_flight_mission(mission_path)
    references = mission.reference_points()
    ap = Autopilot(url, request_cable_truth=True, max_rate_hz=max_rate_hz)
    nmpc = make_nmpc(config.nmpc.backend, spec_from_config(config))
    tension = config.cable.load_mass_kg * 9.80665
    started = time.monotonic()
    async with asyncio.TaskGroup() as tg:
        link_task = tg.create_task(ap.run(), name="autopilot")
        try:
            async with asyncio.timeout(30.0):
                await ap.configured.wait()
                while not (ap.telemetry.ekf_position_ok and math.isfinite(ap.telemetry.position_m[0])):
                    await asyncio.sleep(0.05)
            await upload_mission(ap.link, mission.autopilot_items())
            c = ap.commander
            await c.set_mode("GUIDED")
            await c.arm()
            await c.takeoff(float(references[0][2]))
            await _wait(ap, lambda: abs(ap.telemetry.position_m[2] - references[0][2]) < REACHED_M, "takeoff")
            swing = [0.0]
            for point in references[1:]:
                if point[2] < 0.5:
                    break  # a landing item: LAND below
                await _leg(ap, nmpc, point, tension, swing)
            ap.stop_streaming()
            await c.land()
            await _wait(ap, lambda: not ap.telemetry.armed, "landing")
        finally:
            link_task.cancel()
    return {"mission": str(mission_path), "completed": True, "wall_s": round(time.monotonic() - started, 1),
            "max_swing_deg": round(max(swing), 2), "sent_targets": ap.sender.sent}


async def _leg(ap: Autopilot, nmpc: object, point: np.ndarray, tension: float, swing: list[float]) -> None:
    """Stream NMPC targets towards `point` until reached and settled."""
    ref = hover_state(point, float(ap.telemetry.attitude_rad[2]))
    attitude_seen = asyncio.Event()
    ap.link.callbacks.append(lambda m: attitude_seen.set() if m.get_type() == "ATTITUDE" else None)
    last_boot_s, start_boot_s = None, ap.telemetry.autopilot_boot_s
    while True:
        await attitude_seen.wait()
        attitude_seen.clear()
        tm = ap.telemetry
        x = np.concatenate([tm.position_m, tm.velocity_m_s, tm.attitude_rad, _cable(ap)])
        swing[0] = max(swing[0], math.degrees(math.hypot(x[9], x[10])))
        elapsed = 0.0 if last_boot_s is None else tm.autopilot_boot_s - last_boot_s
        last_boot_s = tm.autopilot_boot_s
        result = await asyncio.to_thread(nmpc.solve, x, ref, tension, elapsed)  # type: ignore[attr-defined]
        if result.ok:
            ap.stream(AttitudeTarget(*map(float, result.u)))
        if np.linalg.norm(x[:3] - point) < REACHED_M and np.linalg.norm(x[3:6]) < SETTLED_M_S:
            return
        if tm.autopilot_boot_s - start_boot_s > LEG_TIMEOUT_SIM_S:
            raise CableflightError(f"waypoint {point.round(2).tolist()} not reached in {LEG_TIMEOUT_SIM_S:g} s")


def _cable(ap: Autopilot) -> np.ndarray:
    truth = ap.telemetry.cable_truth
    if truth is None:
        return np.zeros(4)
    return np.array([truth.phi_L, truth.theta_L, truth.phi_L_dot, truth.theta_L_dot])


async def _wait(ap: Autopilot, condition: object, what: str, sim_timeout_s: float = 120.0) -> None:
    start = ap.telemetry.autopilot_boot_s
    while not condition():  # type: ignore[operator]
        if ap.telemetry.autopilot_boot_s - start > sim_timeout_s:
            raise CableflightError(f"{what}: not done after {sim_timeout_s:g} s of the vehicle's time")
        await asyncio.sleep(0.01)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mission", type=Path)
    parser.add_argument("--connect", default="tcp:127.0.0.1:5760")
    parser.add_argument("--config", type=Path)
    parser.add_argument("--max-rate", type=float, default=100.0, metavar="HZ",
                        help="attitude targets per wall second (raise it with the simulation's speedup)")
    args = parser.parse_args()
    try:
        config = load_config(args.config) if args.config else Config()
        summary = asyncio.run(fly(args.mission, args.connect, config, args.max_rate))
    except CableflightError as exc:
        print(f"fly_mission: error: {exc}", file=sys.stderr)
        return 1
    except ExceptionGroup as group:
        first: BaseException = group
        while isinstance(first, BaseExceptionGroup):
            first = first.exceptions[0]
        if not isinstance(first, CableflightError):
            raise
        print(f"fly_mission: error: {first}", file=sys.stderr)
        return 1
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
