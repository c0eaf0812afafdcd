"""The NMPC flying the truthful plant through a list of waypoints: the harness for the benchmark, the
Fig. 8 study and the closed-loop tests. Pure and deterministic for a seed; no clock, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from cableflight.control.model import hover_state
from cableflight.control.nmpc import Nmpc
from cableflight.sim.feedback import CableFeedback, FeedbackModel
from cableflight.sim.plant import Plant

__all__ = ["ClosedLoop", "ClosedLoopRun", "Waypoint", "fly"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Waypoint:
    """Reach `position_m` (W, ENU) within `radius_m` at below `speed_m_s`, then move on."""

    position_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    radius_m: float = 0.3
    speed_m_s: float = 0.3


@dataclass
class ClosedLoopRun:
    """What happened, one row per control step."""

    t_s: list[float] = field(default_factory=list)
    states: list[FloatArray] = field(default_factory=list)
    inputs: list[FloatArray] = field(default_factory=list)
    solve_times_s: list[float] = field(default_factory=list)
    waypoint_index: list[int] = field(default_factory=list)
    cost: float = 0.0
    failures: int = 0
    reached_all_s: float | None = None

    def swing_deg(self) -> FloatArray:
        """||eta_L|| of the true cable, as Fig. 8 plots it."""
        x = np.asarray(self.states)
        return np.asarray(np.degrees(np.hypot(x[:, 9], x[:, 10])))


class ClosedLoop:
    """One controller flying one plant, advanced a control step at a time (so several can run interleaved)."""

    def __init__(self, controller: Nmpc, plant: Plant, waypoints: list[Waypoint], control_period_s: float,
                 feedback: FeedbackModel, seed: int = 0, tension_from_load_cell: bool = True) -> None:
        self.controller, self.plant, self.waypoints = controller, plant, waypoints
        self.control_period_s = control_period_s
        self.tension_from_load_cell = tension_from_load_cell
        self.run = ClosedLoopRun()
        self._sensor = CableFeedback(feedback, seed)
        self._index, self._t, self._steps = 0, 0.0, 0
        self._u_prev: FloatArray | None = None

    def step(self) -> None:
        """Measure, solve, apply u (the previous one when a solve fails), advance the plant one period."""
        plant, run = self.plant, self.run
        truth = plant.state.model_state()
        self._sensor.observe(self._t, truth[9:])
        measured = truth.copy()
        measured[9:] = self._sensor.latest(self._t)
        wp = self.waypoints[self._index]
        ref = hover_state(wp.position_m, wp.yaw_rad)
        p = plant.params
        tension = plant.tension_N if self.tension_from_load_cell else p.load_mass_kg * p.gravity_m_s2
        result = self.controller.solve(measured, ref, tension, self.control_period_s if self._steps else 0.0)
        if result.ok:
            self._u_prev = result.u
        else:
            run.failures += 1
        u = self._u_prev if self._u_prev is not None else np.array([0.0, 0.0, wp.yaw_rad, 0.0])
        run.cost += self.controller.ocp.stage_cost(truth, u, ref, tension) * self.control_period_s
        run.t_s.append(self._t)
        run.states.append(truth)
        run.inputs.append(u)
        run.solve_times_s.append(result.solve_time_s)
        run.waypoint_index.append(self._index)
        self._advance_waypoint(truth, wp)
        plant.advance(u, self.control_period_s)
        self._t += self.control_period_s
        self._steps += 1

    def _advance_waypoint(self, truth: FloatArray, wp: Waypoint) -> None:
        if not _reached(truth, wp):
            return
        if self._index < len(self.waypoints) - 1:
            self._index += 1
        elif self.run.reached_all_s is None:
            self.run.reached_all_s = self._t


def fly(controller: Nmpc, plant: Plant, waypoints: list[Waypoint], duration_s: float, control_period_s: float,
        feedback: FeedbackModel, seed: int = 0, tension_from_load_cell: bool = True) -> ClosedLoopRun:
    """Run one closed loop for duration_s and return what happened."""
    loop = ClosedLoop(controller, plant, waypoints, control_period_s, feedback, seed, tension_from_load_cell)
    for _ in range(round(duration_s / control_period_s)):
        loop.step()
    return loop.run


def _reached(x: FloatArray, wp: Waypoint) -> bool:
    return bool(np.linalg.norm(x[:3] - np.asarray(wp.position_m)) <= wp.radius_m
                and np.linalg.norm(x[3:6]) <= wp.speed_m_s)
