"""The live simulated camera, driven by the plant, gives events the estimator turns back into the swing."""

from __future__ import annotations

from typing import get_args

import numpy as np

from cableflight.config import Config, DaemonConfig
from cableflight.estimation.attitude import AttitudeTrack
from cableflight.estimation.pipeline import CableEstimator
from cableflight.sim.camera_process import camera_for
from cableflight.sim.grounds import GROUNDS
from cableflight.sim.live_camera import LiveCamera
from cableflight.sim.plant import Plant, PlantParams, PlantState
from cableflight.sim.scenes import make_scene


def test_a_plant_swing_seen_live_is_estimated() -> None:
    spec = make_scene("indoor", 3)
    params = PlantParams(cable_length_m=spec.config.cable.length_m + spec.load_radius_m, mass_kg=1e6,
                         compensated_mass_kg=1e6, vehicle_drag_N_s2_m2=0.0, load_drag_area_m2=0.0)
    plant = Plant(params, PlantState.at_rest([0.0, 0.0, 3.0], phi_L_rad=np.radians(8.0), theta_L_rad=np.radians(12.0)))
    hover = [0.0, 0.0, 0.0, params.tau_z_s * plant.tension_N / (params.mass_kg * params.gain_z)]
    camera, estimator = LiveCamera(spec, seed=3), CableEstimator(spec.config)
    level = AttitudeTrack.level()
    errors = []
    pending = []
    for k in range(2000):  # 2 s at 1 kHz
        t_us = k * 1000
        s = plant.state
        pending.append(camera.step(t_us, s.position_m, s.attitude_rad, s.n))
        if k % 5 == 4:  # an estimator update every 5 ms, as configured
            est = estimator.update(np.concatenate(pending), t_us, level)
            pending = []
            truth = s.model_state()[9:11]
            if est.valid and t_us > 500_000:
                errors.append(np.degrees([est.phi_L - truth[0], est.theta_L - truth[1]]))
        plant.advance(hover, 0.001)
    rmse = np.sqrt(np.mean(np.square(errors), axis=0))
    assert len(errors) > 200 and rmse.max() < 2.0, rmse


def test_the_dry_run_camera_renders_the_ground_the_config_names() -> None:
    """[daemon] sim_ground: plain ground gives the moving camera no texture events (the cheap dry run);
    photographed grass under the same flight gives it the ground's events; the names are the simulator's."""
    assert set(get_args(DaemonConfig.model_fields["sim_ground"].annotation)) == set(GROUNDS)

    def events_over(ground: str) -> int:
        config = Config(daemon=DaemonConfig(sim_ground=ground, sim_ground_height_m=8.0))  # type: ignore[arg-type]
        camera = camera_for(config, seed=1)
        total = 0
        for k in range(21):  # 0.1 s flying east at 2 m/s, 8 m up, the cable hanging straight down
            total += len(camera.step(k * 5000, (0.01 * k, 0.0, 8.0), (0.0, 0.0, 0.0), (0.0, 0.0, -1.0)))
        return total

    plain, grass = events_over("plain"), events_over("grass")  # plain: the pixels' noise and hot pixels
    assert grass > 5 * plain


def test_over_plain_ground_stepping_only_what_changed_gives_the_events_of_whole_frames() -> None:
    """The dry run's camera renders and steps only the pixels where the cable and load are or were, and
    those still catching up after the refractory period: the same events as stepping every pixel, while
    the vehicle tilts and moves and the cable swings; at 5 ms frames, and at 150 us frames, where the cable
    crosses several thresholds of a pixel within its refractory period and pixels lag."""
    config = Config()

    def events(whole_frames: bool, step_us: int) -> np.ndarray:
        camera = camera_for(config, seed=2)
        if whole_frames:
            camera.renderer.is_still = lambda pose: False  # type: ignore[method-assign]
        out = []
        for k in range(120):
            a = 0.3 * np.sin(k / 9)
            n = (np.sin(a), 0.2 * np.sin(k / 13), -1.0)
            attitude = (0.05 * np.sin(k / 11), 0.06 * np.cos(k / 7), 0.1)
            out.append(camera.step(step_us * (k + 1), (0.02 * k, 0.0, 4.0), attitude, n))
            lagged.append(len(camera.sensor.lagging) > 0)
        return np.concatenate(out)

    for step_us in (5000, 150):
        lagged: list[bool] = []
        changed, whole = events(False, step_us), events(True, step_us)
        assert len(whole) > 1000
        assert len(changed) == len(whole) and bool(np.all(changed == whole))
    assert any(lagged)  # the lagging pixels were stepped with the changed ones
