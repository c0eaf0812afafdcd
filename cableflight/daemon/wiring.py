"""The daemon, wired: its parts, the arrows between them, and the one place the mission state changes.

    source ──events──> EventIntake ──ring──> estimator process ──estimates──> CableFeed ──> Control ──> autopilot
       ^                                        ^                                            ^   |
       └──── telemetry (the simulated camera) ──┴── attitude (CableFeed) ──── Autopilot ─────┘   └── Route
    Vehicle (modes, launch, watch)   Preflight   HealthWatch (failsafes, watchdogs)   FlightRecord   operator

Each part is one concern with its state and its task (daemon/*.py); this file only builds them and runs
their tasks in one TaskGroup. The mission state (mission/states.py) changes only in `_apply`,
synchronously, so every producer sees one order; actions that talk to the autopilot go to the vehicle's
bounded command queue. The daemon starts in IDLE and streams only in ACTIVE with the vehicle in GUIDED and
armed, after an operator's start. It never imports the simulator: the simulated camera is a source like
the DAVIS, made by `make_source` from config.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time
from pathlib import Path

from cableflight.config import Config
from cableflight.daemon.cable_feed import CableFeed
from cableflight.daemon.control import Control
from cableflight.daemon.flight import Flight
from cableflight.daemon.health import HealthWatch
from cableflight.daemon.operator_commands import OperatorCommands
from cableflight.daemon.preflight import Preflight
from cableflight.daemon.record import FlightRecord, make_recorder
from cableflight.daemon.route import Route
from cableflight.daemon.vehicle import Vehicle
from cableflight.estimation.worker import EstimatorWorker
from cableflight.flightlog import FlightLog
from cableflight.logs import get_logger
from cableflight.mavlink.autopilot import Autopilot
from cableflight.mission.failsafe import Verdict, limits_from_config
from cableflight.mission.plan import Mission
from cableflight.mission.states import Action, Event, FlightState, transition
from cableflight.runtime.operator import OperatorServer
from cableflight.runtime.sd_notify import Notifier
from cableflight.runtime.sources import EventIntake, EventSource, make_source

__all__ = ["Daemon"]

log = get_logger("cableflight.daemon")
GIL_SWITCH_S = 0.0005


class Daemon:
    def __init__(self, config: Config, mission: Mission | None = None, connect: str | None = None,
                 auto_start: bool = False, state_dir: Path | None = None, operator_socket: Path | None = None,
                 notifier: Notifier | None = None, exit_when_done: bool = False) -> None:
        d = config.daemon
        self.exit_when_done = exit_when_done  # stop once DONE (fly --exit-when-done), else wait for the next
        self.state_dir = Path(state_dir or d.state_dir)
        self.flightlog = FlightLog(self.state_dir / "logs", max_bytes=d.log_max_mb << 20, sync_interval_s=math.inf,
                                   keep_bytes=d.log_keep_mb << 20)
        self.worker = EstimatorWorker(config)
        self.recorder = make_recorder(config, self.state_dir)
        self.intake = EventIntake(self.worker, self.recorder)
        self.source: EventSource = make_source(config, self.intake, self.flightlog.write)
        mav_cfg = config.mavlink if connect is None else config.mavlink.model_copy(update={"connect": connect})
        # The simulated copter streams its cable (and its load cell) as NAMED_VALUE_FLOAT only when asked.
        named_values = self.source.wants_cable_truth or d.tension_value_name is not None
        self.ap = Autopilot.from_config(mav_cfg, request_cable_truth=named_values)
        self.flight = Flight(config, mission, self.ap, self.flightlog, self._apply)
        limits = limits_from_config(config.failsafe)

        self.cable = CableFeed(self.worker, self.intake, self.source, self.flightlog, d.quality_window)
        self.route = Route(mission, self.ap.telemetry, d.waypoint_reached_m, d.waypoint_settled_m_s, d.max_lead_m)
        self.control = Control(self.flight, self.cable, self.route, self.intake, limits,
                                on_alarm=lambda: self.health.check(time.monotonic()))
        self.health = HealthWatch(self.flight, self.cable, self.source, self.control, limits, notifier or Notifier())
        self.vehicle = Vehicle(self.flight, self.route, self.cable.view, limits.predict_after_s)
        self.preflight = Preflight(self.flight, self.route, self.cable.view, self.intake, limits, auto_start)
        self.record = FlightRecord(self.flight, self.route)
        self.operator_commands = OperatorCommands(self.flight, self.preflight, self.health, self.route, self.intake)
        self.operator = OperatorServer(Path(operator_socket or d.operator_socket), self.operator_commands)
        self.ap.subscribe(self.cable.on_telemetry)  # the attitude to the estimator
        self.source.subscribe(self.ap)  # the simulated camera's poses; the DAVIS needs none
        self.stopped = asyncio.Event()

    # ----------------------------------------------------------------- the mission state, in one place
    def _apply(self, event: Event) -> None:
        t = transition(self.flight.state, event)
        if t.state is self.flight.state and not t.actions:
            return
        previous, self.flight.state = self.flight.state, t.state
        if t.state is not previous:
            log.info("transition", frm=previous.value, to=t.state.value, reason=t.reason)
            self.flightlog.write("transition", frm=previous.value, to=t.state.value, reason=t.reason,
                                 event=type(event).__name__)
        for action in t.actions:
            self._act(action)
        if t.state is FlightState.DONE and self.exit_when_done:
            log.info("flight_done_exiting")
            self.stop()

    def _act(self, action: Action) -> None:
        if action is Action.STOP_STREAMING:
            self.ap.stop_streaming()
        elif action is Action.START_STREAMING:
            self.route.begin()
            self.control.begin()
        elif action in (Action.CONTROL_NORMAL, Action.CONTROL_PREDICT, Action.CONTROL_NO_SWING):
            self.control.mode = action
        elif action is Action.RUN_PREFLIGHT:
            self.preflight.reset()
        else:  # modes and the launch talk to the autopilot: not here
            self.vehicle.request(action)

    # ----------------------------------------------------------------- the TaskGroup
    async def run(self) -> None:
        log.info("daemon_starting", source=self.source.name, log=str(self.flightlog.path))
        # The solver runs in a thread; with Python's 5 ms switch interval it could wait that long for the GIL
        # each time the event loop holds it. 0.5 ms hands it over promptly at little cost.
        sys.setswitchinterval(GIL_SWITCH_S)
        self.cable.start()
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self.ap.run(), name="autopilot")
                tg.create_task(self.source.run(), name="event-source")
                tg.create_task(self.cable.run(), name="estimates")
                tg.create_task(self.control.run(), name="control")
                tg.create_task(self.vehicle.run_commands(), name="autopilot-commands")
                tg.create_task(self.vehicle.watch(), name="vehicle-watch")
                tg.create_task(self.preflight.run(), name="preflight")
                tg.create_task(self.health.run(), name="health")
                tg.create_task(self.record.run(), name="flight-log")
                tg.create_task(self.operator.run(), name="operator")
                await self.operator.ready.wait()
                self.health.notifier.ready("IDLE: waiting for the autopilot")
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
        self.cable.close()
        self.source.close()
        if self.recorder is not None:
            self.recorder.close()
        self.flightlog.write("stopped", state=self.flight.state.value)
        self.flightlog.close()

    @property
    def state(self) -> FlightState:
        return self.flight.state

    @property
    def verdict(self) -> Verdict:
        return self.health.verdict


class _StopRequested(Exception):  # noqa: N818 (a signal, not an error)
    """Raised inside the TaskGroup to cancel every task when the daemon is asked to stop."""
