"""Eq. 5 in CasADi against the truthful plant, and its hover equilibrium."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cableflight.control.model import ModelParams, continuous_dynamics, discrete_dynamics, hover_input, hover_state
from cableflight.sim.plant import Plant, PlantParams, PlantState

from .conftest import LOAD_TENSION_N


def _model_params(p: PlantParams) -> ModelParams:
    return ModelParams(mass_kg=p.mass_kg, cable_length_m=p.cable_length_m, tau_roll_s=p.tau_roll_s,
                       tau_pitch_s=p.tau_pitch_s, tau_yaw_s=p.tau_yaw_s, gain_roll=p.gain_roll,
                       gain_pitch=p.gain_pitch, gain_yaw=p.gain_yaw, tau_z_s=p.tau_z_s, gain_z=p.gain_z)


def _plant_derivative(plant: Plant, u: np.ndarray, h: float = 1e-6) -> tuple[np.ndarray, float]:
    """Forward finite difference of the plant's 13-state over one step of h, and the tension under u."""
    start = plant.state.model_state()
    stepped = Plant(plant.params, plant.state)
    stepped.advance(u, h)
    return (stepped.state.model_state() - start) / h, stepped.tension_N


@pytest.mark.parametrize(
    ("label", "state", "u"),
    [
        ("hover", PlantState.at_rest([0.0, 0.0, 10.0]), None),
        ("swing", PlantState(np.array([1.0, 2.0, 10.0]), np.array([1.5, -0.7, 0.3]), np.array([0.1, -0.15, 0.4]),
                             np.array([-np.sin(0.3) * np.cos(-0.2), np.sin(-0.2), -np.cos(0.3) * np.cos(-0.2)]),
                             np.zeros(3)), np.array([0.2, 0.1, 0.3, 0.5])),
    ],
)
def test_model_matches_plant_finite_difference(ideal_plant_params: PlantParams, label: str, state: PlantState,
                                               u: np.ndarray | None) -> None:
    # Without rates, Eq. 4 drops nothing: with the plant's constraint tension as the parameter, Eq. 5 is the
    # plant's derivative (to the finite difference's accuracy).
    plant = Plant(ideal_plant_params, state)
    command = hover_input(_model_params(ideal_plant_params), plant.tension_N) if u is None else u
    fd, tension = _plant_derivative(plant, command)
    f = continuous_dynamics(_model_params(ideal_plant_params))
    model = np.asarray(f(state.model_state(), command, tension)).ravel()
    np.testing.assert_allclose(model, fd, atol=2e-4 * max(1.0, float(np.abs(model).max())), err_msg=label)


def test_dropped_velocity_products_are_the_only_difference(ideal_plant_params: PlantParams) -> None:
    # With cable rates the plant keeps [-sin cos theta_dot^2, 2 tan phi_dot theta_dot] in (phi_L, theta_L)''
    # (Eq. 4 drops them; nmpc.md); everything else still matches.
    phi, theta, phi_dot, theta_dot = -0.2, 0.3, 0.4, -0.5
    n = np.array([-np.sin(theta) * np.cos(phi), np.sin(phi), -np.cos(theta) * np.cos(phi)])
    J = np.array([[np.sin(theta) * np.sin(phi), -np.cos(theta) * np.cos(phi)],
                  [np.cos(phi), 0.0],
                  [np.cos(theta) * np.sin(phi), np.sin(theta) * np.cos(phi)]])
    state = PlantState(np.array([0.0, 0.0, 10.0]), np.zeros(3), np.zeros(3), n, J @ np.array([phi_dot, theta_dot]))
    plant = Plant(ideal_plant_params, state)
    u = np.array([0.05, -0.05, 0.0, 0.2])
    fd, tension = _plant_derivative(plant, u, h=1e-7)
    model = np.asarray(continuous_dynamics(_model_params(ideal_plant_params))(state.model_state(), u,
                                                                               tension)).ravel()
    dropped = np.array([-np.sin(phi) * np.cos(phi) * theta_dot**2, 2 * np.tan(phi) * phi_dot * theta_dot])
    np.testing.assert_allclose(fd[:11], model[:11], atol=1e-3)
    np.testing.assert_allclose(fd[11:] - model[11:], dropped, atol=2e-3)


def test_hover_is_a_fixed_point() -> None:
    params = _model_params(PlantParams())
    x, u = hover_state([3.0, -2.0, 10.0], yaw_rad=0.7), hover_input(params, LOAD_TENSION_N, yaw_rad=0.7)
    np.testing.assert_allclose(np.asarray(continuous_dynamics(params)(x, u, LOAD_TENSION_N)).ravel(), 0.0,
                               atol=1e-12)
    np.testing.assert_allclose(np.asarray(discrete_dynamics(params, 0.1)(x, u, LOAD_TENSION_N)).ravel(), x,
                               atol=1e-12)


def test_plant_hovers_with_the_load_at_its_weight() -> None:
    params = PlantParams()
    plant = Plant(params, PlantState.at_rest([0.0, 0.0, 10.0]))
    assert plant.tension_N == pytest.approx(params.load_mass_kg * params.gravity_m_s2)
    u = hover_input(_model_params(params), plant.tension_N)
    plant.advance(u, 5.0)
    np.testing.assert_allclose(plant.state.position_m, [0.0, 0.0, 10.0], atol=1e-9)


def test_free_pendulum_keeps_its_energy(ideal_plant_params: PlantParams) -> None:
    # A fixed pivot (the vehicle pinned by a huge mass) and no drag: the pendulum's energy is conserved,
    # so the plant's integrator and constraint handling do not add or bleed energy.
    params = replace(ideal_plant_params, mass_kg=1e9, compensated_mass_kg=1e9)
    plant = Plant(params, PlantState.at_rest([0.0, 0.0, 10.0], phi_L_rad=0.3, theta_L_rad=-0.2))

    def energy() -> float:
        speed2 = float(plant.state.n_dot @ plant.state.n_dot) * params.cable_length_m**2
        return 0.5 * speed2 + params.gravity_m_s2 * params.cable_length_m * float(plant.state.n[2])

    e0 = energy()
    u = np.array([0.0, 0.0, 0.0, params.tau_z_s * plant.tension_N / (params.mass_kg * params.gain_z)])
    for _ in range(50):
        plant.advance(u, 0.1)
    assert abs(energy() - e0) < 1e-6 * abs(e0) + 1e-6
