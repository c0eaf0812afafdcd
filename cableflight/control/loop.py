"""One control step: the NMPC on the best cable state there is, or the fallback when it cannot answer.

The mission's failsafe verdict chooses the cable state (mission/states.py Action.CONTROL_*): the estimate,
the NMPC's own prediction of the cable from its previous solution (a short gap in the estimates), or a
hanging cable (no swing feedback). A failed, non-finite or late solve (past `deadline_s`) is not used:
the fallback position hold answers instead, and the failures in a row are counted for the failsafes.
Pure: time and the measurements come in as arguments; the caller runs it in a thread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.control.fallback import FallbackGains, hold_position
from cableflight.control.model import hover_input, hover_state
from cableflight.control.nmpc import Nmpc, NmpcResult
from cableflight.mission.states import Action

__all__ = ["ControlLoop", "ControlOutput"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ControlOutput:
    u: FloatArray  # roll, pitch, yaw targets (rad, FLU in ENU), climb rate (m/s): always finite
    source: str  # "nmpc" or "fallback"
    cable_used: FloatArray  # the cable state the NMPC was given
    solve_time_s: float
    failures_in_row: int
    status: str
    predicted_states: FloatArray | None = None  # the NMPC's trajectory over the horizon (None: fallback)


class ControlLoop:
    def __init__(self, nmpc: Nmpc, deadline_s: float, fallback: FallbackGains | None = None) -> None:
        self.nmpc, self.deadline_s, self.fallback = nmpc, deadline_s, fallback or FallbackGains()
        self.failures_in_row = 0
        self._last: NmpcResult | None = None
        self._last_t: float | None = None

    def step(self, now_s: float, vehicle: FloatArray, cable: FloatArray | None, mode: Action,
             target_m: FloatArray, yaw_rad: float, tension_N: float) -> ControlOutput:
        """vehicle: position, velocity, roll, pitch, yaw (9, ENU/FLU); cable: phi, theta and rates or None."""
        elapsed = 0.0 if self._last_t is None else now_s - self._last_t
        cable_state = self._cable_for(mode, cable, elapsed)
        x = np.concatenate([vehicle, cable_state])
        result = self.nmpc.solve(x, hover_state(target_m, yaw_rad), tension_N, elapsed)
        late = result.solve_time_s > self.deadline_s
        finite = bool(np.all(np.isfinite(result.u)))
        if result.ok and not late and finite:
            self.failures_in_row = 0
            self._last, self._last_t = result, now_s
            return ControlOutput(result.u, "nmpc", cable_state, result.solve_time_s, 0, result.status, result.states)
        self.failures_in_row += 1
        if not (result.ok and finite):
            self.nmpc.reset()  # a failed solve's iterate would only mislead the next one; a late one is fine
        self._last, self._last_t = None, now_s
        hover = float(hover_input(self.nmpc.ocp.spec.params, tension_N)[3])
        safe_x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        u = hold_position(safe_x, target_m, yaw_rad, self.fallback, hover)
        if result.ok and not finite:
            status = "non-finite answer"
        else:
            status = f"late ({1000 * result.solve_time_s:.1f} ms)" if result.ok and late else result.status
        return ControlOutput(u, "fallback", cable_state, result.solve_time_s, self.failures_in_row, status)

    def prepare(self, tension_N: float, next_step_in_s: float) -> float:
        """Between steps: the NMPC's preparation for a step next_step_in_s after the last one (RTI's
        preparation phase, off the path from the measurement to the command). Returns its time, s."""
        return self.nmpc.prepare(tension_N, next_step_in_s)

    def warm_up(self, vehicle: FloatArray, target_m: FloatArray, yaw_rad: float, tension_N: float,
                iterations: int = 5) -> float:
        """Solve from a cold start a few times, answers unused, so the first streamed solve is warm (a cold
        RTI on a 5 m step takes several active-set passes). Returns the last solve's time."""
        self.nmpc.reset()
        x = np.concatenate([vehicle, np.zeros(4)])
        solve_s = 0.0
        for _ in range(iterations):
            result = self.nmpc.solve(x, hover_state(target_m, yaw_rad), tension_N, 0.0)
            solve_s = result.solve_time_s
        self._last, self._last_t, self.failures_in_row = None, None, 0
        return solve_s

    def _cable_for(self, mode: Action, cable: FloatArray | None, elapsed_s: float) -> FloatArray:
        if mode is Action.CONTROL_NO_SWING:
            return np.zeros(4)
        if mode is Action.CONTROL_PREDICT or cable is None or not bool(np.all(np.isfinite(cable))):
            return self._predicted_cable(elapsed_s)
        return np.asarray(cable, dtype=float)

    def _predicted_cable(self, elapsed_s: float) -> FloatArray:
        """The cable state the previous solution predicted for now (hanging if there is none)."""
        if self._last is None:
            return np.zeros(4)
        dt = self.nmpc.ocp.spec.dt_s
        states = self._last.states
        s = min(max(elapsed_s / dt, 0.0), len(states) - 1.0)
        lo = math.floor(s)
        hi = min(lo + 1, len(states) - 1)
        frac = s - lo
        return np.asarray((1 - frac) * states[lo, 9:13] + frac * states[hi, 9:13])
