from __future__ import annotations

import numpy as np

from cableflight.sim.dvs import DvsParameters, DvsSensor

QUIET = DvsParameters(threshold=0.2, threshold_sigma=0.0, refractory_us=0, noise_rate_hz=0.0, hot_pixel_fraction=0.0)


def _sensor(params: DvsParameters = QUIET, w: int = 4, h: int = 3) -> DvsSensor:
    sensor = DvsSensor(w, h, params, np.random.default_rng(0))
    sensor.reset(np.zeros((h, w)), 0)
    return sensor


def test_a_brightness_step_gives_one_event_per_threshold_with_interpolated_times() -> None:
    sensor = _sensor()
    img = np.zeros((3, 4))
    img[1, 2] = 0.65  # 3 thresholds of 0.2 up
    img[0, 0] = -0.45  # 2 thresholds down
    events = sensor.step(img, 1000)
    on = events[events["p"] == 1]
    off = events[events["p"] == 0]
    assert (on["x"].tolist(), on["y"].tolist()) == ([2, 2, 2], [1, 1, 1])
    assert (off["x"].tolist(), off["y"].tolist()) == ([0, 0], [0, 0])
    # Crossings at 0.2, 0.4, 0.6 of a linear ramp to 0.65 over 1000 us.
    np.testing.assert_array_equal(on["t"], np.ceil(np.array([0.2, 0.4, 0.6]) / 0.65 * 1000).astype(int))
    assert np.all(np.diff(events["t"]) >= 0)
    # The reference stays at the last crossing: 0.05 more is not an event, 0.15 more is.
    img[1, 2] = 0.70
    assert sensor.step(img, 2000).shape[0] == 0
    img[1, 2] = 0.81
    assert sensor.step(img, 3000)["p"].tolist() == [1]


def test_refractory_period_drops_crossings_too_close_together() -> None:
    params = DvsParameters(
        threshold=0.1, threshold_sigma=0.0, refractory_us=300, noise_rate_hz=0.0, hot_pixel_fraction=0.0
    )
    sensor = _sensor(params, 1, 1)
    events = sensor.step(np.full((1, 1), 1.0), 1000)  # 10 crossings in 1 ms, 100 us apart
    assert 3 <= events.shape[0] <= 4
    assert np.all(np.diff(events["t"]) >= 300)


def test_background_noise_rate_and_hot_pixels() -> None:
    params = DvsParameters(noise_rate_hz=2.0, hot_pixel_fraction=0.01, hot_pixel_rate_hz=500.0)
    sensor = DvsSensor(100, 100, params, np.random.default_rng(3))
    still = np.zeros((100, 100))
    sensor.reset(still, 0)
    events = np.concatenate([sensor.step(still, k * 1000) for k in range(1, 1001)])  # 1 s
    flat = events["y"].astype(int) * 100 + events["x"]
    counts = np.bincount(flat, minlength=10_000)
    hot = np.sort(counts)[-100:]
    assert hot.min() > 300  # the 100 hot pixels fire at about 500 Hz
    background = np.sort(counts)[:-100]
    assert 1.5 < background.mean() < 2.5
    assert np.all(np.diff(events["t"]) >= 0)
