"""Solver back-ends for the OCP of Eq. 14, behind one `Nmpc` protocol and a name -> class table.

- "rti": real-time iteration, condensed. One Gauss-Newton SQP step per control step, linearised once at
  the shifted previous solution. The cost is quadratic in w, so the Gauss-Newton Hessian is the exact,
  constant cost Hessian; only the dynamics' Jacobians change, evaluated for all stages in one compiled
  call. The states are eliminated (x = Gamma du + free response) and the dense QP in the 4N inputs, whose
  only constraints are the input boxes, is solved by a warm-started primal-dual active set. As RTI is
  meant to run (Diehl's preparation and feedback phases), everything that does not depend on the
  measured state (linearising, condensing, the QP's Hessian and its factor) can be done by `prepare`
  between control steps; `solve` then only forms the gradient and solves the QP: the measured state
  enters the condensed QP linearly (the initial value embedding), so the answer is the same.
- "rti-hpipm": the same step on the sparse QP, solved by HPIPM (Riccati interior point). Slower through
  CasADi's interface, but it takes state bounds: the back-end for a hard cable-angle bound.
- "ipopt": the full NLP to convergence by IPOPT, warm-started in primal and dual: the reference.

A result carries its status; a failed or non-finite solve has ok=False and the caller must not send it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol, TypeAlias

import casadi as ca
import numpy as np
import numpy.typing as npt

from cableflight.control.boxqp import cholesky, solve_box_qp
from cableflight.control.compiled import CompileError, compiled, default_cache_dir
from cableflight.control.condensing import Condenser, LinearisationBuffers, RtiPreparation
from cableflight.control.model import IU_YAW, NU, NX
from cableflight.control.ocp import Ocp, OcpSpec

__all__ = ["BACKENDS", "CondensedRti", "HpipmRti", "IpoptNmpc", "Nmpc", "NmpcResult", "make_nmpc"]

FloatArray = npt.NDArray[np.float64]
# A CasADi plugin's options: scalars, per-stage lists (HPIPM's nx, nu) and nested plugin tables.
CasadiOption: TypeAlias = "bool | int | float | str | list[int] | dict[str, CasadiOption]"
CasadiOptions: TypeAlias = dict[str, CasadiOption]


@dataclass(frozen=True, slots=True)
class NmpcResult:
    """One solve: the first input to apply, the predicted trajectory, and how the solve went."""

    u: FloatArray
    ok: bool
    status: str
    iterations: int
    solve_time_s: float
    states: FloatArray
    inputs: FloatArray
    cost: float


class Nmpc(Protocol):
    """A receding-horizon controller: solve from the measured state, `elapsed_s` after the previous solve."""

    name: ClassVar[str]
    ocp: Ocp

    def solve(self, x_init: FloatArray, x_ref: npt.ArrayLike, tension_N: float, elapsed_s: float) -> NmpcResult: ...

    def prepare(self, tension_N: float, elapsed_s: float) -> float:
        """Do ahead, for a solve elapsed_s after the last, what does not need its measured state; returns
        the time it took (s)."""
        ...

    def reset(self) -> None: ...


@dataclass(frozen=True, slots=True)
class SolverOptions:
    """How a back-end runs, as opposed to what it solves (OcpSpec)."""

    # SQP steps per control step for the RTI back-ends: 1 is RTI; more iterate towards the NLP's solution.
    sqp_iterations: int = 1
    # Compile the CasADi functions to C (cached in cache_dir); falls back to the interpreter without gcc.
    compile: bool = True
    cache_dir: Path | None = None
    ipopt_max_iter: int = 200


class _WarmStart:
    """The previous solution, shifted by the time elapsed since it was computed."""

    def __init__(self, ocp: Ocp) -> None:
        self.ocp = ocp
        self.w: FloatArray | None = None

    def guess(self, x_init: FloatArray, refs: FloatArray, tension_N: float, elapsed_s: float) -> FloatArray:
        if self.w is None:
            return self.ocp.initial_guess(x_init, refs, tension_N)
        return self.ocp.shifted(self.w, elapsed_s / self.ocp.spec.dt_s)


# Eq. 4 is singular at phi_L = +-90 deg; a prediction beyond this has left the model's domain.
_MAX_PREDICTED_CABLE_ANGLE_RAD = np.radians(80.0)


def _checked(states: FloatArray, inputs: FloatArray, ok: bool, status: str, iterations: int, started: float,
             cost: float) -> NmpcResult:
    """The result, failed if the trajectory is not finite or has left the model's domain."""
    # One sum tells: NaN and inf propagate (a finite trajectory whose sum overflows has diverged anyway), and
    # the states are computed from the inputs, so a non-finite input shows in them.
    if ok and not math.isfinite(float(states.sum())):
        ok, status = False, "non_finite"
    elif ok and float(np.abs(states[:, 9:11]).max()) > _MAX_PREDICTED_CABLE_ANGLE_RAD:
        ok, status = False, "diverged"
    return NmpcResult(u=inputs[0].copy(), ok=ok, status=status, iterations=iterations,
                      solve_time_s=time.perf_counter() - started, states=states, inputs=inputs, cost=cost)


def _result(ocp: Ocp, w: FloatArray, ok: bool, status: str, iterations: int, started: float, cost: float) -> NmpcResult:
    if ok and not math.isfinite(float(w.sum())):  # a solver's states and inputs are separate unknowns
        ok, status = False, "non_finite"
    return _checked(w[ocp.x_index], w[ocp.u_index], ok, status, iterations, started, cost)


def _rejected(ocp: Ocp, x_init: FloatArray, started: float) -> NmpcResult | None:
    """A failed result for a measured state the OCP cannot start from, else None."""
    x = np.asarray(x_init, dtype=float)
    if x.shape != (NX,):
        raise ValueError(f"x_init must have shape ({NX},), got {x.shape}")
    if math.isfinite(float(x.sum())) and abs(x[9]) < _MAX_PREDICTED_CABLE_ANGLE_RAD:
        return None
    w = np.full(ocp.nw, np.nan)
    return _result(ocp, w, False, "bad_initial_state", 0, started, float("nan"))


def _maybe_compiled(function: ca.Function, options: SolverOptions) -> ca.Function:
    if not options.compile:
        return function
    try:
        return compiled(function, options.cache_dir or default_cache_dir())
    except CompileError:
        return function  # the interpreter computes the same numbers, only slower


class CondensedRti:
    """RTI on the condensed QP (inputs only), solved by a warm-started active set."""

    name: ClassVar[str] = "rti"

    def __init__(self, spec: OcpSpec, options: SolverOptions | None = None) -> None:
        if spec.max_cable_angle_rad is not None:
            raise ValueError("the condensed RTI back-end takes input bounds only; use rti-hpipm for a cable bound")
        self.options = options or SolverOptions()
        self.ocp = Ocp(spec)
        self._linearise = LinearisationBuffers(_maybe_compiled(self._build_linearise(), self.options), self.ocp)
        N = self.ocp.N
        self._q_sqrt = np.sqrt(np.tile(np.asarray(spec.state_weights), N - 1))
        self._scaled = np.empty((NX * (N - 1), NU * N))
        self._condense = Condenser(N)
        self._prepared: RtiPreparation | None = None
        self._H = np.empty((NU * N, NU * N))
        self._diagonal = np.diag_indices(NU * N)
        self._previous: tuple[FloatArray, FloatArray] | None = None
        self._r_diag = np.tile(np.asarray(spec.input_weights), N)
        self._u_min, self._u_max = np.tile(spec.input_min, N), np.tile(spec.input_max, N)

    def _build_linearise(self) -> ca.Function:
        """(X (13, N), U (4, N), tension) -> (F, A, B) for every interval: F (13, N), A (13, 13 N), B (13, 4 N).

        One stage function mapped over the horizon, not N inlined copies: the compiled loop stays in the
        instruction cache between control steps (the unrolled version ran 40 % slower interleaved with
        other work) and compiles in a second instead of tens.
        """
        ocp = self.ocp
        x, u, t = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("tension_N")
        f, a, b = ocp.stage_linearisation()(x, u, t)
        # Dense outputs: the numpy buffers below receive every entry, structural zeros included.
        stage = ca.Function("rti_stage", [x, u, t], [ca.densify(f), ca.densify(a), ca.densify(b)])
        X, U, T = ca.MX.sym("X", NX, ocp.N), ca.MX.sym("U", NU, ocp.N), ca.MX.sym("tension_N")
        outs = stage.map(ocp.N)(X, U, T)
        return ca.Function(f"rti_linearise_{ocp.N}", [X, U, T], list(outs))

    def solve(self, x_init: FloatArray, x_ref: npt.ArrayLike, tension_N: float, elapsed_s: float) -> NmpcResult:
        started = time.perf_counter()
        if (rejected := _rejected(self.ocp, x_init, started)) is not None:
            return rejected
        ocp = self.ocp
        refs = ocp.references(x_ref)
        u_ref = ocp.input_reference(refs, tension_N)
        prepared, self._prepared = self._prepared, None
        if prepared is None or not prepared.fits(tension_N, elapsed_s, ocp.spec.dt_s):
            prepared = self._preparation(*self._guess(x_init, refs, tension_N, elapsed_s), tension_N, elapsed_s)
        ok, status = True, "ok"
        X, U = prepared.X, prepared.U
        for iteration in range(self.options.sqp_iterations):
            with np.errstate(all="ignore"):  # a diverging linearisation is reported below, not warned about
                if iteration:  # more SQP steps: each linearised at the last
                    prepared = self._preparation(X, U, tension_N, elapsed_s)
                step = self._feedback(prepared, x_init, refs, u_ref, tension_N)
            if step is None:
                ok, status = False, "qp_failed"
                break
            X, U = step
        result = _checked(X, U, ok, status, self.options.sqp_iterations, started,
                          ocp.trajectory_cost(X, U, refs, u_ref))
        self._previous = (X, U) if result.ok else None
        return result

    def prepare(self, tension_N: float, elapsed_s: float) -> float:
        """The preparation phase for a solve elapsed_s after the last: linearised at the last solution shifted
        by elapsed_s, condensed, the Hessian factorised. Nothing to do before a first solve (its guess
        comes from the measured state), or after a failed one."""
        started = time.perf_counter()
        self._prepared = None
        if self._previous is not None:
            X, U = self.ocp.shift_trajectory(*self._previous, elapsed_s / self.ocp.spec.dt_s)
            with np.errstate(all="ignore"):
                self._prepared = self._preparation(X, U, tension_N, elapsed_s)
        return time.perf_counter() - started

    def _guess(self, x_init: FloatArray, refs: FloatArray, tension_N: float,
               elapsed_s: float) -> tuple[FloatArray, FloatArray]:
        if self._previous is None:
            w = self.ocp.initial_guess(x_init, refs, tension_N)
            return w[self.ocp.x_index], w[self.ocp.u_index]
        return self.ocp.shift_trajectory(*self._previous, elapsed_s / self.ocp.spec.dt_s)

    def _preparation(self, X: FloatArray, U: FloatArray, tension_N: float, elapsed_s: float) -> RtiPreparation:
        """Linearise at (X, U), condense, and form what of the dense QP does not depend on x_init or the
        references: H = Gamma' Qbar Gamma + Rbar with its Cholesky factor, and the maps from the state error
        to the gradient.

        dx_k = free_k + Phi_k dx_0 + Gamma_k du: one product of the weighted Gamma with itself gives the
        Hessian (it dominates: 247 x 80 x 80 at N = 20; dsyrk's upper triangle plus the symmetrising copy
        measured no faster). Persistent buffers for the big products: memory still in cache beat fresh
        arrays by ~20 % when the step runs between other work (the daemon's case).
        """
        N, P = self.ocp.N, self.ocp.P
        F, A, B = self._linearise(X[:N], U, tension_N)
        response = self._condense(A, B, F - X[1:])
        gamma = response[:, :, 1 + NX:]
        weighted = self._scaled
        np.multiply(gamma[1:N], self._q_sqrt.reshape(N - 1, NX, 1), out=weighted.reshape(N - 1, NX, -1))
        H = np.matmul(weighted.T, weighted, out=self._H)
        last_P = gamma[N].T @ P
        H += last_P @ gamma[N]
        H[self._diagonal] += self._r_diag
        return RtiPreparation(X, U, tension_N, elapsed_s, X + response[:, :, 0], response[:, :, 1 : 1 + NX],
                              gamma, H, cholesky(H), weighted, last_P)

    def _feedback(self, prep: RtiPreparation, x_init: FloatArray, refs: FloatArray, u_ref: FloatArray,
                  tension_N: float) -> tuple[FloatArray, FloatArray] | None:
        """The feedback phase: the state error along the free response from x_init, the gradient, the QP."""
        N = self.ocp.N
        error = prep.free + prep.initial @ (x_init - prep.X[0]) - refs
        g = (prep.weighted.T @ (self._q_sqrt * error[1:N].ravel()) + prep.last_P @ error[N]
             + self._r_diag * (prep.U - u_ref).ravel())
        du = prep.U.ravel()
        # The yaw entries of the input box follow each solve's references; the others never change.
        self._u_min[IU_YAW::NU], self._u_max[IU_YAW::NU] = self.ocp.yaw_input_band(refs, tension_N)
        qp = solve_box_qp(prep.H, g, self._u_min - du, self._u_max - du, factor=prep.factor)
        if not qp.ok:
            return None
        return refs + error + prep.gamma @ qp.x, prep.U + qp.x.reshape(N, NU)

    def reset(self) -> None:
        self._previous = None
        self._prepared = None


class HpipmRti:
    """RTI on the sparse multiple-shooting QP, solved by HPIPM through CasADi; takes state bounds."""

    name: ClassVar[str] = "rti-hpipm"

    def __init__(self, spec: OcpSpec, options: SolverOptions | None = None) -> None:
        self.options = options or SolverOptions()
        self.ocp = Ocp(spec)
        self._warm = _WarmStart(self.ocp)
        self._h = ca.sparsify(ca.DM(self.ocp.hessian))
        prepare, a_sparsity = self._build_prepare()
        self._prepare = _maybe_compiled(prepare, self.options)
        N = self.ocp.N
        qp_opts: CasadiOptions = {
                   "N": N, "nx": [NX] * (N + 1), "nu": [NU] * N + [0], "ng": [0] * (N + 1), "error_on_fail": False,
                   # CasADi's interface boxes every state; "infinite" bounds become +-inf. At 1e8 HPIPM's
                   # interior point never met its tolerance, at 1e4 (far beyond any step) it converges.
                   "inf": 1e4, "hpipm": {"mode": "speed_abs", "iter_max": 50}}
        self._qp = ca.conic("nmpc_qp", "hpipm", {"h": self._h.sparsity(), "a": a_sparsity}, qp_opts)

    def _build_prepare(self) -> tuple[ca.Function, ca.Sparsity]:
        """(w, p, lb, ub) -> (QP gradient, constraint matrix, gap bounds, step bounds) as one SX function."""
        ocp, N = self.ocp, self.ocp.N
        w, p = ca.SX.sym("w", ocp.nw), ca.SX.sym("p", ocp.np)
        lb, ub = ca.SX.sym("lb", ocp.nw), ca.SX.sym("ub", ocp.nw)
        x_init, tension = p[:NX], p[ocp.np - 1]
        stage = ocp.stage_linearisation()
        rows, gaps = [], []
        for k in range(N):
            f, a, b = stage(w[ocp.x_index[k]], w[ocp.u_index[k]], tension)
            rows.append(ca.horzcat(ca.SX(NX, (NX + NU) * k), a, b, -ca.SX.eye(NX), ca.SX(NX, (NX + NU) * (N - k - 1))))
            gaps.append(f - w[ocp.x_index[k + 1]])
        a_matrix = ca.vertcat(*rows)
        refs = ca.reshape(p[NX : NX + NX * (N + 1)], NX, N + 1)
        w_ref: list[Any] = []
        for k in range(N):
            w_ref += [refs[:, k], ocp.hover_u(tension, refs[8, k])]
        w_ref.append(refs[:, N])
        gradient = ca.mtimes(ca.SX(self._h), w - ca.vertcat(*w_ref))
        lb_w, ub_w = ca.vertcat(x_init, lb[NX:]), ca.vertcat(x_init, ub[NX:])
        fn = ca.Function(f"rti_hpipm_prepare_{N}", [w, p, lb, ub],
                         [gradient, a_matrix, -ca.vertcat(*gaps), lb_w - w, ub_w - w])
        return fn, a_matrix.sparsity()

    def solve(self, x_init: FloatArray, x_ref: npt.ArrayLike, tension_N: float, elapsed_s: float) -> NmpcResult:
        started = time.perf_counter()
        if (rejected := _rejected(self.ocp, x_init, started)) is not None:
            return rejected
        refs = self.ocp.references(x_ref)
        w = self._warm.guess(x_init, refs, tension_N, elapsed_s)
        p = self.ocp.parameters(x_init, refs, tension_N)
        lb, ub = self.ocp.bounds_around(refs, tension_N)
        ok, status = True, "ok"
        for _ in range(self.options.sqp_iterations):
            g, a, gap, lbx, ubx = self._prepare(w, p, lb, ub)
            sol = self._qp(h=self._h, g=g, a=a, lba=gap, uba=gap, lbx=lbx, ubx=ubx)
            stats = self._qp.stats()
            if not stats.get("success", False):
                ok, status = False, f"qp_status_{stats.get('return_status', 'unknown')}"
                break
            w = w + np.asarray(sol["x"]).ravel()
        result = _result(self.ocp, w, ok, status, self.options.sqp_iterations, started,
                         self.ocp.cost(w, refs, tension_N))
        self._warm.w = w if result.ok else None
        return result

    def prepare(self, tension_N: float, elapsed_s: float) -> float:
        """Nothing can be done ahead here: CasADi's HPIPM interface takes the whole QP, x_init in its
        bounds, and factorises inside the solve. The solve does all of it."""
        return 0.0

    def reset(self) -> None:
        self._warm.w = None


class IpoptNmpc:
    """The whole NLP to convergence by IPOPT (MUMPS), warm-started from the shifted primal and dual solution."""

    name: ClassVar[str] = "ipopt"

    def __init__(self, spec: OcpSpec, options: SolverOptions | None = None) -> None:
        self.options = options or SolverOptions()
        self.ocp = Ocp(spec)
        w, p, cost, gaps = self.ocp.symbolic()
        nlp: dict[str, Any] = {"x": w, "p": p, "f": cost, "g": gaps}
        opts: CasadiOptions = {"expand": True, "print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": self.options.ipopt_max_iter, "ipopt.tol": 1e-8}
        self._cold = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        warm: CasadiOptions = opts | {"ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
                       "ipopt.warm_start_mult_bound_push": 1e-6, "ipopt.mu_init": 1e-4}
        self._warm_solver = ca.nlpsol("nmpc_ipopt_warm", "ipopt", nlp, warm)
        self._warm = _WarmStart(self.ocp)
        self._duals: tuple[FloatArray, FloatArray] | None = None

    def solve(self, x_init: FloatArray, x_ref: npt.ArrayLike, tension_N: float, elapsed_s: float) -> NmpcResult:
        started = time.perf_counter()
        if (rejected := _rejected(self.ocp, x_init, started)) is not None:
            return rejected
        refs = self.ocp.references(x_ref)
        lb, ub = self.ocp.bounds_for(x_init, refs, tension_N)
        args: dict[str, Any] = {"x0": self._warm.guess(x_init, refs, tension_N, elapsed_s), "lbx": lb, "ubx": ub,
                                   "p": self.ocp.parameters(x_init, refs, tension_N), "lbg": 0.0, "ubg": 0.0}
        solver = self._cold
        if self._duals is not None:
            solver = self._warm_solver
            args |= {"lam_g0": self._duals[0], "lam_x0": self._duals[1]}
        sol = solver(**args)
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        result = _result(self.ocp, w, bool(stats["success"]), str(stats["return_status"]), int(stats["iter_count"]),
                         started, float(sol["f"]))
        if result.ok:
            self._warm.w = w
            self._duals = (np.asarray(sol["lam_g"]).ravel(), np.asarray(sol["lam_x"]).ravel())
        else:
            self.reset()
        return result

    def prepare(self, tension_N: float, elapsed_s: float) -> float:
        """Nothing to do ahead: IPOPT iterates on the whole NLP, from the measured state."""
        return 0.0

    def reset(self) -> None:
        self._warm.w = None
        self._duals = None


BACKENDS: dict[str, type[CondensedRti] | type[HpipmRti] | type[IpoptNmpc]] = {
    cls.name: cls for cls in (CondensedRti, HpipmRti, IpoptNmpc)
}


def make_nmpc(backend: str, spec: OcpSpec, options: SolverOptions | None = None) -> Nmpc:
    """The back-end named `backend` (see BACKENDS) on the OCP `spec`."""
    try:
        cls = BACKENDS[backend]
    except KeyError:
        raise ValueError(f"unknown NMPC back-end {backend!r} (choose from {', '.join(BACKENDS)})") from None
    return cls(spec, options)
