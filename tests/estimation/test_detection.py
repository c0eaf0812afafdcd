from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.config import EstimatorConfig
from cableflight.estimation.detection import _lower_end
from cableflight.estimation.line import CableLine, lower_end, lower_ends

# The x axis as the cable's line, pointing towards the load.
LINE = CableLine(np.array([0.0, 0.0]), np.array([1.0, 0.0]))
SETTINGS = EstimatorConfig(line_short_gap_px=16.0, line_max_gap_px=25.0, line_long_gap_px=45.0)


def _on_line(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return s.astype(float), np.zeros(s.shape)


def test_ground_past_the_load_is_cut_off_when_the_track_says_so() -> None:
    # The cable up to the load at 40 px, a 20 px gap, then ground texture in line with it.
    u, v = _on_line(np.concatenate([np.arange(10, 41, 3), [60, 64, 70]]))
    assert _lower_end(LINE, LINE.along(u, v), 10.0, SETTINGS, None) == pytest.approx(70.0)  # no track: the usual walk
    assert _lower_end(LINE, LINE.along(u, v), 10.0, SETTINGS, (42.0, 0.0)) == pytest.approx(40.0)


def test_a_quiet_load_end_is_bridged_when_the_track_says_so() -> None:
    # At a turning point: the cable near the camera, a 35 px quiet stretch, the load's end at 70 px.
    u, v = _on_line(np.concatenate([np.arange(10, 31, 4), [66, 70]]))
    assert _lower_end(LINE, LINE.along(u, v), 10.0, SETTINGS, None) == pytest.approx(30.0)
    assert _lower_end(LINE, LINE.along(u, v), 10.0, SETTINGS, (68.0, 0.0)) == pytest.approx(70.0)
    # A prediction between them takes the nearer; a tie keeps the usual walk.
    assert _lower_end(LINE, LINE.along(u, v), 10.0, SETTINGS, (40.0, 0.0)) == pytest.approx(30.0)
    assert _lower_end(LINE, LINE.along(u, v), 10.0, SETTINGS, (50.0, 0.0)) == pytest.approx(30.0)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 300.0), min_size=0, max_size=40), st.floats(-10.0, 200.0),
       st.lists(st.floats(1.0, 80.0), min_size=1, max_size=4))
def test_lower_ends_equals_lower_end_gap_by_gap(s: list[float], start: float, gaps: list[float]) -> None:
    u, v = _on_line(np.array(s))
    together = lower_ends(LINE.along(u, v), start, np.array(gaps))
    one_by_one = [lower_end(LINE.along(u, v), start, g) for g in gaps]
    np.testing.assert_allclose(together, one_by_one)
