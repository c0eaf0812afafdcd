"""The simulated camera as one of the daemon's event sources, like the DAVIS and a replay.

It subscribes to the autopilot's telemetry as the estimator's attitude feed does, and from it renders the
cable where the flight's truth puts it: the vehicle's own cable while the vehicle publishes one (CBL_* from
the project's simulated copter), else a pendulum driven by the vehicle's telemetry (ArduPilot SITL flies no
load); `[daemon] sim_cable` may pin either. Each truth is written to the flight log, as the flight's truth.
The rendering runs in its own process (camera_process.py), restarted if it dies; `unplug` is the fault.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from cableflight.config import Config
from cableflight.frames import cable_vector
from cableflight.logs import get_logger
from cableflight.mavlink.telemetry import Telemetry, TelemetryFeed
from cableflight.runtime.sources import STALE_EVENTS_S, EventIntake
from cableflight.runtime.supervise import RestartPolicy
from cableflight.sim.camera_process import PoseSample, SimCameraProcess
from cableflight.sim.telemetry_pendulum import TelemetryPendulum

__all__ = ["SimCameraFeed"]

log = get_logger("cableflight.sources")
FloatArray = npt.NDArray[np.float64]
SIM_POLL_S = 0.001
# A breeze on the rendered load (0.3 m/s^2, about what 1 m/s gusts do to a 0.5 kg load in the plant).
SIM_CABLE_AIR_M_S2 = 0.3
SIM_CABLE_TRUTH_STALE_S = 1.0  # sim_cable auto: no CBL_* from the vehicle this long, the pendulum takes over


class SimCameraFeed:
    """The simulated camera process, rendered from the poses the telemetry gives; restarted if it dies."""

    name = "sim"
    wants_cable_truth = True  # the simulated copter streams its cable as NAMED_VALUE_FLOAT only when asked

    def __init__(self, config: Config, intake: EventIntake, record: Callable[..., None]) -> None:
        d = config.daemon
        self.camera = SimCameraProcess(config, round(d.sim_render_step_ms * 1000), d.sim_seed)
        self.intake, self.record, self.sim_cable = intake, record, d.sim_cable
        self.pendulum = TelemetryPendulum(config.cable.length_m, air_m_s2=SIM_CABLE_AIR_M_S2, seed=d.sim_seed)
        self.restarts = 0
        self._unplugged_until = -math.inf
        self._attitudes: deque[tuple[float, FloatArray]] = deque(maxlen=8)  # (autopilot s, roll pitch yaw)
        self._position: tuple[float, FloatArray, FloatArray] | None = None  # (autopilot s, position, velocity)
        self._last_truth_t = -math.inf

    # ----------------------------------------------------------------- the event source
    def subscribe(self, telemetry: TelemetryFeed) -> None:
        telemetry.subscribe(self.on_telemetry)

    def event_time_us(self, autopilot_s: float) -> int | None:
        """The simulated camera runs on the autopilot's clock."""
        return round(autopilot_s * 1e6)

    def unplug(self, for_s: float) -> None:
        """A fault for dry runs and tests: the camera goes away for `for_s` (its process stops)."""
        self._unplugged_until = time.monotonic() + for_s
        self.camera.stop()

    async def run(self) -> None:
        policy = RestartPolicy(first_delay_s=0.5, max_delay_s=5.0)
        try:
            while True:
                started = time.monotonic()
                self.camera.start()
                while self.camera.alive:
                    events, complete = self.camera.read()
                    self.intake(events, complete)
                    await asyncio.sleep(SIM_POLL_S)
                delay = policy.after_run(time.monotonic() - started)
                log.warning("sim_camera_died", restart_in_s=delay)
                if delay is None:
                    return
                await asyncio.sleep(max(delay, self._unplugged_until - time.monotonic()))
                self.restarts += 1
        finally:
            await asyncio.to_thread(self.camera.stop)

    def healthy(self) -> bool:
        return self.camera.alive and self.intake.event_age_s() < STALE_EVENTS_S

    def describe(self) -> dict[str, object]:
        c = self.camera
        return {"alive": c.alive, "frames": c.frames, "skips": c.skips, "poses_dropped": c.poses_dropped,
                "restarts": self.restarts}

    def close(self) -> None:
        self.camera.close()

    # ----------------------------------------------------------------- the cable from telemetry
    def on_telemetry(self, msg: Any, tm: Telemetry) -> None:
        """In the link's reader, after the telemetry update: the vehicle's pose, and the cable to render."""
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self._attitudes.append((msg.time_boot_ms / 1000.0, tm.attitude_rad.copy()))
        elif kind == "LOCAL_POSITION_NED":
            t_s = msg.time_boot_ms / 1000.0
            self._position = (t_s, tm.position_m.copy(), tm.velocity_m_s.copy())
            if self._from_pendulum(t_s):
                self._render(t_s, self.pendulum.update(t_s, tm.velocity_m_s), "pendulum")
        elif kind == "NAMED_VALUE_FLOAT" and self.sim_cable != "pendulum":
            truth = tm.cable_truth
            if truth is not None and truth.t_boot_s != self._last_truth_t:
                self._last_truth_t = truth.t_boot_s
                self._render(truth.t_boot_s, (truth.phi_L, truth.theta_L, truth.phi_L_dot, truth.theta_L_dot),
                             "vehicle")

    def _from_pendulum(self, t_s: float) -> bool:
        """auto: the vehicle's own cable while it publishes one (the project's simulated copter), else the
        pendulum (ArduPilot SITL flies no load)."""
        mode = self.sim_cable
        return mode == "pendulum" or (mode == "auto" and t_s - self._last_truth_t >= SIM_CABLE_TRUTH_STALE_S)

    def _render(self, t_s: float, state: tuple[float, float, float, float], source: str) -> None:
        """The camera renders this cable state; it is the flight's truth, and logged as such."""
        self.record("truth", truth=[t_s, *state], source=source)
        pose = self._pose_at(t_s, state[0], state[1])
        if pose is not None:
            self.camera.send_pose(pose)

    def _pose_at(self, t_s: float, phi: float, theta: float) -> PoseSample | None:
        """The vehicle at the cable truth's time: attitude interpolated, position carried by its velocity."""
        if len(self._attitudes) < 2 or self._position is None:
            return None
        (t0, a0), (t1, a1) = self._attitudes[-2], self._attitudes[-1]
        w = (t_s - t0) / (t1 - t0) if t1 > t0 else 1.0
        delta = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi  # yaw wraps
        att = a0 + w * delta
        tp, pos, vel = self._position
        position = pos + vel * (t_s - tp)
        n = cable_vector(phi, theta)
        return PoseSample(round(t_s * 1e6), _triple(position), _triple(att), _triple(n))


def _triple(v: FloatArray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])
