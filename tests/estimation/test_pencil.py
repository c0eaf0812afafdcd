"""The pencil detector on small generated scenes: each way the ground or the view can fool a detector.

Events are drawn, not rendered: ground texture as events spread over the whole image at a rate, the
cable as events along its image (from the border to the load, its width growing towards the lens).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from cableflight.config import Config
from cableflight.estimation.attitude import AttitudeTrack
from cableflight.estimation.camera import CableGeometry
from cableflight.estimation.pencil import Pencil, PencilWindow
from cableflight.estimation.pipeline import CableEstimator
from cableflight.estimation.ray_detection import RayDetection, RayDetector, RaySettings
from cableflight.events.types import EVENT_DTYPE, EventArray

PERIOD_US = 5000
WINDOW_US = 25000


def _pencil(config: Config) -> Pencil:
    geometry = CableGeometry.from_config(config)
    est = config.estimator
    return Pencil(geometry.camera, geometry.R_BC.T @ (-geometry.p_B), config.cable.diameter_m, est.ray_bin_px,
                  est.ray_cell_px)


def _settings(config: Config) -> RaySettings:
    est = config.estimator
    return RaySettings(est.ray_background_bins, est.ray_noise_sigmas, est.ray_min_sigmas, est.gate_px,
                       est.edge_margin_px, est.ray_min_length_px, est.ray_min_support)


def find_cable(window: PencilWindow, predicted_uv: tuple[float, float] | None, settings: RaySettings
               ) -> RayDetection | None:
    return RayDetector(window.pencil, settings).find(window, predicted_uv)


def _events(x: np.ndarray, y: np.ndarray, t0: int, rng: np.random.Generator) -> EventArray:
    keep = (x >= 0) & (x < 346) & (y >= 0) & (y < 260)
    x, y = x[keep], y[keep]
    out = np.empty(x.shape[0], dtype=EVENT_DTYPE)
    out["x"], out["y"] = x.astype(np.uint16), y.astype(np.uint16)
    out["p"] = rng.integers(0, 2, x.shape[0])
    out["t"] = np.sort(rng.integers(t0 + 1, t0 + PERIOD_US + 1, x.shape[0]))
    return out


def _ground(rng: np.random.Generator, rate_per_s: float) -> tuple[np.ndarray, np.ndarray]:
    n = rng.poisson(rate_per_s * PERIOD_US / 1e6)
    return rng.uniform(0, 346, n), rng.uniform(0, 260, n)


def _cable(rng: np.random.Generator, a: np.ndarray, load: tuple[float, float], n: int,
           to_border: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Events along the ray from a through the load, from the load away from a (to the border), a
    little wider further from the load; with to_border=False a line through a across the whole image."""
    d = np.asarray(load) - a
    r_load = float(np.hypot(*d))
    d /= r_load
    r = rng.uniform(r_load if to_border else 0.0, r_load + 400.0, n)
    across = rng.normal(0.0, 0.6 + 4.0 * np.clip((r - r_load) / 300.0, 0.0, 1.0), n)
    return a[0] + r * d[0] - across * d[1], a[1] + r * d[1] + across * d[0]


def _fly(window: PencilWindow, updates: int, make: Callable[[], tuple[np.ndarray, np.ndarray]],
         rng: np.random.Generator) -> None:
    """updates more updates, each of the events make() draws, after the window's latest."""
    t0 = max(window.newest_us, 0)
    for k in range(updates):
        x, y = make()
        window.advance(_events(x, y, t0 + k * PERIOD_US, rng), t0 + (k + 1) * PERIOD_US)


def _ground_and_cable(rng: np.random.Generator, pencil: Pencil, rate_per_s: float, load: tuple[float, float],
                      n: int, to_border: bool = True) -> Callable[[], tuple[np.ndarray, np.ndarray]]:
    """Each update's events: ground at rate_per_s and n of one cable (or, to_border=False, a line)."""

    def make() -> tuple[np.ndarray, np.ndarray]:
        gx, gy = _ground(rng, rate_per_s)
        cx, cy = _cable(rng, pencil.a, load, n, to_border)
        return np.concatenate([gx, cx]), np.concatenate([gy, cy])

    return make


@pytest.fixture
def config() -> Config:
    return Config()


def test_finds_the_cable_over_ground_busier_than_it(config: Config) -> None:
    """Ground at 4 Mev/s (100 k events in the window, 15 times the cable's): the end within a cell."""
    rng = np.random.default_rng(1)
    pencil = _pencil(config)
    window = PencilWindow(pencil, WINDOW_US)
    load = (190.0, 140.0)

    _fly(window, 5, _ground_and_cable(rng, pencil, 4e6, load, 1300), rng)
    found = find_cable(window, None, _settings(config))
    assert found is not None
    assert np.hypot(found.end_uv[0] - load[0], found.end_uv[1] - load[1]) <= 1.5 * config.estimator.ray_cell_px
    assert found.sigmas >= config.estimator.ray_min_sigmas


def _drifting_texture(rng: np.random.Generator) -> Callable[[], tuple[np.ndarray, np.ndarray]]:
    """Fine texture everywhere, clumped as real texture is, drifting as the ground does under a moving
    vehicle (2 Mev/s spread out, 1.6 Mev/s in 600 clumps of 1.5 px)."""
    blobs = rng.uniform((0, 0), (346, 260), (600, 2))
    velocity = np.array([60.0, 90.0]) * PERIOD_US / 1e6  # px per update

    def make() -> tuple[np.ndarray, np.ndarray]:
        blobs[:] = (blobs + velocity) % (346, 260)
        gx, gy = _ground(rng, 2e6)
        k = rng.integers(0, len(blobs), 8000)
        bx, by = blobs[k, 0] + rng.normal(0, 1.5, k.size), blobs[k, 1] + rng.normal(0, 1.5, k.size)
        return np.concatenate([gx, bx]), np.concatenate([gy, by])

    return make


def test_texture_alone_gives_no_valid_estimate(config: Config) -> None:
    """Over texture alone the estimator starts tracks now and then (the clumps line up with a ray for a
    few updates) but drops each once it has found its cable in under half its updates, and with it
    what it measured: no estimate is ever valid. (Before the tracks were dropped: 233 valid estimates
    of these 400 and 60 detections; now 33 detections.)"""
    rng = np.random.default_rng(2)
    make = _drifting_texture(rng)
    estimator, level = CableEstimator(config), AttitudeTrack.level()
    detected = valid = 0
    for k in range(400):
        x, y = make()
        estimate = estimator.update(_events(x, y, k * PERIOD_US, rng), (k + 1) * PERIOD_US, level)
        detected += estimate.detected
        valid += estimate.valid
    assert valid == 0
    assert detected < 40


def test_small_objects_drifting_are_no_cable(config: Config) -> None:
    """Two small objects crossing an empty view (the no-cable DVS recording's case)."""
    rng = np.random.default_rng(3)
    window = PencilWindow(_pencil(config), WINDOW_US)
    found = 0
    for k in range(60):
        centres = np.array([[40 + 4 * k, 60.0], [300 - 3 * k, 200.0]])
        pick = rng.integers(0, 2, 600)
        x = centres[pick, 0] + rng.normal(0, 4, pick.size)
        y = centres[pick, 1] + rng.normal(0, 4, pick.size)
        noise_x, noise_y = _ground(rng, 2e4)
        window.advance(_events(np.concatenate([x, noise_x]), np.concatenate([y, noise_y]), k * PERIOD_US, rng),
                       (k + 1) * PERIOD_US)
        found += find_cable(window, None, _settings(config)) is not None
    assert found == 0


def test_a_line_on_the_ground_through_a_is_no_cable(config: Config) -> None:
    """A kerb lying exactly along a ray of the pencil runs on to the far border: no load ends it."""
    rng = np.random.default_rng(4)
    pencil = _pencil(config)
    window = PencilWindow(pencil, WINDOW_US)

    _fly(window, 5, _ground_and_cable(rng, pencil, 1e6, (200.0, 130.0), 1500, to_border=False), rng)
    assert find_cable(window, None, _settings(config)) is None


def test_the_load_leaving_the_image_is_no_detection(config: Config) -> None:
    """The load past the top border: the cable's run reaches the border, no end is inside the image."""
    rng = np.random.default_rng(5)
    pencil = _pencil(config)
    window = PencilWindow(pencil, WINDOW_US)

    _fly(window, 5, _ground_and_cable(rng, pencil, 5e5, (185.0, -15.0), 2000), rng)
    assert find_cable(window, None, _settings(config)) is None


def test_the_gate_keeps_the_track_on_its_cable(config: Config) -> None:
    """Two cables in view: with a prediction the one within the gate is found, not the stronger one."""
    rng = np.random.default_rng(6)
    pencil = _pencil(config)
    window = PencilWindow(pencil, WINDOW_US)
    near, strong = (150.0, 150.0), (250.0, 120.0)

    def make() -> tuple[np.ndarray, np.ndarray]:
        gx, gy = _ground(rng, 5e5)
        ax, ay = _cable(rng, pencil.a, near, 600)
        bx, by = _cable(rng, pencil.a, strong, 2400)
        return np.concatenate([gx, ax, bx]), np.concatenate([gy, ay, by])

    _fly(window, 5, make, rng)
    anywhere = find_cable(window, None, _settings(config))
    gated = find_cable(window, (near[0] + 8.0, near[1] - 6.0), _settings(config))
    # Acquiring, two lines alike stand out from the ground's chance alignments less than one would (the
    # other counts among the rays it is judged against): it takes the stronger, or neither; never the weaker.
    assert anywhere is None or np.hypot(anywhere.end_uv[0] - strong[0], anywhere.end_uv[1] - strong[1]) < 6
    assert gated is not None and np.hypot(gated.end_uv[0] - near[0], gated.end_uv[1] - near[1]) < 6


def test_the_window_forgets_what_left_it(config: Config) -> None:
    """Counts are exact running sums: after the window has passed with no events, nothing is left."""
    rng = np.random.default_rng(7)
    window = PencilWindow(_pencil(config), WINDOW_US)
    _fly(window, 5, lambda: _ground(rng, 1e6), rng)
    assert window.grid().sum() > 0
    empty = np.empty(0, dtype=EVENT_DTYPE)
    for k in range(5, 10):
        window.advance(empty, (k + 1) * PERIOD_US)
    assert not window.grid().any() and not window.time_grid().any()


def test_pencil_maps_every_pixel_and_back(config: Config) -> None:
    """coordinates() inverts point(), and every pixel lies in one cell."""
    pencil = _pencil(config)
    assert pencil.area.sum() == 346 * 260
    for u, v in [(10.0, 10.0), (173.0, 130.0), (340.0, 250.0)]:
        ray, s = pencil.coordinates(u, v)
        assert np.allclose(pencil.point(ray, s), (u, v))
    # The cable's image is far wider near the lens (the bottom border, the rays' start) than at the top.
    seen = pencil.area > 0
    cells = np.nonzero(seen.any(axis=0))[0]
    assert pencil.half_width[seen[:, cells[0]], cells[0]].min() >= 2
    assert pencil.half_width[seen[:, cells[-1]], cells[-1]].max() == 1


def _polarity(events: EventArray, on_share: float, rng: np.random.Generator) -> EventArray:
    events["p"] = rng.random(events.shape[0]) < on_share
    return events


def test_the_edge_of_a_darkening_region_is_no_new_track(config: Config) -> None:
    """Events lined up with a ray from the border to an end, all of one polarity (the edge of a patch of
    ground growing darker, as blob ground and cloud shadows make): no track starts on it. The same line
    of both polarities alike is a cable."""
    pencil = _pencil(config)
    load = (190.0, 140.0)
    for on_share, expected in ((0.05, False), (0.5, True)):
        rng = np.random.default_rng(9)
        window = PencilWindow(pencil, WINDOW_US)
        for k in range(5):
            gx, gy = _ground(rng, 2e5)
            cx, cy = _cable(rng, pencil.a, load, 1300)
            ground = _events(gx, gy, k * PERIOD_US, rng)
            line = _polarity(_events(cx, cy, k * PERIOD_US, rng), on_share, rng)
            both = np.concatenate([ground, line])
            window.advance(both[np.argsort(both["t"], kind="stable")], (k + 1) * PERIOD_US)
        assert (find_cable(window, None, _settings(config)) is not None) is expected


def test_a_line_along_the_image_border_is_no_cable(config: Config) -> None:
    """A line of events on the ray of the pencil that runs nearest the image's side border: the ground
    beside it lies partly off the image, so it cannot be told from the ground there and is not taken
    (judged by the one side in the image, such rays were where every no-cable scene's tracks started)."""
    rng = np.random.default_rng(10)
    pencil = _pencil(config)
    window = PencilWindow(pencil, WINDOW_US)
    # The load's image 3 px inside the right border, 60 px above the bottom: its ray runs along the border.
    load = (342.0, 200.0)
    _fly(window, 5, _ground_and_cable(rng, pencil, 5e5, load, 1300), rng)
    found = find_cable(window, None, _settings(config))
    assert found is None or found.end_uv[0] < 300.0



def test_a_track_found_in_under_half_its_updates_is_dropped(config: Config) -> None:
    """CableTrack.tally: judged once reacquire_after updates are in, over the last pendulum_coast_ms."""
    estimator = CableEstimator(config)
    track, est = estimator.track, config.estimator
    assert all(track.tally(found=k % 2 == 0) for k in range(est.reacquire_after))  # half: kept
    assert not track.tally(found=False)  # 5 of 11
    track.forget()
    assert all(track.tally(found=False) for _ in range(est.reacquire_after - 1))  # too few to judge
    span = round(est.pendulum_coast_ms / est.update_period_ms)
    track.forget()
    for _ in range(span):
        track.tally(found=True)
    # A cable seen in every update of the span survives a gap of just under half the span, not more.
    assert all(track.tally(found=False) for _ in range(span // 2))
    assert not track.tally(found=False)
