"""Eq. 5 of the paper in CasADi: the vehicle with first-order attitude and climb-rate loops and the cable.

State x (13): W position, W velocity, roll, pitch, yaw (ZYX, B in W), phi_L, theta_L and their rates.
Input u (4): roll, pitch, yaw targets for the autopilot's attitude loop and a climb-rate target.
The cable tension norm ||T|| is a parameter: a load cell measures it, or it is m_L g in a slow flight.
W is z-up, so gravity is -g e_z and the cable vector n (Eq. 2) points down at rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import numpy.typing as npt

__all__ = [
    "INPUT_NAMES",
    "NU",
    "NX",
    "STATE_NAMES",
    "ModelParams",
    "continuous_dynamics",
    "discrete_dynamics",
    "hover_input",
    "hover_state",
]

FloatArray = npt.NDArray[np.float64]
STATE_NAMES = (
    "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
    "phi_L_rad", "theta_L_rad", "phi_L_dot_rad_s", "theta_L_dot_rad_s",
)  # fmt: skip
INPUT_NAMES = ("roll_d_rad", "pitch_d_rad", "yaw_d_rad", "vz_d_m_s")
NX, NU = len(STATE_NAMES), len(INPUT_NAMES)
IX_POS, IX_VEL, IX_ATT, IX_ETA, IX_OMEGA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 11), slice(11, 13)
IU_ROLL, IU_PITCH, IU_YAW, IU_VZ = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class ModelParams:
    """The identified constants of Eq. 5 (SI units; gains dimensionless)."""

    mass_kg: float
    cable_length_m: float
    tau_roll_s: float
    tau_pitch_s: float
    tau_yaw_s: float
    gain_roll: float
    gain_pitch: float
    gain_yaw: float
    tau_z_s: float
    gain_z: float
    gravity_m_s2: float = 9.80665
    # The paper's thrust law compensates the vehicle's weight only. ArduCopter with MOT_HOVER_LEARN learns a
    # hover throttle that carries the load too: then F is scaled by (m + T/g) / m and hovering needs no
    # standing climb-rate target.
    thrust_compensates_load: bool = False


def _rotation_z_column(roll: ca.SX, pitch: ca.SX, yaw: ca.SX) -> ca.SX:
    """R_WB e_z for R_WB = Rz(yaw) Ry(pitch) Rx(roll): where the thrust points in W."""
    cr, sr, cp, sp, cy, sy = ca.cos(roll), ca.sin(roll), ca.cos(pitch), ca.sin(pitch), ca.cos(yaw), ca.sin(yaw)
    return ca.vertcat(cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)


def _cable_vector(phi: ca.SX, theta: ca.SX) -> ca.SX:
    """Eq. 2."""
    return ca.vertcat(-ca.sin(theta) * ca.cos(phi), ca.sin(phi), -ca.cos(theta) * ca.cos(phi))


def _cable_acceleration(phi: ca.SX, theta: ca.SX, rel_accel: ca.SX, length_m: float) -> ca.SX:
    """Eq. 4: (1/l) (J^T J)^-1 J^T a with J^T J = diag(1, cos^2 phi_L), singular only at phi_L = +-90 deg."""
    sp, cp, st, ct = ca.sin(phi), ca.cos(phi), ca.sin(theta), ca.cos(theta)
    j_phi = ca.vertcat(st * sp, cp, ct * sp)
    j_theta = ca.vertcat(-ct * cp, 0.0, st * cp)
    return ca.vertcat(ca.dot(j_phi, rel_accel), ca.dot(j_theta, rel_accel) / (cp * cp)) / length_m


def continuous_dynamics(params: ModelParams) -> ca.Function:
    """f(x, u, tension_N) -> x_dot of Eq. 5, as an SX function."""
    x, u, tension = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("tension_N")
    g = params.gravity_m_s2
    roll, pitch, yaw = x[6], x[7], x[8]
    phi, theta = x[9], x[10]
    e_z = ca.DM([0.0, 0.0, 1.0])
    # The autopilot's climb-rate loop tilts its thrust with the attitude: F is per unit vehicle mass.
    thrust = (g + (params.gain_z * u[IU_VZ] - x[5]) / params.tau_z_s) / (ca.cos(pitch) * ca.cos(roll))
    if params.thrust_compensates_load:
        thrust = thrust * (1.0 + tension / (g * params.mass_kg))
    v_dot = -g * e_z + thrust * _rotation_z_column(roll, pitch, yaw) + tension / params.mass_kg * _cable_vector(
        phi, theta
    )
    att_dot = ca.vertcat(
        (params.gain_roll * u[IU_ROLL] - roll) / params.tau_roll_s,
        (params.gain_pitch * u[IU_PITCH] - pitch) / params.tau_pitch_s,
        (params.gain_yaw * u[IU_YAW] - yaw) / params.tau_yaw_s,
    )
    omega_dot = _cable_acceleration(phi, theta, -g * e_z - v_dot, params.cable_length_m)
    x_dot = ca.vertcat(x[IX_VEL], v_dot, att_dot, x[IX_OMEGA], omega_dot)
    return ca.Function("cable_uav_dynamics", [x, u, tension], [x_dot], ["x", "u", "tension_N"], ["x_dot"])


def discrete_dynamics(params: ModelParams, dt_s: float, substeps: int = 1) -> ca.Function:
    """F(x, u, tension_N) -> x after dt_s: `substeps` RK4 steps with u held (multiple shooting's integrator)."""
    f = continuous_dynamics(params)
    x0, u, tension = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("tension_N")
    h = dt_s / substeps
    x = x0
    for _ in range(substeps):
        k1 = f(x, u, tension)
        k2 = f(x + 0.5 * h * k1, u, tension)
        k3 = f(x + 0.5 * h * k2, u, tension)
        k4 = f(x + h * k3, u, tension)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("cable_uav_step", [x0, u, tension], [x], ["x", "u", "tension_N"], ["x_next"])


def hover_input(params: ModelParams, tension_N: float, yaw_rad: float = 0.0) -> FloatArray:
    """The input that holds Eq. 5 at rest with yaw `yaw_rad`.

    The thrust law compensates only the vehicle's own weight, so holding the load's pull takes a standing
    climb-rate target vz_d = tau_z T / (m K_z): penalising u - u_hover, not ||u||, keeps the height exact.
    """
    vz_hover = 0.0 if params.thrust_compensates_load else params.tau_z_s * tension_N / (params.mass_kg * params.gain_z)
    return np.array([0.0, 0.0, yaw_rad / params.gain_yaw, vz_hover])


def hover_state(position_m: npt.ArrayLike, yaw_rad: float = 0.0) -> FloatArray:
    """The rest state at a position: zero velocity, level, cable hanging straight down."""
    x = np.zeros(NX)
    x[IX_POS] = np.asarray(position_m, dtype=float)
    x[8] = yaw_rad
    return x
