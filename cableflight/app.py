"""The flight-companion daemon: one TaskGroup from the camera to the autopilot.

    source ──events──> EventIntake ──ring──> estimator process ──estimates──> Mailbox ──> control ──> autopilot
                                                                                            ^
    autopilot telemetry ──> attitude to the estimator, poses to the simulated camera, state to the control

Tasks: the autopilot link, the event source, the estimate collector, the control loop (stepped on each fresh
estimate, at least `min_control_hz`), the autopilot commands (modes, launch), preflight, health (failsafe
verdicts, estimator watchdog, systemd watchdog), the flight-log flusher and the operator socket. The mission
state (mission/states.py) changes only in `_apply`, synchronously, so every producer sees one order; actions
that talk to the autopilot go to a bounded command queue. The daemon starts in IDLE and streams only in
ACTIVE with the vehicle in GUIDED and armed, after an operator's start.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.config import Config
from cableflight.control.loop import ControlLoop, ControlOutput
from cableflight.control.nmpc import make_nmpc
from cableflight.control.ocp import spec_from_config
from cableflight.estimation.worker import EstimatorWorker, TimedEstimate
from cableflight.flightlog import FlightLog
from cableflight.frames import cable_vector
from cableflight.logs import get_logger
from cableflight.mavlink.attitude_target import AttitudeTarget
from cableflight.mavlink.autopilot import Autopilot
from cableflight.mavlink.commands import CommandError
from cableflight.mission.failsafe import Health, Tier, Verdict, evaluate, limits_from_config
from cableflight.mission.geodesy import enu_from_geodetic
from cableflight.mission.legs import lead_point
from cableflight.mission.plan import Mission
from cableflight.mission.preflight import REQUIRED_PARAMS, PreflightSnapshot, check
from cableflight.mission.states import (
    Action,
    Airborne,
    Event,
    FlightState,
    LaunchFailed,
    LinkDown,
    LinkUp,
    MissionComplete,
    OperatorResume,
    OperatorStart,
    OperatorStop,
    PreflightResult,
    SafetyVerdict,
    Touchdown,
    VehicleMode,
    may_stream,
    transition,
)
from cableflight.runtime.operator import OperatorServer
from cableflight.runtime.sd_notify import Notifier
from cableflight.runtime.sources import EventIntake, EventSource, make_source
from cableflight.runtime.supervise import Mailbox, RestartPolicy
from cableflight.sim.camera_process import PoseSample, SimCameraProcess
from cableflight.sim.telemetry_pendulum import TelemetryPendulum

__all__ = ["Daemon"]

log = get_logger("cableflight.daemon")
FloatArray = npt.NDArray[np.float64]
GRAVITY = 9.80665
ESTIMATE_WAIT_S = 0.05  # without an estimate, the collector looks for a restarted worker's new pipe this often
GIL_SWITCH_S = 0.0005
SWING_HOLD_S = 0.1
COMMAND_QUEUE = 16
PREFLIGHT_PERIOD_S = 0.5
TELEMETRY_LOG_PERIOD_S = 0.1
HEALTH_LOG_PERIOD_S = 1.0
VEHICLE_WATCH_PERIOD_S = 0.05
MAX_TENSION_WEIGHTS = 5.0  # a load cell reading above this many load weights is not believed
SIM_CABLE_AIR_M_S2 = 0.3
SIM_CABLE_TRUTH_STALE_S = 1.0  # sim_cable auto: no CBL_* from the vehicle this long, the pendulum takes over
WORKER_STALL_S = 2.0  # the worker's heartbeat older than this: hung, restart it
LAUNCH_TIMEOUT_S = 60.0
CABLE_IN_AIR_TIMEOUT_S = 10.0
HEARTBEAT_CATCH_UP_S = 3.0  # ArduPilot's heartbeat is 1 Hz
AUDITED_PARAMS = (*REQUIRED_PARAMS, "FENCE_ALT_MAX", "FENCE_RADIUS")
_MODES = {Action.MODE_BRAKE: "BRAKE", Action.MODE_RTL: "RTL", Action.MODE_LAND: "LAND", Action.MODE_GUIDED: "GUIDED"}


@dataclass
class _CableView:
    """The estimator's output as the control and the failsafes see it."""

    latest: TimedEstimate | None = None
    latest_s: float = -math.inf  # when the newest valid estimate arrived
    valid_since_s: float = math.inf
    any_s: float = -math.inf  # when the newest estimate of any kind arrived
    updating_since_s: float = math.inf  # estimates arriving without a break since then
    detected: deque[bool] = field(default_factory=lambda: deque(maxlen=20))
    angles: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=64))  # (arrival s, rad)

    def sustained_angle(self, now: float, hold_s: float = SWING_HOLD_S) -> float:
        """The cable angle it has kept for `hold_s` (the smallest in that time): one estimate's spike is
        not a swing, a swing past the limit lasts a good part of a period."""
        recent = [a for t, a in self.angles if now - t <= hold_s]
        return min(recent) if recent else 0.0

    def quality(self) -> float:
        return sum(self.detected) / len(self.detected) if self.detected else 0.0


class Daemon:
    def __init__(self, config: Config, mission: Mission | None = None, connect: str | None = None,
                 auto_start: bool = False, state_dir: Path | None = None, operator_socket: Path | None = None,
                 notifier: Notifier | None = None) -> None:
        d = config.daemon
        self.config, self.mission, self.auto_start = config, mission, auto_start
        self.state_dir = Path(state_dir or d.state_dir)
        mav_cfg = config.mavlink if connect is None else config.mavlink.model_copy(update={"connect": connect})
        # The simulated copter streams its cable (and its load cell) as NAMED_VALUE_FLOAT only when asked.
        wants_named_values = d.source == "sim" or d.tension_value_name is not None
        self.ap = Autopilot.from_config(mav_cfg, request_cable_truth=wants_named_values)
        self.ap.sender.on_sent = self._on_sent
        self.ap.link.callbacks.append(self._on_message)
        self.flightlog = FlightLog(self.state_dir / "logs", max_bytes=d.log_max_mb << 20, sync_interval_s=math.inf,
                                   keep_bytes=d.log_keep_mb << 20)
        self.worker = EstimatorWorker(config)
        self.recorder = self._recorder() if d.record_events else None
        self.intake = EventIntake(self.worker, self.recorder)
        self.camera = (SimCameraProcess(config, round(d.sim_render_step_ms * 1000), d.sim_seed)
                       if d.source == "sim" else None)
        self.source: EventSource = make_source(config, self.intake, self.camera)
        self.control = ControlLoop(make_nmpc(config.nmpc.backend, spec_from_config(config)), d.nmpc_deadline_ms / 1e3)
        # The failures in a row as of the last step whose answer the loop has taken: the control loop's own
        # counter moves inside the solver thread, before that step's command is logged or acted on.
        self.nmpc_failures_in_row = 0
        self.tension_N = d.tension_N if d.tension_N is not None else config.cable.load_mass_kg * GRAVITY
        self._step_times = (math.nan, math.nan, math.nan)  # the last step's estimate collected, start, end
        self.limits = limits_from_config(config.failsafe)
        self.operator = OperatorServer(Path(operator_socket or d.operator_socket), self._operator)
        self.notifier = notifier or Notifier()
        self.state = FlightState.IDLE
        self.control_mode = Action.CONTROL_NORMAL
        self.verdict = Verdict(Tier.NOMINAL, "starting")
        self.cable = _CableView(detected=deque(maxlen=d.quality_window))
        self.estimates: Mailbox[TimedEstimate] = Mailbox()
        self.commands: asyncio.Queue[Action] = asyncio.Queue(COMMAND_QUEUE)
        self.vehicle: VehicleMode | None = None
        self.preflight_reason = "not run"
        self.preflight_passed = False
        self.params: dict[str, float] = {}
        self.target_m: FloatArray | None = None  # the waypoint flown to
        self.leg_start_m: FloatArray | None = None  # where the leg to it began (the NMPC steers along it)
        self.target_yaw = 0.0
        self.waypoint = 0
        self.predicted_load_in_fence = True
        self._attitudes: deque[tuple[float, FloatArray]] = deque(maxlen=8)  # (autopilot s, roll pitch yaw)
        self._position: tuple[float, FloatArray, FloatArray] | None = None  # (autopilot s, position, velocity)
        self._last_truth_t = -math.inf
        # A breeze on the rendered load (0.3 m/s^2, about what 1 m/s gusts do to a 0.5 kg load in the plant).
        self.pendulum = TelemetryPendulum(config.cable.length_m, air_m_s2=SIM_CABLE_AIR_M_S2, seed=d.sim_seed)
        self._verdict_sent: tuple[Tier, FlightState] | None = None
        self._worker_policy = RestartPolicy()
        self._worker_restart_at: float | None = None
        self._worker_started_s = 0.0
        self._warm_up_pending = True
        self.stopped = asyncio.Event()

    # ----------------------------------------------------------------- the mission state, in one place
    def _apply(self, event: Event) -> None:
        t = transition(self.state, event)
        if t.state is self.state and not t.actions:
            return
        previous, self.state = self.state, t.state
        if t.state is not previous:
            log.info("transition", frm=previous.value, to=t.state.value, reason=t.reason)
            self.flightlog.write("transition", frm=previous.value, to=t.state.value, reason=t.reason,
                                 event=type(event).__name__)
        for action in t.actions:
            self._act(action)

    def _act(self, action: Action) -> None:
        if action is Action.STOP_STREAMING:
            self.ap.stop_streaming()
        elif action is Action.START_STREAMING:
            self.waypoint = 1 if self._references() is not None else 0
            self._set_target()
            self._warm_up_pending = True  # no warm start from a flight that is over: a fresh one first
        elif action in (Action.CONTROL_NORMAL, Action.CONTROL_PREDICT, Action.CONTROL_NO_SWING):
            self.control_mode = action
        elif action is Action.RUN_PREFLIGHT:
            self.preflight_passed, self.preflight_reason = False, "pending"
            self.params.clear()
        else:  # modes and the launch talk to the autopilot: not here
            try:
                self.commands.put_nowait(action)
            except asyncio.QueueFull:
                log.error("command_queue_full", dropped=action.value)

    # ----------------------------------------------------------------- the TaskGroup
    async def run(self) -> None:
        log.info("daemon_starting", source=self.source.name, log=str(self.flightlog.path))
        # The solver runs in a thread; with Python's 5 ms switch interval it could wait that long for the GIL
        # each time the event loop holds it. 0.5 ms hands it over promptly at little cost.
        sys.setswitchinterval(GIL_SWITCH_S)
        self.worker.start()
        self._worker_started_s = time.monotonic()
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self.ap.run(), name="autopilot")
                tg.create_task(self.source.run(), name="event-source")
                tg.create_task(self._collect_estimates(), name="estimates")
                tg.create_task(self._control_loop(), name="control")
                tg.create_task(self._command_loop(), name="autopilot-commands")
                tg.create_task(self._watch_vehicle(), name="vehicle-watch")
                tg.create_task(self._preflight_loop(), name="preflight")
                tg.create_task(self._health_loop(), name="health")
                tg.create_task(self._log_loop(), name="flight-log")
                tg.create_task(self.operator.run(), name="operator")
                await self.operator.ready.wait()
                self.notifier.ready("IDLE: waiting for the autopilot")
                log.info("daemon_ready", operator_socket=str(self.operator.path))
                await self.stopped.wait()
                raise _StopRequested
        except* _StopRequested:
            pass
        finally:
            self.ap.stop_streaming()
            await asyncio.to_thread(self._close)

    def stop(self) -> None:
        self.stopped.set()

    def _close(self) -> None:
        self.worker.close()
        if self.camera is not None:
            self.camera.close()
        if self.recorder is not None:
            self.recorder.close()
        self.flightlog.write("stopped", state=self.state.value)
        self.flightlog.close()

    def _recorder(self) -> Any:
        from cableflight.events.recorder import Recorder

        cam = self.config.camera
        d = self.config.daemon
        return Recorder(self.state_dir / "recordings", cam.width, cam.height, d.record_max_mb << 20,
                        keep_bytes=d.record_keep_mb << 20)

    # ----------------------------------------------------------------- telemetry side effects
    def _on_message(self, msg: Any) -> None:
        """Runs in the link's reader after the telemetry update: feed the estimator and the simulated camera."""
        kind = msg.get_type()
        tm = self.ap.telemetry
        if kind == "ATTITUDE":
            t_s = msg.time_boot_ms / 1000.0
            att = tm.attitude_rad.copy()
            self._attitudes.append((t_s, att))
            t_us = self._event_time_us(t_s)
            if t_us is not None:
                self.worker.send_attitude(t_us, *att)
                if self.recorder is not None:
                    self.recorder.attitude(t_us, *att)
        elif kind == "LOCAL_POSITION_NED":
            t_s = msg.time_boot_ms / 1000.0
            self._position = (t_s, tm.position_m.copy(), tm.velocity_m_s.copy())
            if self.camera is not None and self._sim_cable_from_pendulum(t_s):
                self._render_cable(t_s, self.pendulum.update(t_s, tm.velocity_m_s), "pendulum")
        elif kind == "NAMED_VALUE_FLOAT" and self.camera is not None and self.config.daemon.sim_cable != "pendulum":
            truth = tm.cable_truth
            if truth is not None and truth.t_boot_s != self._last_truth_t:
                self._last_truth_t = truth.t_boot_s
                self._render_cable(truth.t_boot_s, (truth.phi_L, truth.theta_L, truth.phi_L_dot, truth.theta_L_dot),
                                   "vehicle")

    def _sim_cable_from_pendulum(self, t_s: float) -> bool:
        """auto: the vehicle's own cable while it publishes one (the project's simulated copter), else the
        pendulum (ArduPilot SITL flies no load)."""
        mode = self.config.daemon.sim_cable
        return mode == "pendulum" or (mode == "auto" and t_s - self._last_truth_t >= SIM_CABLE_TRUTH_STALE_S)

    def _render_cable(self, t_s: float, state: tuple[float, float, float, float], source: str) -> None:
        """The simulated camera renders this cable state; it is the flight's truth, and logged as such."""
        assert self.camera is not None
        self.flightlog.write("truth", truth=[t_s, *state], source=source)
        pose = self._pose_at(t_s, state[0], state[1])
        if pose is not None:
            self.camera.send_pose(pose)

    def _event_time_us(self, autopilot_s: float) -> int | None:
        """An autopilot time on the events' clock: the sim camera runs on the autopilot's; the DAVIS on its own."""
        if self.config.daemon.source == "sim":
            return round(autopilot_s * 1e6)
        camera_us = getattr(self.source, "camera_us", None)
        if camera_us is None:  # a replay: its own attitude is not known here; level is assumed
            return None
        result: int | None = camera_us(time.monotonic())  # the message has just arrived
        return result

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

    def _on_sent(self, target: AttitudeTarget, sent_s: float) -> None:
        """The target is on the wire: its latency from the newest event, and where the time went (newest wins,
        so the last step's times are this target's)."""
        collected, step, solved = self._step_times
        stages = {"to_estimate": collected - target.source_event_s, "to_step": step - collected,
                  "step": solved - step, "to_wire": sent_s - solved}
        self.flightlog.write("sent", e2e_ms=_ms(sent_s - target.source_event_s),
                             **{f"{k}_ms": _ms(v) for k, v in stages.items()})

    # ----------------------------------------------------------------- estimates
    async def _collect_estimates(self) -> None:
        # The loop's selector watches the worker's pipe, so an estimate wakes the loop once, and nothing else
        # does: polling every millisecond took the GIL from the solver thread 1000 times a second mid-step.
        loop, readable = asyncio.get_running_loop(), asyncio.Event()
        watched: int | None = None
        generation = None  # the worker's restarts when the pipe was watched: a restart's new pipe may reuse the fd
        try:
            while True:
                if (self.worker.restarts, self.worker.results_fd) != (generation, watched):
                    if watched is not None:
                        loop.remove_reader(watched)
                    generation, watched = self.worker.restarts, self.worker.results_fd
                    if watched is not None:
                        loop.add_reader(watched, readable.set)
                with contextlib.suppress(TimeoutError):  # a restart brings a new pipe: look again now and then
                    async with asyncio.timeout(ESTIMATE_WAIT_S):
                        await readable.wait()
                readable.clear()
                now = time.monotonic()
                for te in self.worker.estimates():
                    self._take_estimate(te, now)
        finally:
            if watched is not None:
                loop.remove_reader(watched)

    def _take_estimate(self, te: TimedEstimate, now: float) -> None:
        e, view = te.estimate, self.cable
        view.detected.append(e.detected)
        if now - view.any_s > 0.1:
            view.updating_since_s = now
        view.any_s = now
        if e.valid and all(math.isfinite(v) for v in (e.phi_L, e.theta_L, e.phi_L_dot, e.theta_L_dot)):
            if now - view.latest_s > 0.1:
                view.valid_since_s = now
            view.latest, view.latest_s = te, now
            view.angles.append((now, math.hypot(e.phi_L, e.theta_L)))
            self.estimates.put(te)
        else:
            view.valid_since_s = math.inf
        self.flightlog.write("estimate", t_us=e.t_us, phi=e.phi_L, theta=e.theta_L, phi_dot=e.phi_L_dot,
                             theta_dot=e.theta_L_dot, valid=e.valid, detected=e.detected,
                             newest_event_us=te.newest_event_t_us)

    # ----------------------------------------------------------------- control
    async def _control_loop(self) -> None:
        """Step on each fresh estimate, but no more often than targets may be sent (a solve whose answer
        would be replaced before it goes out is wasted CPU), and at least every 1/min_control_hz.

        The sender's token bucket decides: an estimate whose answer would wait for a token longer than half
        an update period waits for a fresher estimate instead, which usually comes about when the token
        does; if none has come by the token, the step runs on the one there is. Passing it over outright
        lost the token's slot whenever the next estimate came late (85-90 targets a second, not 100); and a
        step on a token that is nearly there sends at once, as the token accrues during the solve. Stepping
        on a clock of its own instead left solved targets waiting for the bucket (2-3 ms median, 8 ms p99)."""
        period = 1.0 / self.config.daemon.min_control_hz
        slack = 0.5 * self.config.estimator.update_period_ms / 1000
        sender = self.ap.sender
        while True:
            try:
                async with asyncio.timeout(period):
                    await self.estimates.get()
            except TimeoutError:
                pass  # no fresh estimate: step anyway (the failsafe tiers decide what the cable state is)
            else:
                while (token_in_s := sender.wait_s()) > slack:
                    try:  # a fresher estimate before the token: take it, and ask again
                        async with asyncio.timeout(token_in_s):
                            await self.estimates.get()
                    except TimeoutError:
                        break  # the token is due: step on the estimate there is
            await self._control_step()

    def _vehicle_state(self) -> FloatArray | None:
        tm = self.ap.telemetry
        x = np.concatenate([tm.position_m, tm.velocity_m_s, tm.attitude_rad])
        return x if bool(np.all(np.isfinite(x))) else None

    async def _control_step(self) -> None:
        if not may_stream(self.state, self.vehicle) or self.target_m is None:
            return
        x = self._vehicle_state()
        if x is None:
            return
        view = self.cable
        cable = None
        newest_event_s = collected_s = math.nan
        step_s = time.monotonic()
        if view.latest is not None and step_s - view.latest_s <= self.limits.no_swing_feedback_after_s:
            e, collected_s = view.latest.estimate, view.latest_s
            cable = np.array([e.phi_L, e.theta_L, e.phi_L_dot, e.theta_L_dot])
            newest_event_s = self.intake.arrival_s(view.latest.newest_event_t_us)
        mode, yaw = self.control_mode, self.target_yaw
        start = self.leg_start_m if self.leg_start_m is not None else x[:3]
        target = lead_point(start, self.target_m, x[:3], self.config.daemon.max_lead_m)
        tension, tension_from = self._tension()
        if self._warm_up_pending:
            self._warm_up_pending = False
            solve_s = await asyncio.to_thread(self.control.warm_up, x, target, yaw, tension)
            self.nmpc_failures_in_row = self.control.failures_in_row  # the warm-up starts the count afresh
            log.info("nmpc_warmed_up", last_solve_ms=round(1000 * solve_s, 2))
        out = await asyncio.to_thread(self.control.step, time.monotonic(), x, cable, mode, target, yaw, tension)
        self.nmpc_failures_in_row = out.failures_in_row
        if not may_stream(self.state, self.vehicle):
            return  # the state changed during the solve: this answer goes nowhere
        self._step_times = (collected_s, step_s, time.monotonic())
        roll, pitch, yaw_target, climb = (float(v) for v in out.u)
        self.ap.stream(AttitudeTarget(roll, pitch, yaw_target, climb, source_event_s=newest_event_s))
        self._after_step(x, out, mode, target, (tension, tension_from))

    def _after_step(self, x: FloatArray, out: ControlOutput, mode: Action, steer: FloatArray,
                    tension: tuple[float, str]) -> None:
        self.flightlog.write("command", u=out.u, source=out.source, status=out.status, mode=mode.value,
                             solve_ms=1000 * out.solve_time_s, cable_used=out.cable_used,
                             failures=out.failures_in_row, target=self.target_m, steer=steer,
                             tension_N=tension[0], tension_from=tension[1])
        self.predicted_load_in_fence = self._load_in_fence(out.predicted_states)
        if out.failures_in_row >= self.limits.max_nmpc_failures or not self.predicted_load_in_fence:
            self._check_health(time.monotonic())  # act on this step, not at the next health tick
        self._advance_waypoint(x)

    def _tension(self) -> tuple[float, str]:
        """The load cell's reading while it is fresh and plausible, else the configured tension."""
        d = self.config.daemon
        if d.tension_value_name is None:
            return self.tension_N, "config"
        reading = self.ap.telemetry.named_values.get(d.tension_value_name)
        if reading is None:
            return self.tension_N, "config (no load cell reading)"
        value, at = reading
        if time.monotonic() - at > d.tension_max_age_s:
            return self.tension_N, "config (load cell stale)"
        # Slack (<= 0) or many times the load's weight is a broken cell or a snag, not a swing: the NMPC's
        # model has a taut cable, and its still-load tension is the safer guess.
        if not 0.0 < value < MAX_TENSION_WEIGHTS * self.config.cable.load_mass_kg * GRAVITY:
            return self.tension_N, "config (load cell implausible)"
        return value, "load cell"

    def _load_in_fence(self, states: FloatArray | None) -> bool:
        if states is None or self.mission is None or not (self.mission.fence.polygons or self.mission.fence.circles):
            return self.predicted_load_in_fence if states is None else True
        load = states[:, :3] + self.config.cable.length_m * cable_vector(states[:, 9], states[:, 10])
        offset = self._mission_offset()
        return bool(np.all(self.mission.fence.contains_enu(load - offset, self.mission.home)))

    # ----------------------------------------------------------------- the mission's points
    def _mission_offset(self) -> FloatArray:
        """The mission's home in the autopilot's local ENU (zero until the autopilot's home is known)."""
        home = self.ap.telemetry.home
        if self.mission is None or home is None:
            return np.zeros(3)
        return np.asarray(enu_from_geodetic(*self.mission.home, home))

    def _references(self) -> FloatArray | None:
        """The mission's flying points in the autopilot's local frame, up to a landing item."""
        if self.mission is None:
            return None
        refs = self.mission.reference_points() + self._mission_offset()
        flying = [refs[0]]
        for point in refs[1:]:
            if point[2] - self._mission_offset()[2] < 0.5:
                break
            flying.append(point)
        return np.array(flying)

    def _set_target(self) -> None:
        refs = self._references()
        tm = self.ap.telemetry
        if refs is None:
            self.target_m = tm.position_m.copy() if np.all(np.isfinite(tm.position_m)) else None
        else:
            self.target_m = refs[min(self.waypoint, len(refs) - 1)].copy()
        # A leg (re)started from here: after a hold or a resume the vehicle may be off the mission's line.
        self.leg_start_m = tm.position_m.copy() if np.all(np.isfinite(tm.position_m)) else None
        self.target_yaw = float(tm.attitude_rad[2]) if math.isfinite(tm.attitude_rad[2]) else 0.0

    def _advance_waypoint(self, x: FloatArray) -> None:
        refs = self._references()
        if refs is None or self.target_m is None:
            return
        d = self.config.daemon
        far = np.linalg.norm(x[:3] - self.target_m) > d.waypoint_reached_m
        if far or np.linalg.norm(x[3:6]) > d.waypoint_settled_m_s:
            return
        log.info("waypoint_reached", index=self.waypoint, of=len(refs) - 1)
        self.flightlog.write("waypoint", index=self.waypoint, position=x[:3])
        if self.waypoint >= len(refs) - 1:
            self._apply(MissionComplete())
            return
        self.waypoint += 1
        self.leg_start_m, self.target_m = self.target_m, refs[self.waypoint].copy()

    # ----------------------------------------------------------------- autopilot commands
    async def _command_loop(self) -> None:
        while True:
            action = await self.commands.get()
            try:
                if action is Action.LAUNCH:
                    await self._launch()
                else:
                    await self._set_mode(_MODES[action])
            except CommandError as exc:
                log.error("autopilot_command_failed", action=action.value, error=str(exc))
                self.flightlog.write("command_failed", action=action.value, error=str(exc))
                if action is Action.LAUNCH:
                    self._apply(LaunchFailed(str(exc)))

    async def _set_mode(self, mode: str) -> None:
        try:
            await self.ap.commander.set_mode(mode)
        except CommandError:
            if mode != "BRAKE":
                raise
            await self.ap.commander.set_mode("LOITER")  # BRAKE may be refused (no position): LOITER holds too

    async def _launch(self) -> None:
        tm, c = self.ap.telemetry, self.ap.commander
        refs = self._references()
        if refs is None and not tm.in_air:
            raise CommandError("no mission to take off for: fly the vehicle up by hand, then start")
        height = float(refs[0][2]) if refs is not None else float(tm.position_m[2])
        if not (tm.in_air and tm.armed and tm.mode is not None and getattr(tm.mode, "name", "") == "GUIDED"):
            await c.set_mode("GUIDED")
            if not tm.armed:
                await c.arm()
            if not tm.in_air:
                await c.takeoff(height)
        await self._heartbeat_shows_guided_armed()
        start = tm.autopilot_boot_s
        while abs(tm.position_m[2] - height) > self.config.daemon.waypoint_reached_m:
            name = getattr(tm.mode, "name", str(tm.mode))
            if name != "GUIDED" or not tm.armed:
                raise CommandError(f"pilot took over during the launch (mode {name}, armed {tm.armed})")
            if tm.autopilot_boot_s - start > LAUNCH_TIMEOUT_S:
                raise CommandError(f"not at {height:.1f} m after {LAUNCH_TIMEOUT_S:g} s")
            await asyncio.sleep(0.05)
        await self._wait_for_cable()
        if self.state is FlightState.TAKEOFF:
            self._set_target()
            self._apply(Airborne())

    async def _heartbeat_shows_guided_armed(self) -> None:
        """The acks came; the autopilot's next heartbeats carry the new mode and armed state."""
        tm = self.ap.telemetry
        deadline = time.monotonic() + HEARTBEAT_CATCH_UP_S
        while not (getattr(tm.mode, "name", "") == "GUIDED" and tm.armed):
            if time.monotonic() > deadline:
                raise CommandError(f"the heartbeat still shows {getattr(tm.mode, 'name', tm.mode)}, armed {tm.armed}")
            await asyncio.sleep(0.02)

    async def _wait_for_cable(self) -> None:
        """In the air, the estimator needs its history of detections before the NMPC may use it."""
        deadline = time.monotonic() + CABLE_IN_AIR_TIMEOUT_S
        while time.monotonic() - self.cable.latest_s > self.limits.predict_after_s:
            if time.monotonic() > deadline:
                raise CommandError(f"no valid cable estimate {CABLE_IN_AIR_TIMEOUT_S:g} s after reaching the height")
            await asyncio.sleep(0.02)

    # ----------------------------------------------------------------- vehicle events
    async def _watch_vehicle(self) -> None:
        was_up = False
        while True:
            up = self.ap.configured.is_set() and self.ap.link.connected.is_set()
            if up != was_up:
                self._apply(LinkUp() if up else LinkDown())
                was_up = up
            tm = self.ap.telemetry
            if up and tm.mode is not None:
                vehicle = VehicleMode(getattr(tm.mode, "name", str(tm.mode)), tm.armed)
                if vehicle != self.vehicle:
                    self.vehicle = vehicle
                    self.flightlog.write("vehicle_mode", mode=vehicle.mode, armed=vehicle.armed)
                    self._apply(vehicle)
                if not tm.armed and tm.landed_state == mav.MAV_LANDED_STATE_ON_GROUND:
                    self._apply(Touchdown())
            await asyncio.sleep(VEHICLE_WATCH_PERIOD_S)

    # ----------------------------------------------------------------- preflight
    async def _preflight_loop(self) -> None:
        while True:
            await asyncio.sleep(PREFLIGHT_PERIOD_S)
            if self.state not in (FlightState.CONNECTED, FlightState.READY) or not self.ap.configured.is_set():
                continue
            try:
                await self._read_params()
            except CommandError as exc:
                self._preflight_result(False, f"parameters: {exc}", [])
                continue
            report = check(self._preflight_snapshot())
            self._preflight_result(report.passed, report.reason, report.warnings)

    async def _read_params(self) -> None:
        for name in AUDITED_PARAMS:
            if name not in self.params:
                self.params[name] = await self.ap.commander.get_param(name)

    def _preflight_snapshot(self) -> PreflightSnapshot:
        tm, d, heartbeat = self.ap.telemetry, self.config.daemon, self.ap.link.autopilot_heartbeat
        refs = self._references()
        in_fence = True
        if self.mission is not None and refs is not None:
            in_fence = bool(np.all(self.mission.fence.contains_enu(refs - self._mission_offset(), self.mission.home)))
        # On the ground the load lies there: the estimator must run, not yet see a hanging cable.
        now = time.monotonic()
        running_for = now - self.cable.updating_since_s if now - self.cable.any_s < 0.1 else 0.0
        return PreflightSnapshot(
            params=dict(self.params), camera_event_age_s=self.intake.event_age_s(),
            estimator_running_for_s=max(running_for, 0.0), ekf_position_ok=tm.ekf_position_ok,
            battery_pct=tm.battery_remaining_pct,
            references_m=(refs - self._mission_offset()) if refs is not None else np.zeros((0, 3)),
            references_in_fence=in_fence, max_tilt_rad=self.config.nmpc.max_tilt_rad,
            vehicle_type=None if heartbeat is None else int(heartbeat.type),
            max_guid_timeout_s=d.max_guid_timeout_s, estimator_ready_s=d.estimator_ready_s,
            return_below_pct=self.limits.return_below_pct)

    def _preflight_result(self, passed: bool, reason: str, warnings: list[str]) -> None:
        if passed != self.preflight_passed or reason != self.preflight_reason:
            log.info("preflight", passed=passed, reason=reason, warnings=warnings)
            self.flightlog.write("preflight", passed=passed, reason=reason, warnings=warnings)
        self.preflight_passed, self.preflight_reason = passed, reason
        self._apply(PreflightResult(passed, reason))
        if passed and self.auto_start and self.state is FlightState.READY:
            log.info("auto_start")
            self._apply(OperatorStart())

    # ----------------------------------------------------------------- health and failsafes
    async def _health_loop(self) -> None:
        period = 1.0 / self.config.daemon.health_hz
        next_log = 0.0
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            self._watch_worker(now)
            health = self._check_health(now)
            self.notifier.watchdog()
            if now >= next_log:
                next_log = now + HEALTH_LOG_PERIOD_S
                self._log_health(health)

    def _check_health(self, now: float) -> Health:
        health = self._health(now)
        self._deliver_verdict(evaluate(health, self.limits))
        return health

    def _health(self, now: float) -> Health:
        view, tm = self.cable, self.ap.telemetry
        # Before the first message there is no link to lose (IDLE handles that); after it, silence counts.
        last = self.ap.link.last_autopilot_s
        silent = now - last if math.isfinite(last) else 0.0
        return Health(
            estimate_age_s=now - view.latest_s, estimate_quality=view.quality(),
            cable_angle_rad=view.sustained_angle(now),
            camera_ok=self.source.healthy(), estimator_ok=self._worker_ok(now),
            nmpc_failures_in_row=self.nmpc_failures_in_row,
            autopilot_silent_s=silent,
            battery_pct=tm.battery_remaining_pct, predicted_load_in_fence=self.predicted_load_in_fence)

    def _deliver_verdict(self, verdict: Verdict) -> None:
        key = (verdict.tier, self.state)
        if verdict.tier != self.verdict.tier:
            log.info("verdict", tier=verdict.tier.name, reason=verdict.reason)
            self.flightlog.write("verdict", tier=verdict.tier.name, reason=verdict.reason)
        self.verdict = verdict
        if key != self._verdict_sent:
            self._verdict_sent = key
            self._apply(SafetyVerdict(verdict))

    def _worker_ok(self, now: float) -> bool:
        return self.worker.alive and self.worker.stats().heartbeat_age_s < WORKER_STALL_S

    def _watch_worker(self, now: float) -> None:
        if self._worker_ok(now) or (now - self._worker_started_s < 10.0 and self.worker.alive):
            return  # healthy, or still importing (a spawned process takes seconds to start on a Jetson)
        if self._worker_restart_at is None:
            delay = self._worker_policy.after_run(now - self._worker_started_s)
            log.error("estimator_worker_down", alive=self.worker.alive, restart_in_s=delay)
            self.flightlog.write("estimator_down", alive=self.worker.alive, restart_in_s=delay)
            self._worker_restart_at = now + (delay if delay is not None else math.inf)
        if now >= self._worker_restart_at:
            self.worker.start()
            self._worker_started_s, self._worker_restart_at = now, None
            self.cable.valid_since_s = math.inf
            log.info("estimator_worker_restarted", restarts=self.worker.restarts)

    def _log_health(self, health: Health) -> None:
        stats = self.worker.stats()
        e2e = list(self.ap.sender.end_to_end_s)[-100:]
        fields = {"state": self.state.value, "tier": self.verdict.tier.name, "reason": self.verdict.reason,
                  "events": self.intake.events, "events_dropped": stats.events_dropped + self.intake.dropped,
                  "events_skipped": stats.events_skipped,
                  "estimates": stats.updates, "results_dropped": stats.results_dropped,
                  "worker_restarts": stats.restarts, "source": self.source.describe(),
                  "estimate_age_ms": 1000 * health.estimate_age_s if math.isfinite(health.estimate_age_s) else None,
                  "quality": health.estimate_quality, "sent": self.ap.sender.sent,
                  "e2e_p50_ms": 1000 * float(np.median(e2e)) if e2e else None}
        self.flightlog.write("health", **fields)
        self.notifier.status(f"{self.state.value.upper()}: {self.verdict.reason}")

    # ----------------------------------------------------------------- flight log and telemetry record
    async def _log_loop(self) -> None:
        last_sync = time.monotonic()
        while True:
            await asyncio.sleep(TELEMETRY_LOG_PERIOD_S)
            tm = self.ap.telemetry
            truth = tm.cable_truth
            self.flightlog.write(
                "telemetry", boot_s=tm.autopilot_boot_s, position=tm.position_m, velocity=tm.velocity_m_s,
                attitude=tm.attitude_rad, mode=self.vehicle.mode if self.vehicle else None, armed=tm.armed,
                battery_pct=tm.battery_remaining_pct, state=self.state.value, waypoint=self.waypoint,
                truth=None if truth is None else [truth.t_boot_s, truth.phi_L, truth.theta_L, truth.phi_L_dot,
                                                  truth.theta_L_dot])
            self.flightlog.flush()
            if time.monotonic() - last_sync > 5.0:
                last_sync = time.monotonic()
                with contextlib.suppress(OSError, ValueError):
                    await asyncio.to_thread(os.fsync, self.flightlog.fileno())

    # ----------------------------------------------------------------- the operator
    async def _operator(self, command: str) -> dict[str, Any]:
        before = self.state
        if command == "start":
            if self.state is not FlightState.READY:
                why = f" (preflight: {self.preflight_reason})" if self.state is FlightState.CONNECTED else ""
                return {"ok": False, "error": f"cannot start in state {self.state.value}{why}"}
            self._apply(OperatorStart())
        elif command == "stop":
            self._apply(OperatorStop())
        elif command == "resume":
            self._apply(OperatorResume())
        elif command == "status":
            return {"ok": True, **self.status()}
        if self.state is before and command != "status":
            return {"ok": False, "error": f"{command} does nothing in state {self.state.value}"}
        return {"ok": True, "state": self.state.value}

    def status(self) -> dict[str, Any]:
        tm = self.ap.telemetry
        return {"state": self.state.value, "tier": self.verdict.tier.name, "reason": self.verdict.reason,
                "preflight": self.preflight_reason, "vehicle_mode": self.vehicle.mode if self.vehicle else None,
                "armed": tm.armed, "position_m": [round(float(v), 2) for v in tm.position_m],
                "waypoint": self.waypoint, "events": self.intake.events, "sent": self.ap.sender.sent}


def _triple(v: FloatArray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


class _StopRequested(Exception):  # noqa: N818 (a signal, not an error)
    """Raised inside the TaskGroup to cancel every task when the daemon is asked to stop."""


def _ms(seconds: float) -> float | None:
    return round(1000 * seconds, 3) if math.isfinite(seconds) else None
