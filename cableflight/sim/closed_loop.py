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

__all__ = ["ClosedLoopRun", "Waypoint", "fly"]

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


def fly(controller: Nmpc, plant: Plant, waypoints: list[Waypoint], duration_s: float, control_period_s: float,
        feedback: FeedbackModel, seed: int = 0, tension_from_load_cell: bool = True) -> ClosedLoopRun:
    """Run the loop for duration_s: measure, solve, apply u (the previous one when a solve fails)."""
    run = ClosedLoopRun()
    sensor = CableFeedback(feedback, seed)
    index, t, u_prev = 0, 0.0, None
    steps = round(duration_s / control_period_s)
    for step in range(steps):
        truth = plant.state.model_state()
        sensor.observe(t, truth[9:])
        measured = truth.copy()
        measured[9:] = sensor.latest(t)
        wp = waypoints[index]
        ref = hover_state(wp.position_m, wp.yaw_rad)
        tension = plant.tension_N if tension_from_load_cell else plant.params.load_mass_kg * plant.params.gravity_m_s2
        result = controller.solve(measured, ref, tension, control_period_s if step else 0.0)
        if result.ok:
            u_prev = result.u
        else:
            run.failures += 1
        u = u_prev if u_prev is not None else np.array([0.0, 0.0, wp.yaw_rad, 0.0])
        run.cost += controller.ocp.stage_cost(truth, u, ref, tension) * control_period_s
        for name, value in (("t_s", t), ("states", truth), ("inputs", u), ("solve_times_s", result.solve_time_s),
                            ("waypoint_index", index)):
            getattr(run, name).append(value)
        if _reached(truth, wp):
            if index == len(waypoints) - 1:
                if run.reached_all_s is None:
                    run.reached_all_s = t
            else:
                index += 1
        plant.advance(u, control_period_s)
        t += control_period_s
    return run


def _reached(x: FloatArray, wp: Waypoint) -> bool:
    return bool(np.linalg.norm(x[:3] - np.asarray(wp.position_m)) <= wp.radius_m
                and np.linalg.norm(x[3:6]) <= wp.speed_m_s)
