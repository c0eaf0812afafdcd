"""A more truthful vehicle + load than Eq. 5, for the NMPC to be tested against (never its own model).

What it keeps that Eq. 5 drops or idealises:
- the coupled rigid-cable dynamics in Cartesian form, with the tension from the cable constraint each step
  (not a parameter) and every velocity-product term of the pendulum;
- the autopilot's attitude loop acting on targets that arrive `attitude_delay_s` late (MAVLink + scheduler);
- wind: a mean plus Ornstein-Uhlenbeck gusts, quadratic drag on the vehicle and on the load.
The autopilot's loops are of the form Eq. 5 assumes (first order; a thrust law that compensates the weight
of `compensated_mass_kg`), because that is the part a user identifies on the real vehicle.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from cableflight.frames import cable_state, cable_vector, rotation_zyx

__all__ = ["Plant", "PlantParams", "PlantState", "plant_params_from_config"]

if TYPE_CHECKING:
    from cableflight.config import Config

FloatArray = npt.NDArray[np.float64]
_E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Physical constants of the vehicle, load, autopilot loops and air (SI units)."""

    mass_kg: float = 8.0
    load_mass_kg: float = 0.5
    cable_length_m: float = 3.8
    tau_roll_s: float = 0.2
    tau_pitch_s: float = 0.2
    tau_yaw_s: float = 0.5
    gain_roll: float = 1.0
    gain_pitch: float = 1.0
    gain_yaw: float = 1.0
    tau_z_s: float = 0.3
    gain_z: float = 1.0
    # The autopilot's thrust law knows this mass (its learnt hover throttle); the vehicle without load.
    compensated_mass_kg: float = 8.0
    attitude_delay_s: float = 0.02
    # F_drag = -k |v_rel| v_rel on the vehicle; for the load 0.5 rho C_d A.
    vehicle_drag_N_s2_m2: float = 0.25
    load_drag_area_m2: float = 0.02
    load_drag_coefficient: float = 1.0
    air_density_kg_m3: float = 1.225
    wind_mean_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0
    gravity_m_s2: float = 9.80665
    step_s: float = 0.002


def plant_params_from_config(config: Config, wind_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
                             gust_m_s: float = 0.0, hover_learns_load: bool = False) -> PlantParams:
    """The plant a config describes ([vehicle], [cable]); `hover_learns_load` makes the autopilot's thrust law
    compensate vehicle and load, as ArduCopter's MOT_HOVER_LEARN does after a minute of hover."""
    v, c = config.vehicle, config.cable
    return PlantParams(mass_kg=v.mass_kg, load_mass_kg=c.load_mass_kg, cable_length_m=c.length_m,
                       tau_roll_s=v.tau_roll_s, tau_pitch_s=v.tau_pitch_s, tau_yaw_s=v.tau_yaw_s,
                       gain_roll=v.gain_roll, gain_pitch=v.gain_pitch, gain_yaw=v.gain_yaw, tau_z_s=v.tau_z_s,
                       gain_z=v.gain_z,
                       compensated_mass_kg=v.mass_kg + (c.load_mass_kg if hover_learns_load else 0.0),
                       wind_mean_m_s=wind_m_s, gust_std_m_s=gust_m_s)


@dataclass(frozen=True, slots=True)
class PlantState:
    """Vehicle position/velocity in W, attitude (ZYX, B in W), cable unit vector n (pivot to load) and rate."""

    position_m: FloatArray
    velocity_m_s: FloatArray
    attitude_rad: FloatArray
    n: FloatArray
    n_dot: FloatArray

    @staticmethod
    def at_rest(position_m: npt.ArrayLike, phi_L_rad: float = 0.0, theta_L_rad: float = 0.0,
                yaw_rad: float = 0.0) -> PlantState:
        """Hovering level at a position with the cable held at (phi_L, theta_L) and no motion."""
        return PlantState(np.asarray(position_m, dtype=float).copy(), np.zeros(3), np.array([0.0, 0.0, yaw_rad]),
                          cable_vector(phi_L_rad, theta_L_rad), np.zeros(3))

    def model_state(self) -> FloatArray:
        """The 13-vector of Eq. 5 (position, velocity, roll, pitch, yaw, eta_L, eta_L_dot)."""
        phi, theta, phi_dot, theta_dot = cable_state(self.n, self.n_dot)
        return np.concatenate([self.position_m, self.velocity_m_s, self.attitude_rad,
                               [phi, theta, phi_dot, theta_dot]])


@dataclass(slots=True)
class _Derivative:
    velocity: FloatArray
    accel: FloatArray
    attitude_rate: FloatArray
    n_dot: FloatArray
    n_ddot: FloatArray
    tension_N: float


@dataclass
class Plant:
    """The vehicle and its load, stepped by `advance(command, dt_s)` at a fixed internal rate."""

    params: PlantParams
    state: PlantState
    seed: int = 0
    t_s: float = 0.0
    # Raw throttle (fraction, hover at hover_throttle) in place of the climb-rate loop: ArduCopter's
    # GUID_OPTIONS "SetAttitudeTarget_ThrustAsThrust". None: the climb-rate loop flies.
    throttle: float | None = None
    hover_throttle: float = 0.35
    tension_N: float = field(init=False)
    _gust: FloatArray = field(init=False)
    _rng: np.random.Generator = field(init=False)
    _commands: deque[tuple[float, FloatArray]] = field(init=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._gust = np.zeros(3)
        p = self.params
        hover = np.array([0.0, 0.0, self.state.attitude_rad[2] / p.gain_yaw,
                          p.tau_z_s * p.load_mass_kg * p.gravity_m_s2 / (p.compensated_mass_kg * p.gain_z)])
        self._commands = deque([(-np.inf, hover)])
        self.tension_N = self._derivative(self.state, hover, self.wind_m_s).tension_N

    @property
    def wind_m_s(self) -> FloatArray:
        return np.asarray(self.params.wind_mean_m_s, dtype=np.float64) + self._gust

    def load_position_m(self) -> FloatArray:
        return self.state.position_m + self.params.cable_length_m * self.state.n

    def advance(self, command: npt.ArrayLike, dt_s: float) -> PlantState:
        """Send `command` (roll, pitch, yaw targets in rad, climb rate in m/s) now and run dt_s of physics."""
        self._commands.append((self.t_s, np.asarray(command, dtype=float).copy()))
        end = self.t_s + dt_s
        while self.t_s < end - 1e-12:
            h = min(self.params.step_s, end - self.t_s)
            self._step(h)
        return self.state

    def _applied_command(self) -> FloatArray:
        """The newest command old enough to have reached the attitude loop."""
        due = self.t_s - self.params.attitude_delay_s
        while len(self._commands) > 1 and self._commands[1][0] <= due + 1e-12:
            self._commands.popleft()
        return self._commands[0][1]

    def _step(self, h: float) -> None:
        u, wind = self._applied_command(), self.wind_m_s
        s0 = self.state
        k1 = self._derivative(s0, u, wind)
        k2 = self._derivative(_moved(s0, k1, 0.5 * h), u, wind)
        k3 = self._derivative(_moved(s0, k2, 0.5 * h), u, wind)
        k4 = self._derivative(_moved(s0, k3, h), u, wind)
        s1 = _moved(s0, _Derivative(
            (k1.velocity + 2 * k2.velocity + 2 * k3.velocity + k4.velocity) / 6,
            (k1.accel + 2 * k2.accel + 2 * k3.accel + k4.accel) / 6,
            (k1.attitude_rate + 2 * k2.attitude_rate + 2 * k3.attitude_rate + k4.attitude_rate) / 6,
            (k1.n_dot + 2 * k2.n_dot + 2 * k3.n_dot + k4.n_dot) / 6,
            (k1.n_ddot + 2 * k2.n_ddot + 2 * k3.n_ddot + k4.n_ddot) / 6, 0.0), h)
        # Keep the constraint from drifting: |n| = 1 and n_dot tangent to the sphere.
        n = s1.n / np.linalg.norm(s1.n)
        self.state = replace(s1, n=n, n_dot=s1.n_dot - n * float(n @ s1.n_dot))
        self.tension_N = k1.tension_N
        self.t_s += h
        self._advance_gust(h)

    def _advance_gust(self, h: float) -> None:
        p = self.params
        if p.gust_std_m_s <= 0.0:
            return
        decay = np.exp(-h / p.gust_time_constant_s)
        std = p.gust_std_m_s * np.array([1.0, 1.0, 0.3])  # vertical gusts are weaker near the ground
        self._gust = self._gust * decay + std * np.sqrt(1.0 - decay**2) * self._rng.standard_normal(3)

    def _derivative(self, s: PlantState, u: FloatArray, wind: FloatArray) -> _Derivative:
        p = self.params
        g, m, m_L, length = p.gravity_m_s2, p.mass_kg, p.load_mass_kg, p.cable_length_m
        roll, pitch, yaw = s.attitude_rad
        R = rotation_zyx(roll, pitch, yaw)
        if self.throttle is None:
            thrust_N = p.compensated_mass_kg * (g + (p.gain_z * u[3] - s.velocity_m_s[2]) / p.tau_z_s) / (
                np.cos(pitch) * np.cos(roll))
        else:
            thrust_N = self.throttle / self.hover_throttle * p.compensated_mass_kg * g
        a_thrust = max(thrust_N, 0.0) / m * R[:, 2]
        v_rel = s.velocity_m_s - wind
        drag_vehicle = -p.vehicle_drag_N_s2_m2 * np.linalg.norm(v_rel) * v_rel
        load_rel = s.velocity_m_s + length * s.n_dot - wind
        drag_load = -0.5 * p.air_density_kg_m3 * p.load_drag_coefficient * p.load_drag_area_m2 * (
            np.linalg.norm(load_rel) * load_rel)
        # From the constraint n.(x_L - x)'' = -l |n_dot|^2 (the cable is a rigid link while taut).
        tension = (float(s.n @ (drag_load / m_L - a_thrust - drag_vehicle / m)) + length * float(s.n_dot @ s.n_dot)) / (
            1.0 / m + 1.0 / m_L)
        accel = a_thrust - g * _E_Z + drag_vehicle / m + tension / m * s.n
        load_accel = -g * _E_Z + drag_load / m_L - tension / m_L * s.n
        attitude_rate = np.array([
            (p.gain_roll * u[0] - roll) / p.tau_roll_s,
            (p.gain_pitch * u[1] - pitch) / p.tau_pitch_s,
            (p.gain_yaw * u[2] - yaw) / p.tau_yaw_s,
        ])
        return _Derivative(s.velocity_m_s, accel, attitude_rate, s.n_dot, (load_accel - accel) / length, tension)


def _moved(s: PlantState, d: _Derivative, h: float) -> PlantState:
    return PlantState(s.position_m + h * d.velocity, s.velocity_m_s + h * d.accel, s.attitude_rad + h * d.attitude_rate,
                      s.n + h * d.n_dot, s.n_dot + h * d.n_ddot)
