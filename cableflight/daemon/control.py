"""The control: one NMPC step (in a thread) on the newest cable estimate, toward the route's steering point,
with the cable's tension; its command to the autopilot, its record, and the fence prediction from its plan.

The loop steps on each fresh estimate, but no more often than targets may be sent (a solve whose answer
would be replaced before it goes out is wasted CPU), and at least every 1/min_control_hz. The sender's token
bucket decides: an estimate whose answer would wait for a token longer than half an update period is passed
over, as the next estimate (one update period on) lies nearer the token, and is stepped on instead. Waiting
for the fresher estimate only until the token, then stepping on the older one, phase-locked into steps on
estimates 4-7 ms old (to the step p99 6-7 ms, 8-10 % of the targets; outdoor e2e p99 12.4-19.6 ms against
7.6-18.6 passing over, interleaved, 93-99 targets a second both); stepping on a clock of its own left
solved targets waiting for the bucket (2-3 ms median, 8 ms p99).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from cableflight.control.loop import ControlLoop, ControlOutput
from cableflight.control.nmpc import make_nmpc
from cableflight.control.ocp import spec_from_config
from cableflight.daemon.cable_feed import CableFeed
from cableflight.daemon.flight import Flight
from cableflight.daemon.route import Route
from cableflight.daemon.tension import Tension
from cableflight.frames import cable_vector
from cableflight.logs import get_logger
from cableflight.mavlink.attitude_target import AttitudeTarget
from cableflight.mission.failsafe import FailsafeLimits
from cableflight.mission.states import Action, MissionComplete
from cableflight.runtime.sources import EventIntake

__all__ = ["Control"]

log = get_logger("cableflight.daemon")
FloatArray = npt.NDArray[np.float64]


class Control:
    def __init__(self, flight: Flight, cable: CableFeed, route: Route, intake: EventIntake, limits: FailsafeLimits,
                 on_alarm: Callable[[], object]) -> None:
        config = flight.config
        self.flight, self.cable, self.route, self.intake, self.limits = flight, cable, route, intake, limits
        self.on_alarm = on_alarm  # a step found a failsafe's cause: the health check runs now, not at its tick
        self.loop = ControlLoop(make_nmpc(config.nmpc.backend, spec_from_config(config)),
                                config.daemon.nmpc_deadline_ms / 1e3)
        self.tension = Tension(config)
        self.mode = Action.CONTROL_NORMAL
        # The failures in a row as of the last step whose answer the loop has taken: the control loop's own
        # counter moves inside the solver thread, before that step's command is logged or acted on.
        self.failures_in_row = 0
        self.predicted_load_in_fence = True
        self.warm_up_pending = True  # no warm start from a flight that is over: a fresh one first
        self._step_times = (math.nan, math.nan, math.nan)  # the last step's estimate collected, start, end
        self._prepare_s = math.nan  # the last preparation's time, recorded with the step that uses it
        flight.ap.sender.on_sent = self._on_sent

    def begin(self) -> None:
        """Streaming starts (a launch, a resume): a fresh warm-up, and the alarms of the steps before it
        cleared. A HOLD for five failed solves, or for a load predicted outside the fence, left them set with
        no step in HOLD to clear them: the health check would hold again the moment an operator resumed,
        before the first new step could say otherwise."""
        self.warm_up_pending = True  # no warm start from a flight that is over: a fresh one first
        self.failures_in_row = 0
        self.predicted_load_in_fence = True

    async def run(self) -> None:
        d = self.flight.config.daemon
        period = 1.0 / d.min_control_hz
        slack = 0.5 * self.flight.config.estimator.update_period_ms / 1000
        sender, fresh = self.flight.ap.sender, self.cable.fresh
        while True:
            try:
                async with asyncio.timeout(period):
                    await fresh.get()
            except TimeoutError:
                pass  # no fresh estimate: step anyway (the failsafes' tiers decide what the cable state is)
            else:
                if sender.wait_s() > slack:
                    continue  # the next estimate, one update period on, lies nearer the token: step on it
            await self.step()

    def _vehicle_state(self) -> FloatArray | None:
        tm = self.flight.ap.telemetry
        x = np.concatenate([tm.position_m, tm.velocity_m_s, tm.attitude_rad])
        return x if bool(np.all(np.isfinite(x))) else None

    async def step(self) -> None:
        if not self.flight.may_stream() or self.route.target_m is None:
            return
        x = self._vehicle_state()
        if x is None:
            return
        view = self.cable.view
        cable = None
        newest_event_s = collected_s = math.nan
        step_s = time.monotonic()
        mode, yaw = self.mode, self.route.target_yaw
        if view.latest is not None and step_s - view.latest_s <= self.limits.no_swing_feedback_after_s:
            e, collected_s = view.latest.estimate, view.latest_s
            cable = np.array([e.phi_L, e.theta_L, e.phi_L_dot, e.theta_L_dot])
            # The target's latency runs from the events of the estimate it steps on: on the NMPC's own
            # prediction (a lapse of the estimates) or a hanging cable it steps on none, and is not timed.
            if mode is Action.CONTROL_NORMAL:
                newest_event_s = self.intake.arrival_s(view.latest.newest_event_t_us)
        target = self.route.steer(x[:3])
        tension = self.tension.now(self.flight.ap.telemetry.named_values, time.monotonic())
        if self.warm_up_pending:
            self.warm_up_pending = False
            solve_s = await asyncio.to_thread(self.loop.warm_up, x, target, yaw, tension[0])
            self.failures_in_row = self.loop.failures_in_row  # the warm-up starts the count afresh
            log.info("nmpc_warmed_up", last_solve_ms=round(1000 * solve_s, 2))
        out = await asyncio.to_thread(self.loop.step, time.monotonic(), x, cable, mode, target, yaw, tension[0])
        self.failures_in_row = out.failures_in_row
        if not self.flight.may_stream():
            return  # the state changed during the solve: this answer goes nowhere
        self._step_times = (collected_s, step_s, time.monotonic())
        roll, pitch, yaw_target, climb = (float(v) for v in out.u)
        self.flight.ap.stream(AttitudeTarget(roll, pitch, yaw_target, climb, source_event_s=newest_event_s))
        self._after_step(x, out, mode, target, tension)
        # The target is out: the next step's preparation now, off the path from the next estimate to its
        # command (the step then only solves the QP), for a step one send interval on.
        self._prepare_s = await asyncio.to_thread(self.loop.prepare, tension[0],
                                                  self.flight.ap.sender.min_interval_s)

    def _after_step(self, x: FloatArray, out: ControlOutput, mode: Action, steer: FloatArray,
                    tension: tuple[float, str]) -> None:
        self.flight.log.write("command", u=out.u, source=out.source, status=out.status, mode=mode.value,
                              solve_ms=1000 * out.solve_time_s, prepare_ms=1000 * self._prepare_s,
                              cable_used=out.cable_used,
                              failures=out.failures_in_row, target=self.route.target_m, steer=steer,
                              tension_N=tension[0], tension_from=tension[1])
        self.predicted_load_in_fence = self._load_in_fence(out.predicted_states)
        if out.failures_in_row >= self.limits.max_nmpc_failures or not self.predicted_load_in_fence:
            self.on_alarm()
        reached = self.route.advance(x)
        if reached is not None:
            log.info("waypoint_reached", index=reached.index, of=reached.of)
            self.flight.log.write("waypoint", index=reached.index, position=x[:3])
            if reached.last:
                self.flight.apply(MissionComplete())

    def _load_in_fence(self, states: FloatArray | None) -> bool:
        """The load along the NMPC's plan inside the fence (a step without a plan keeps the last answer)."""
        if states is None:
            return self.predicted_load_in_fence
        if not self.route.has_fence():
            return True
        length = self.flight.config.cable.length_m
        return self.route.in_fence(states[:, :3] + length * cable_vector(states[:, 9], states[:, 10]))

    def _on_sent(self, target: AttitudeTarget, sent_s: float) -> None:
        """The target is on the wire: its latency from the newest event, and where the time went (newest wins,
        so the last step's times are this target's)."""
        collected, step, solved = self._step_times
        stages = {"to_estimate": collected - target.source_event_s, "to_step": step - collected,
                  "step": solved - step, "to_wire": sent_s - solved}
        self.flight.log.write("sent", e2e_ms=_ms(sent_s - target.source_event_s),
                              **{f"{k}_ms": _ms(v) for k, v in stages.items()})


def _ms(seconds: float) -> float | None:
    return round(1000 * seconds, 3) if math.isfinite(seconds) else None
