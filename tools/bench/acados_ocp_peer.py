"""The acados half of tools/bench/acados_peer.py (imported only inside the acados venv)."""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import time
from pathlib import Path
from typing import ClassVar

import acados
import numpy as np
from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver
from nmpc import CABLE_START_DEG, CONTROL_PERIOD_S, STEP_M, spec_for

from cableflight.control.model import IU_YAW, NU, NX, continuous_dynamics
from cableflight.control.nmpc import NmpcResult
from cableflight.control.ocp import Ocp, OcpSpec
from cableflight.sim.closed_loop import ClosedLoop, Waypoint
from cableflight.sim.feedback import FEEDBACK_MODELS
from cableflight.sim.plant import Plant, PlantParams, PlantState

os.environ.setdefault("ACADOS_SOURCE_DIR", acados.DIR)
os.environ.setdefault("TERA_PATH", acados.TERA_PATH)
os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)
# The generated solver links libacados and its QP libraries by name; they sit in the wheel, not on the
# loader's path, so load them first by full path (a loaded SONAME satisfies later lookups).
for _lib in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so", "libacados.so"):
    ctypes.CDLL(str(Path(acados.LIB_DIR) / _lib), mode=ctypes.RTLD_GLOBAL)
BUILD = Path(os.environ.get("CABLEFLIGHT_CACHE", Path.home() / ".cache" / "cableflight")) / "acados-build"


def _acados_ocp(spec: OcpSpec, ocp: Ocp) -> AcadosOcp:
    import casadi as ca

    f = continuous_dynamics(spec.params)
    x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("tension_N")
    model = AcadosModel()
    model.name = f"cable_uav_{spec.intervals}"
    model.x, model.u, model.p = x, u, p
    model.f_expl_expr = f(x, u, p)
    aocp = AcadosOcp()
    aocp.model = model
    aocp.dims.N = spec.intervals
    aocp.parameter_values = np.array([spec.nominal_tension_N])
    aocp.cost.cost_type = aocp.cost.cost_type_e = "LINEAR_LS"
    aocp.cost.Vx = np.vstack([np.eye(NX), np.zeros((NU, NX))])
    aocp.cost.Vu = np.vstack([np.zeros((NX, NU)), np.eye(NU)])
    aocp.cost.Vx_e = np.eye(NX)
    # acados multiplies a stage's cost by its time step; ours is a plain sum, hence / dt.
    aocp.cost.W = np.diag([*spec.state_weights, *spec.input_weights]) / spec.dt_s
    aocp.cost.W_e = ocp.P
    aocp.cost.yref = np.zeros(NX + NU)
    aocp.cost.yref_e = np.zeros(NX)
    aocp.constraints.idxbu = np.arange(NU)
    aocp.constraints.lbu = np.asarray(spec.input_min)
    aocp.constraints.ubu = np.asarray(spec.input_max)
    aocp.constraints.x0 = np.zeros(NX)
    opts = aocp.solver_options
    opts.tf = spec.horizon_s
    opts.integrator_type = "ERK"
    opts.sim_method_num_stages = 4
    opts.sim_method_num_steps = spec.rk4_substeps
    opts.nlp_solver_type = "SQP_RTI"
    opts.hessian_approx = "GAUSS_NEWTON"
    opts.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    return aocp


class AcadosNmpc:
    """acados behind the project's Nmpc protocol, so the same closed-loop harness flies it."""

    name: ClassVar[str] = "acados"

    def __init__(self, spec: OcpSpec) -> None:
        self.ocp = Ocp(spec)
        BUILD.mkdir(parents=True, exist_ok=True)
        cwd = Path.cwd()
        os.chdir(BUILD)  # acados writes its generated code and json next to the working directory
        try:
            aocp = _acados_ocp(spec, self.ocp)
            aocp.code_export_directory = str(BUILD / f"c_generated_code_{spec.intervals}")
            self._solver = AcadosOcpSolver(aocp, json_file=str(BUILD / f"ocp_{spec.intervals}.json"), verbose=False)
        finally:
            os.chdir(cwd)
        self.N = spec.intervals
        self.solver_times_s: list[float] = []  # acados's own time_tot: the C solve without the Python calls

    def solve(self, x_init: np.ndarray, x_ref: np.ndarray, tension_N: float, elapsed_s: float) -> NmpcResult:
        started = time.perf_counter()
        s, N = self._solver, self.N
        refs = self.ocp.references(x_ref)
        u_ref = self.ocp.input_reference(refs, tension_N)
        s.set(0, "lbx", x_init)
        s.set(0, "ubx", x_init)
        yaw_low, yaw_high = self.ocp.yaw_input_band(refs, tension_N)  # the same yaw band as our back-ends
        low, high = np.asarray(self.ocp.spec.input_min), np.asarray(self.ocp.spec.input_max)
        for k in range(N):
            s.set(k, "yref", np.concatenate([refs[k], u_ref[k]]))
            s.set(k, "p", np.array([tension_N]))
            low[IU_YAW], high[IU_YAW] = yaw_low[k], yaw_high[k]
            s.constraints_set(k, "lbu", low)
            s.constraints_set(k, "ubu", high)
        s.set(N, "yref", refs[N])
        s.set(N, "p", np.array([tension_N]))
        status = s.solve()
        u = s.get(0, "u")
        elapsed = time.perf_counter() - started
        self.solver_times_s.append(float(np.asarray(s.get_stats("time_tot")).ravel()[0]))
        states = np.array([s.get(k, "x") for k in range(N + 1)])
        inputs = np.array([s.get(k, "u") for k in range(N)])
        ok = status == 0 and bool(np.all(np.isfinite(u)))
        return NmpcResult(u=u, ok=ok, status=f"acados_{status}", iterations=1, solve_time_s=elapsed, states=states,
                          inputs=inputs, cost=float(s.get_cost()))

    def reset(self) -> None:
        self._solver.reset()


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--horizons", type=int, nargs="+", default=[20, 40])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--out", type=Path, required=True, help="where to write the JSON")
    args = parser.parse_args(argv)
    out: dict[str, dict[str, float]] = {}
    for n in args.horizons:
        spec = spec_for(n)
        controller = AcadosNmpc(spec)
        plant = Plant(PlantParams(), PlantState.at_rest([0.0, 0.0, 10.0], theta_L_rad=np.radians(CABLE_START_DEG)))
        loop = ClosedLoop(controller, plant, [Waypoint((STEP_M, 0.0, 10.0))], CONTROL_PERIOD_S,  # type: ignore[arg-type]
                          FEEDBACK_MODELS["truth"])
        for _ in range(round(args.duration / CONTROL_PERIOD_S)):
            loop.step()
        t = np.asarray(loop.run.solve_times_s) * 1e3
        inner = np.asarray(controller.solver_times_s) * 1e3
        out[str(n)] = {"solver_median_ms": float(np.median(inner)), "solver_p99_ms": float(np.percentile(inner, 99)),
                       "median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
                       "max_ms": float(t.max()), "closed_loop_cost": loop.run.cost, "failures": loop.run.failures,
                       "max_swing_deg": float(loop.run.swing_deg().max())}
    args.out.write_text(json.dumps(out))
    return 0
