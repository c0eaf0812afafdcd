"""The RTI NMPC flying the truthful plant (delay, drag, gusts): it reaches a waypoint and damps a swing."""

from __future__ import annotations

import numpy as np
import pytest

from cableflight.config import CableConfig, Config
from cableflight.control.model import hover_input
from cableflight.control.nmpc import CondensedRti, SolverOptions
from cableflight.control.ocp import spec_from_config
from cableflight.sim.closed_loop import Waypoint, fly
from cableflight.sim.feedback import FEEDBACK_MODELS, CableFeedback
from cableflight.sim.plant import Plant, PlantParams, PlantState


@pytest.fixture(scope="module")
def controller() -> CondensedRti:
    return CondensedRti(spec_from_config(Config(cable=CableConfig(length_m=3.8))), SolverOptions(compile=False))


def test_reaches_a_waypoint_5_m_away_with_the_cable_at_10_deg(controller: CondensedRti) -> None:
    controller.reset()
    plant = Plant(PlantParams(gust_std_m_s=0.5, wind_mean_m_s=(0.5, 0.0, 0.0)),
                  PlantState.at_rest([0.0, 0.0, 10.0], theta_L_rad=np.radians(10.0)), seed=4)
    run = fly(controller, plant, [Waypoint((5.0, 0.0, 10.0))], 12.0, 0.02, FEEDBACK_MODELS["event"], seed=4)
    assert run.failures == 0
    assert run.reached_all_s is not None and run.reached_all_s < 9.0
    final = run.states[-1]
    assert np.linalg.norm(final[:3] - [5.0, 0.0, 10.0]) < 0.3
    assert run.swing_deg()[-100:].max() < 4.0  # the last 2 s, in gusts


def test_damps_a_15_deg_swing_far_faster_than_the_air_does(controller: CondensedRti) -> None:
    start = PlantState.at_rest([0.0, 0.0, 10.0], phi_L_rad=np.radians(9.0), theta_L_rad=np.radians(12.0))
    controller.reset()
    run = fly(controller, Plant(PlantParams(), start), [Waypoint((0.0, 0.0, 10.0))], 10.0, 0.02,
              FEEDBACK_MODELS["event"], seed=5)
    assert run.swing_deg()[0] == pytest.approx(15.0, abs=0.1)
    left_alone = Plant(PlantParams(), start)
    params = left_alone.params
    hover = [0.0, 0.0, 0.0, params.tau_z_s * left_alone.tension_N / (params.mass_kg * params.gain_z)]
    free_swing = []
    for _ in range(500):
        left_alone.advance(hover, 0.02)
        free_swing.append(np.degrees(np.hypot(*left_alone.state.model_state()[9:11])))
    controlled = run.swing_deg()[-50:].max()
    assert max(free_swing[-100:]) > 9.0  # drag and the vehicle's own give barely damp it in 10 s...
    assert controlled < 2.0  # ...the NMPC takes it out
    assert np.linalg.norm(run.states[-1][:3] - [0.0, 0.0, 10.0]) < 0.5


def test_feedback_models_deliver_at_their_rate_and_latency() -> None:
    truth = np.array([0.1, -0.2, 0.3, 0.4])
    frame = CableFeedback(FEEDBACK_MODELS["frame"], seed=1)
    arrivals = []
    for k in range(100):
        t = k * 0.005
        frame.observe(t, truth * (1 + t))
        before = frame.latest(t).copy()
        if not arrivals or not np.array_equal(before, arrivals[-1][1]):
            arrivals.append((t, before))
    times = np.array([a[0] for a in arrivals[1:]])
    assert times[0] == pytest.approx(0.035, abs=0.0051)  # first frame at 0 s, 33 ms late, seen at the next tick
    assert np.diff(times).mean() == pytest.approx(1 / 30, abs=0.003)
    none = CableFeedback(FEEDBACK_MODELS["none"])
    none.observe(1.0, truth)
    np.testing.assert_array_equal(none.latest(1.0), 0.0)


def test_hover_input_holds_the_plant_level() -> None:
    plant = Plant(PlantParams(), PlantState.at_rest([0.0, 0.0, 10.0]))
    spec = spec_from_config(Config(cable=CableConfig(length_m=3.8)))
    plant.advance(hover_input(spec.params, plant.tension_N), 3.0)
    np.testing.assert_allclose(plant.state.position_m, [0.0, 0.0, 10.0], atol=1e-6)
