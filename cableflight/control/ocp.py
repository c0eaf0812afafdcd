"""The optimal control problem of Eq. 14 by multiple shooting, shared by every solver back-end.

Decision vector w = [x_0, u_0, x_1, u_1, ..., x_N] (the stage order HPIPM needs); the cost is
1/2 sum_k ||x_k - x_ref,k||_Q^2 + ||u_k - u_hover||_R^2 + 1/2 ||x_N - x_ref,N||_P^2, with P from the
discrete Riccati equation at hover so a short horizon still sees the infinite-horizon cost to go.
Parameters p = [x_init (13), x_ref for every stage (13 (N+1)), tension_N].
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
import numpy.typing as npt
import scipy.linalg

from cableflight.control.model import IU_YAW, NU, NX, ModelParams, discrete_dynamics, hover_input, hover_state

__all__ = ["Ocp", "OcpSpec", "spec_from_config"]

if TYPE_CHECKING:
    from cableflight.config import Config

FloatArray = npt.NDArray[np.float64]
_CABLE_ANGLES = (9, 10)


@dataclass(frozen=True, slots=True)
class OcpSpec:
    """Everything that defines the OCP; two specs that compare equal build the same problem."""

    params: ModelParams
    intervals: int
    dt_s: float
    rk4_substeps: int
    state_weights: tuple[float, ...]
    input_weights: tuple[float, ...]
    input_min: tuple[float, float, float, float]
    input_max: tuple[float, float, float, float]
    # Hard bound on |phi_L| and |theta_L| from stage 1 on; None for none (the default: a hard state bound can
    # make the QP infeasible after a gust, and the cost already keeps the swing small).
    max_cable_angle_rad: float | None = None
    # The terminal weight is the hover Riccati solution (at this tension) times terminal_scale.
    nominal_tension_N: float = 4.9
    terminal_scale: float = 1.0
    # The yaw target stays this close to each stage's reference heading. Roll and pitch are boxed apart, so
    # yawing turns the box's corner towards the goal for up to sqrt(2) more tilt: the linearised QP sees only
    # that gain and would yaw by radians on a long leg, its next linearisation undoing it (chatter).
    max_yaw_offset_rad: float = float(np.pi)

    @property
    def horizon_s(self) -> float:
        return self.intervals * self.dt_s


def spec_from_config(config: Config) -> OcpSpec:
    """The OCP a config file describes: [vehicle], [cable] and [nmpc]."""
    v, n, c = config.vehicle, config.nmpc, config.cable
    params = ModelParams(mass_kg=v.mass_kg, cable_length_m=c.length_m, tau_roll_s=v.tau_roll_s,
                         tau_pitch_s=v.tau_pitch_s, tau_yaw_s=v.tau_yaw_s, gain_roll=v.gain_roll,
                         gain_pitch=v.gain_pitch, gain_yaw=v.gain_yaw, tau_z_s=v.tau_z_s, gain_z=v.gain_z,
                         thrust_compensates_load=v.hover_learns_load)
    weights = (*n.weight_position, *n.weight_velocity, *n.weight_attitude, n.weight_cable_angle,
               n.weight_cable_angle, n.weight_cable_rate, n.weight_cable_rate)
    return OcpSpec(params=params, intervals=n.intervals, dt_s=n.dt_s, rk4_substeps=n.rk4_substeps,
                   state_weights=weights, input_weights=n.weight_input,
                   input_min=(-n.max_tilt_rad, -n.max_tilt_rad, -2 * np.pi, -n.max_descent_m_s),
                   input_max=(n.max_tilt_rad, n.max_tilt_rad, 2 * np.pi, n.max_climb_m_s),
                   max_cable_angle_rad=n.max_cable_angle_rad, max_yaw_offset_rad=n.max_yaw_offset_rad,
                   nominal_tension_N=c.load_mass_kg * params.gravity_m_s2)


class Ocp:
    """The OCP's symbolic pieces and its numeric layout (bounds, references, shifting)."""

    def __init__(self, spec: OcpSpec) -> None:
        if len(spec.state_weights) != NX or len(spec.input_weights) != NU:
            raise ValueError(f"need {NX} state weights and {NU} input weights")
        self.spec = spec
        self.N = spec.intervals
        self.nw = NX * (self.N + 1) + NU * self.N
        self.np = NX + NX * (self.N + 1) + 1
        self.step = discrete_dynamics(spec.params, spec.dt_s, spec.rk4_substeps)
        self._q, self._r = np.asarray(spec.state_weights, dtype=float), np.asarray(spec.input_weights, dtype=float)
        self.Q, self.R = np.diag(self._q), np.diag(self._r)
        self.P = spec.terminal_scale * self._terminal_weight()
        self.x_index = np.array([np.arange(NX) + k * (NX + NU) for k in range(self.N + 1)])
        self.u_index = np.array([np.arange(NU) + NX + k * (NX + NU) for k in range(self.N)])
        self.hessian = self._hessian()
        self._stages_x, self._stages_u = np.arange(self.N + 1.0), np.arange(float(self.N))
        self.w_lb, self.w_ub = self._bounds()

    def _terminal_weight(self) -> FloatArray:
        """P of the discrete LQR at hover (the cost to go beyond the horizon, to first order)."""
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        tension = self.spec.nominal_tension_N
        f = self.step(x, u, tension)
        jac = ca.Function("hover_linearisation", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)])
        A, B = (np.asarray(m) for m in jac(hover_state([0, 0, 0]), hover_input(self.spec.params, tension)))
        # Eq. 5 has pure integrators in position and yaw: stabilisable, so the DARE has its solution.
        return np.asarray(scipy.linalg.solve_discrete_are(A, B, self.Q, self.R))

    def _hessian(self) -> FloatArray:
        H = np.zeros((self.nw, self.nw))
        for k in range(self.N):
            H[np.ix_(self.x_index[k], self.x_index[k])] = self.Q
            H[np.ix_(self.u_index[k], self.u_index[k])] = self.R
        H[np.ix_(self.x_index[self.N], self.x_index[self.N])] = self.P
        return H

    def _bounds(self) -> tuple[FloatArray, FloatArray]:
        lb, ub = np.full(self.nw, -np.inf), np.full(self.nw, np.inf)
        lb[self.u_index] = self.spec.input_min
        ub[self.u_index] = self.spec.input_max
        if self.spec.max_cable_angle_rad is not None:
            cable = self.x_index[1:][:, list(_CABLE_ANGLES)]
            lb[cable], ub[cable] = -self.spec.max_cable_angle_rad, self.spec.max_cable_angle_rad
        return lb, ub

    def bounds_around(self, refs: FloatArray, tension_N: float) -> tuple[FloatArray, FloatArray]:
        """Variable bounds with each stage's yaw input inside max_yaw_offset_rad of its reference."""
        lb, ub = self.w_lb.copy(), self.w_ub.copy()
        lo, hi = self.yaw_input_band(refs, tension_N)
        lb[self.u_index[:, IU_YAW]], ub[self.u_index[:, IU_YAW]] = lo, hi
        return lb, ub

    def bounds_for(self, x_init: FloatArray, refs: FloatArray, tension_N: float) -> tuple[FloatArray, FloatArray]:
        """bounds_around(refs) with x_0 pinned to the measured state."""
        lb, ub = self.bounds_around(refs, tension_N)
        lb[self.x_index[0]] = ub[self.x_index[0]] = x_init
        return lb, ub

    def yaw_input_band(self, refs: FloatArray, tension_N: float) -> tuple[FloatArray, FloatArray]:
        """(low, high) of the yaw input at each stage, shape (N,) each."""
        centre = self.input_reference(refs, tension_N)[:, IU_YAW]
        offset = self.spec.max_yaw_offset_rad / self.spec.params.gain_yaw
        return (np.maximum(centre - offset, self.spec.input_min[IU_YAW]),
                np.minimum(centre + offset, self.spec.input_max[IU_YAW]))

    def references(self, x_ref: npt.ArrayLike) -> FloatArray:
        """A reference state, or one per stage, as an (N+1, 13) array."""
        ref = np.asarray(x_ref, dtype=float)
        if ref.shape == (NX,):
            out = np.empty((self.N + 1, NX))
            out[:] = ref
            return out
        if ref.shape != (self.N + 1, NX):
            raise ValueError(f"x_ref must have shape ({NX},) or ({self.N + 1}, {NX}), got {ref.shape}")
        return ref

    def parameters(self, x_init: FloatArray, refs: FloatArray, tension_N: float) -> FloatArray:
        return np.concatenate([x_init, refs.ravel(), [tension_N]])

    def w_reference(self, refs: FloatArray, tension_N: float) -> FloatArray:
        """The stacked target of the cost: x_ref,k and u_hover at each stage's reference yaw."""
        w = np.empty(self.nw)
        w[self.x_index] = refs
        w[self.u_index] = self.input_reference(refs, tension_N)
        return w

    def initial_guess(self, x_init: FloatArray, refs: FloatArray, tension_N: float) -> FloatArray:
        """Hold the measured state with the hover input: a guess that any back-end can start from."""
        w = np.empty(self.nw)
        w[self.x_index] = x_init
        u = hover_input(self.spec.params, tension_N, refs[0, 8])
        u[IU_YAW] = x_init[8] / self.spec.params.gain_yaw
        w[self.u_index] = np.clip(u, self.spec.input_min, self.spec.input_max)
        return w

    def input_reference(self, refs: FloatArray, tension_N: float) -> FloatArray:
        """u_hover at each stage's reference yaw, shape (N, 4)."""
        u = np.empty((self.N, NU))
        u[:] = hover_input(self.spec.params, tension_N)
        u[:, IU_YAW] = refs[: self.N, 8] / self.spec.params.gain_yaw
        return u

    def shift_trajectory(self, X: FloatArray, U: FloatArray, intervals: float) -> tuple[FloatArray, FloatArray]:
        """(X, U) moved `intervals` (may be fractional) along the horizon; the tail repeats."""
        if intervals <= 0.0:
            return X.copy(), U.copy()
        S_x, S_u = self._shift_matrices(round(intervals, 9))
        return S_x @ X, S_u @ U

    @functools.lru_cache(maxsize=8)  # noqa: B019 - one Ocp per controller, alive as long as it is
    def _shift_matrices(self, intervals: float) -> tuple[FloatArray, FloatArray]:
        """Linear interpolation along the stages as matrices: a control loop shifts by the same amount each
        step, so the interpolation is two small products instead of a dozen array operations."""
        eye_x, eye_u = np.eye(self.N + 1), np.eye(self.N)
        return (_interp_rows(eye_x, np.minimum(self._stages_x + intervals, self.N)),
                _interp_rows(eye_u, np.minimum(self._stages_u + intervals, self.N - 1)))

    def shifted(self, w: FloatArray, intervals: float) -> FloatArray:
        """The previous solution moved `intervals` (may be fractional) along the horizon; the tail repeats."""
        if intervals <= 0.0:
            return w.copy()
        X, U = w[self.x_index], w[self.u_index]
        s_x = np.minimum(np.arange(self.N + 1) + intervals, self.N)
        s_u = np.minimum(np.arange(self.N) + intervals, self.N - 1)
        out = np.empty_like(w)
        out[self.x_index] = _interp_rows(X, s_x)
        out[self.u_index] = _interp_rows(U, s_u)
        return out

    def symbolic(self) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX]:
        """(w, p, cost, gaps) for a back-end that hands the whole NLP to a solver."""
        w, p = ca.MX.sym("w", self.nw), ca.MX.sym("p", self.np)
        refs = ca.reshape(p[NX : NX + NX * (self.N + 1)], NX, self.N + 1)
        tension = p[self.np - 1]
        w_ref: list[Any] = []
        for k in range(self.N):
            w_ref += [refs[:, k], self.hover_u(tension, refs[8, k])]
        w_ref.append(refs[:, self.N])
        err = w - ca.vertcat(*w_ref)
        cost = 0.5 * ca.dot(err, ca.mtimes(ca.DM(self.hessian), err))
        X = [w[self.x_index[k]] for k in range(self.N + 1)]
        U = [w[self.u_index[k]] for k in range(self.N)]
        stepped = self.step.map(self.N)(ca.horzcat(*X[:-1]), ca.horzcat(*U), tension)
        gaps = ca.vec(stepped - ca.horzcat(*X[1:]))
        return w, p, cost, gaps

    def hover_u(self, tension: Any, yaw_ref: Any) -> Any:
        """hover_input in CasADi symbols (SX or MX)."""
        prm = self.spec.params
        vz = 0.0 if prm.thrust_compensates_load else prm.tau_z_s * tension / (prm.mass_kg * prm.gain_z)
        return ca.vertcat(0.0, 0.0, yaw_ref / prm.gain_yaw, vz)

    def stage_linearisation(self) -> ca.Function:
        """(x, u, tension) -> (F(x, u), dF/dx, dF/du) of one shooting interval, as an SX function."""
        x, u, t = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("tension_N")
        f = self.step(x, u, t)
        return ca.Function("stage_linearisation", [x, u, t], [f, ca.jacobian(f, x), ca.jacobian(f, u)])

    def cost(self, w: FloatArray, refs: FloatArray, tension_N: float) -> float:
        """The objective of Eq. 14 at w (dynamics not checked)."""
        return self.trajectory_cost(w[self.x_index], w[self.u_index], refs, self.input_reference(refs, tension_N))

    def trajectory_cost(self, X: FloatArray, U: FloatArray, refs: FloatArray, u_ref: FloatArray) -> float:
        """The objective of Eq. 14 along states X (N+1, 13) and inputs U (N, 4)."""
        dx, du = X - refs, U - u_ref
        stage = float(np.sum(self._q * dx[:-1] ** 2) + np.sum(self._r * du**2))
        return 0.5 * (stage + float(dx[-1] @ self.P @ dx[-1]))

    def stage_cost(self, x: FloatArray, u: FloatArray, x_ref: FloatArray, tension_N: float) -> float:
        """The stage cost of Eq. 14 at one point: what a closed-loop run sums to compare controllers."""
        dx = x - x_ref
        du = u - hover_input(self.spec.params, tension_N, x_ref[8])
        return 0.5 * float(dx @ self.Q @ dx + du @ self.R @ du)


def _interp_rows(rows: FloatArray, at: FloatArray) -> FloatArray:
    lo = np.floor(at).astype(int)
    hi = np.minimum(lo + 1, len(rows) - 1)
    frac = (at - lo)[:, None]
    return np.asarray((1.0 - frac) * rows[lo] + frac * rows[hi])
