"""The camera clock mapping recovers offset and drift from late-arriving transfers."""

from __future__ import annotations

import numpy as np
import pytest

from cableflight.events.camera_clock import CameraClock


@pytest.mark.parametrize("drift_ppm", [-80.0, 0.0, 50.0])
def test_offset_and_drift_through_random_latency(drift_ppm: float) -> None:
    rng = np.random.default_rng(1)
    clock = CameraClock()
    offset_s = 1234.5
    cam_us = np.arange(0, 120_000_000, 1000)  # a transfer each ms for two minutes
    true_host = offset_s + cam_us / 1e6 * (1 + drift_ppm * 1e-6)
    arrival = true_host + rng.exponential(0.0015, len(cam_us)) + 0.0002  # USB: never early, sometimes late
    for c, h in zip(cam_us.tolist(), arrival.tolist(), strict=True):
        clock.observe(c, h)
    probe = cam_us[-5000:]
    err = clock.to_host(probe) - (offset_s + probe / 1e6 * (1 + drift_ppm * 1e-6))
    assert np.abs(err).max() < 0.0005  # half a millisecond, over the last 5 s
    assert clock.drift_ppm == pytest.approx(drift_ppm, abs=5.0)


def test_a_timestamp_reset_starts_the_fit_again() -> None:
    clock = CameraClock()
    for k in range(100):
        clock.observe(10_000_000 + k * 100_000, 50.0 + 10.0 + k * 0.1)
    clock.observe(1000, 80.0)  # the camera's clock went back to zero
    assert clock.to_host(1000) == pytest.approx(80.0)
    with pytest.raises(ValueError, match="no observation"):
        CameraClock().to_host(0)
