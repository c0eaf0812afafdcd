from __future__ import annotations

import numpy as np
import pytest

from cableflight.estimation.line import fit_line_through, lower_end


def _points_on(
    a: np.ndarray, angle: float, s: np.ndarray, noise: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = np.array([np.cos(angle), np.sin(angle)])
    pts = a + s[:, None] * d + noise * rng.normal(size=(s.size, 2))
    return pts[:, 0], pts[:, 1]


@pytest.mark.parametrize("z_sign", [-1.0, 1.0])
def test_line_through_attachment_point_and_which_end_is_lower(z_sign: float) -> None:
    a = np.array([173.0, -245.0])
    s = np.linspace(400.0, 500.0, 30)  # the visible cable, 400..500 px from a
    u, v = _points_on(a, 1.52, s, noise=0.3)
    line = fit_line_through(np.array([a[0], a[1], 1.0]) * z_sign, u, v, np.ones_like(u))
    np.testing.assert_allclose(line.origin, a)
    along = line.along(u, v)
    nearest_a = int(np.argmin(s))
    # Attachment behind the camera (z < 0): the load is the end nearer a; in front: the farther end.
    expected = nearest_a if z_sign < 0 else int(np.argmax(s))
    assert int(np.argmax(along)) == expected
    assert np.sqrt(np.mean(line.across(u, v) ** 2)) < 0.5


def test_attachment_in_the_camera_plane_fixes_the_direction() -> None:
    u, v = _points_on(np.array([50.0, 0.0]), np.pi / 2, np.linspace(10, 90, 20))
    line = fit_line_through(np.array([0.0, 5.0, 0.0]), u, v, np.ones_like(u))
    np.testing.assert_allclose(line.direction, [0.0, 1.0])


def test_lower_end_stops_at_a_gap() -> None:
    a = np.array([0.0, 0.0])
    line = fit_line_through(np.array([0.0, 0.0, 1.0]), *_points_on(a, 0.0, np.array([10.0, 20.0])), np.ones(2))
    s = np.array([10.0, 15.0, 20.0, 40.0, 44.0, 90.0])  # a 46 px gap before the last point
    u, v = _points_on(a, 0.0, s)
    assert lower_end(line.along(u, v), start=20.0, max_gap_px=25.0) == pytest.approx(44.0)
    assert lower_end(line.along(u, v), start=20.0, max_gap_px=10.0) == pytest.approx(20.0)
    assert lower_end(line.along(u, v), start=95.0, max_gap_px=25.0) == pytest.approx(95.0)
