from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.config import EstimatorConfig
from cableflight.estimation.detection import (
    CableDetection,
    HeldEnd,
    TakeOverVotes,
    _dense_end,
    _lower_end,
    track_cable,
)
from cableflight.estimation.line import CableLine, fit_line_through, lower_end, lower_ends
from cableflight.estimation.selection import _taking_over, select_cable
from cableflight.estimation.voxels import VoxelCloud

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


# The attachment point projects above the image and lies behind the camera (the downward mount): the
# visible cable runs up the image from its bottom edge and the load is its end nearest the top.
ATTACH_H = np.array([-173.0, 245.0, -1.0])


def _cloud(pieces: list[tuple[np.ndarray, np.ndarray]]) -> tuple[VoxelCloud, np.ndarray]:
    """Mixed-polarity centroids in clusters (u, v): one label per piece, the index of its first point."""
    u = np.concatenate([p[0] for p in pieces]).astype(float)
    v = np.concatenate([p[1] for p in pieces]).astype(float)
    starts = np.cumsum([0] + [p[0].size for p in pieces[:-1]])
    labels = np.repeat(starts, [p[0].size for p in pieces]).astype(np.int64)
    n = u.size
    ones, zeros = np.ones(n), np.zeros(n, dtype=np.int64)
    return VoxelCloud(u, v, np.full(n, 1000.0), 0.5 * ones, 2 * ones, zeros, zeros, zeros), labels


def _through_attach(v: np.ndarray, du_per_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Points at heights v on a line through the attachment point's image, tilted by du_per_px."""
    return 173.0 + du_per_px * (v + 245.0), v


def _select(pieces: list[tuple[np.ndarray, np.ndarray]], predicted_uv: tuple[float, float],
            held: HeldEnd | None = None) -> CableDetection:
    """select_cable over clusters made of these pieces; it must find a cable."""
    cloud, labels = _cloud(pieces)
    found = select_cable(cloud, labels, SETTINGS, ATTACH_H, predicted_uv, 346, 260, held)
    assert found is not None
    return found


def test_the_load_end_beyond_a_quiet_stretch_of_the_same_line_is_kept() -> None:
    # At a turning point: the cable near the camera (v 200-250) busy, the load's end (v 100-112) barely
    # seen, 88 px of quiet between them. The load end's own line is off by a noise-sized angle: its end
    # lies 3.5 px from the busy line, the busy line 4.5 px and more from its. The prediction is at the load.
    near_part = _through_attach(np.arange(200.0, 251.0, 2.0))
    load_end = _through_attach(np.arange(100.0, 113.0, 2.0), 0.01)
    found = _select([near_part, load_end], (176.0, 103.0))
    np.testing.assert_allclose(found.end, [173.0 + 0.01 * 345.0, 100.0], atol=0.05)


def test_a_far_larger_line_elsewhere_still_takes_over_from_the_prediction() -> None:
    # The same busy line, and near the prediction a small cluster on another line through the
    # attachment point (30 px across at v = 100): the prediction went astray, the large line wins.
    cable, stray = _through_attach(np.arange(120.0, 251.0, 2.0)), _through_attach(np.arange(100.0, 113.0, 2.0), 0.087)
    found = _select([cable, stray], (float(stray[0][0]), 103.0))
    np.testing.assert_allclose(found.end, [173.0, 120.0], atol=1e-6)


def test_a_far_larger_line_takes_over_from_a_line_near_the_prediction_once_seen_for_confirm_updates() -> None:
    # Near the prediction a small line (7 centroids, 30 px across at v = 100); 75 px away a line six
    # times larger (v 170-250), its end outside the gate, on another line: the prediction may have gone
    # astray, or the larger line may outweigh a quiet load end for an update or two.
    cable, stray = _through_attach(np.arange(170.0, 251.0, 2.0)), _through_attach(np.arange(100.0, 113.0, 2.0), 0.087)
    cloud, labels = _cloud([cable, stray])
    predicted = (float(stray[0][0]), 101.0)
    votes = None
    for seen in range(1, SETTINGS.confirm_updates):
        found = select_cable(cloud, labels, SETTINGS, ATTACH_H, predicted, 346, 260, None, votes)
        assert found is not None and found.contested is not None
        np.testing.assert_allclose(found.end, [stray[0][0], 100.0], atol=1e-6)  # the line near the prediction
        assert found.contested.count == seen and found.contested.uv == pytest.approx((173.0, 170.0))
        votes = found.contested
    for seen in range(SETTINGS.confirm_updates, SETTINGS.confirm_updates + 2):
        found = select_cable(cloud, labels, SETTINGS, ATTACH_H, predicted, 346, 260, None, votes)
        assert found is not None and found.contested is not None and found.contested.count == seen
        np.testing.assert_allclose(found.end, [173.0, 170.0], atol=1e-6)  # seen there long enough: taken over
        votes = found.contested  # and taken over while it lasts, the prediction still where it was
    # Votes for a line elsewhere (beyond the gate of where it is now) start again from one.
    elsewhere = TakeOverVotes((173.0, 60.0), SETTINGS.confirm_updates - 1)
    found = select_cable(cloud, labels, SETTINGS, ATTACH_H, predicted, 346, 260, None, elsewhere)
    assert found is not None and found.contested is not None and found.contested.count == 1


NEAR_PART = _through_attach(np.arange(190.0, 251.0, 2.0))  # the cable near the camera, v 190-250


def test_a_load_end_gone_quiet_is_held_where_it_was_last_seen() -> None:
    # The load's end was seen at v = 150 an update ago; now only the part near the camera shows.
    held = HeldEnd((173.0, 150.0), allowance_px=SETTINGS.line_short_gap_px + 2.5)
    found = _select([NEAR_PART], (173.0, 151.0), held)
    assert found.held
    np.testing.assert_allclose(found.end, [173.0, 150.0], atol=1e-6)
    # Without an established track nothing is held: the end is the one seen.
    found = _select([NEAR_PART], (173.0, 151.0))
    assert not found.held
    np.testing.assert_allclose(found.end, [173.0, 190.0], atol=1e-6)


def test_an_end_that_moved_no_faster_than_it_can_or_has_support_beyond_is_not_held() -> None:
    # Last seen 40 px further 0.1 s ago: at 500 px/s it can have moved 50 px.
    found = _select([NEAR_PART], (173.0, 160.0), HeldEnd((173.0, 150.0), SETTINGS.line_short_gap_px + 50.0))
    assert not found.held
    np.testing.assert_allclose(found.end, [173.0, 190.0], atol=1e-6)
    # Support beyond the end (ground texture in line, past a gap no walk bridges): the end is not quiet.
    ground = _through_attach(np.arange(100.0, 111.0, 2.0))
    found = _select([NEAR_PART, ground], (173.0, 140.0), HeldEnd((173.0, 150.0), SETTINGS.line_short_gap_px + 2.5))
    assert not found.held


def test_a_far_larger_line_short_of_the_end_last_seen_holds_it_there() -> None:
    # Nothing near the prediction, the part near the camera large and alone: it takes over, but the
    # end last seen lies on its line 40 px beyond its end, further than the end can have moved.
    held = HeldEnd((173.0, 150.0), allowance_px=SETTINGS.line_short_gap_px + 2.5)
    found = _select([NEAR_PART], (173.0, 140.0), held)
    assert found.held
    np.testing.assert_allclose(found.end, [173.0, 150.0], atol=1e-6)
    # The same over a small stray cluster near the prediction (the other take-over, by size).
    stray = _through_attach(np.arange(136.0, 147.0, 2.0), 0.087)
    found = _select([NEAR_PART, stray], (float(stray[0][-1]), 146.0), held)
    assert found.held
    np.testing.assert_allclose(found.end, [173.0, 150.0], atol=1e-6)


def test_a_far_larger_line_that_misses_the_end_last_seen_takes_over_as_before() -> None:
    taking_over = _select([NEAR_PART], (173.0, 140.0))  # no end last seen: the line's own end
    np.testing.assert_allclose(taking_over.end, [173.0, 190.0], atol=1e-6)
    allowance = SETTINGS.line_short_gap_px + 2.5
    # The end last seen lies 30 px across the line: another line, the take-over stands.
    assert _taking_over(taking_over, HeldEnd((203.0, 150.0), allowance)) is taking_over
    # It lies within reach of the line's end: the end may really have moved there.
    assert _taking_over(taking_over, HeldEnd((173.0, 175.0), allowance)) is taking_over
    # Beyond reach, on the line (a few px off it, as its angle turns): held there, projected onto it.
    held = _taking_over(taking_over, HeldEnd((176.0, 150.0), allowance))
    assert held.held and held.members is taking_over.members
    np.testing.assert_allclose(held.end, [173.0, 150.0], atol=1e-6)


def _disc(centre: tuple[float, float], radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Centroids on a 2 px grid filling a disc: the load's silhouette."""
    u, v = np.meshgrid(np.arange(-radius, radius + 0.1, 2.0), np.arange(-radius, radius + 0.1, 2.0))
    inside = u**2 + v**2 <= radius**2
    return centre[0] + u[inside], centre[1] + v[inside]


def test_the_load_silhouette_near_the_prediction_passes_for_the_cable_and_elsewhere_not() -> None:
    load = _disc((173.0, 150.0), 9.0)
    cloud, labels = _cloud([load])
    rms = fit_line_through(ATTACH_H, cloud.u, cloud.v, cloud.count).rms_px
    assert SETTINGS.line_support_px < rms <= 1.25 * SETTINGS.line_support_px  # wider than a cable's line
    found = _select([load], (173.0, 145.0))
    assert found.end[1] == pytest.approx(143.0)  # the disc's extreme towards the load's tip, in the line's band
    # The same blob far from the prediction, or with no prediction: ground, not a line.
    assert select_cable(cloud, labels, SETTINGS, ATTACH_H, (173.0, 60.0), 346, 260) is None
    assert select_cable(cloud, labels, SETTINGS, ATTACH_H, None, 346, 260) is None


def test_a_sparse_tail_past_the_densest_part_is_cut_off_and_a_sparse_load_end_is_not() -> None:
    along = np.arange(0.0, 100.0, 3.0)  # 0..99
    # Counts rising towards the load (the foreshortened lower cable and the load) up to 60 px, then
    # ground texture in line with it: the end is where the dense part stops.
    rising = np.where(along <= 60.0, 10.0 + along, 3.0)
    assert _dense_end(rising, along, 99.0, SETTINGS) == pytest.approx(60.0)
    # The densest part far up the line and the load's end sparse (a turning point): nothing is cut.
    falling = np.where(along <= 60.0, 70.0 - along, 3.0)
    assert _dense_end(falling, along, 99.0, SETTINGS) == pytest.approx(99.0)
    # A sparse tail shorter than line_short_gap_px is the load's own edge: kept.
    short_tail = np.where(along <= 87.0, 10.0 + along, 3.0)
    assert _dense_end(short_tail, along, 99.0, SETTINGS) == pytest.approx(99.0)
    # Only the walk's own points count: a walk that ended at 60 px is left there.
    assert _dense_end(rising, along, 60.0, SETTINGS) == pytest.approx(60.0)
    # The same in a whole detection: voxels of 10-40 events from v = 250 up to the load at v = 160, then
    # 2-event texture in line up to v = 130.
    cloud, labels = _cloud([_through_attach(np.arange(130.0, 251.0, 3.0))])
    cloud = dataclasses.replace(cloud, count=np.where(cloud.v >= 160.0, 10.0 + (250.0 - cloud.v) / 3, 2.0))
    found = select_cable(cloud, labels, SETTINGS, ATTACH_H, None, 346, 260)
    assert found is not None
    assert found.end[1] == pytest.approx(160.0)
    assert cloud.v[found.members].min() == pytest.approx(160.0)


def test_the_load_cluster_further_along_and_nearer_the_prediction_extends_a_short_line() -> None:
    # The cable near the camera (v 190-250) on the line through a, and 30 px beyond its end, 7 px to
    # its side, the load's compact cluster (v 150-160), outside the band, so no piece of that line.
    load = (np.full(6, 180.0), np.arange(150.0, 161.0, 2.0))
    found = _select([NEAR_PART, load], (180.0, 152.0))
    np.testing.assert_allclose(found.end, [180.0, 150.0], atol=0.2)
    # Predicted at the near part's end: that end stands.
    found = _select([NEAR_PART, load], (173.0, 188.0))
    np.testing.assert_allclose(found.end, [173.0, 190.0], atol=1e-6)
    # A cluster 20 px to the side is another line, not the load's end of this one.
    aside = (np.full(6, 193.0), np.arange(150.0, 161.0, 2.0))
    found = _select([NEAR_PART, aside], (193.0, 170.0))
    np.testing.assert_allclose(found.end, [173.0, 190.0], atol=1e-6)


def test_the_load_outline_astride_the_line_extends_it_towards_the_end_last_seen() -> None:
    # The load's outline (a disc 18 px across, 4 px to the line's side) 30 px beyond the near part's
    # end: too wide for a line of its own and 22 px from the prediction, so no cable by itself. The
    # prediction lags 18 px towards the short end; the end last seen is at the disc's far edge.
    load = _disc((177.0, 150.0), 9.0)
    cloud, labels = _cloud([NEAR_PART, load])
    assert fit_line_through(ATTACH_H, *load, np.ones(load[0].size)).rms_px > SETTINGS.line_support_px
    last_seen = HeldEnd((177.0, 142.0), allowance_px=60.0)  # not so long ago that the end may have moved
    found = select_cable(cloud, labels, SETTINGS, ATTACH_H, (173.0, 172.0), 346, 260, last_seen)
    assert found is not None and not found.held
    # The outline's far edge (its points lie on a 2 px grid: v = 143), on the near part's line.
    np.testing.assert_allclose(found.end, [173.0, load[1].min()], atol=0.25)
    # Without the end last seen the prediction alone decides, and it is nearer the near part's end.
    found = select_cable(cloud, labels, SETTINGS, ATTACH_H, (173.0, 172.0), 346, 260)
    assert found is not None
    np.testing.assert_allclose(found.end, [173.0, 190.0], atol=0.25)


def test_a_larger_line_carrying_the_near_part_on_past_its_end_is_the_cable() -> None:
    # The track is on the near part (its end predicted at v = 188); the cable's lower part, 2.6 times
    # larger, lies 50 px further on, on a line 1 deg off (9 px from the near part's end): no walk
    # bridges the quiet middle, and the gate keeps it out. It carries the near part on: the load is there.
    lower = _through_attach(np.arange(60.0, 141.0), 0.02)
    found = _select([NEAR_PART, lower], (173.0, 188.0))
    np.testing.assert_allclose(found.end, [173.0 + 0.02 * (60.0 + 245.0), 60.0], atol=0.25)
    # Only 1.2 times larger: not taken over.
    found = _select([NEAR_PART, _through_attach(np.arange(60.0, 97.0), 0.02)], (173.0, 188.0))
    np.testing.assert_allclose(found.end, [173.0, 190.0], atol=1e-6)
    # As large but on another line (22 px from the near part's end): another line, not this cable.
    found = _select([NEAR_PART, _through_attach(np.arange(60.0, 141.0), 0.05)], (173.0, 188.0))
    np.testing.assert_allclose(found.end, [173.0, 190.0], atol=1e-6)


def _grid(u0: float, u1: float, v0: float, v1: float) -> tuple[np.ndarray, np.ndarray]:
    """Ground texture: a centroid every 2 px over a rectangle."""
    uu, vv = np.meshgrid(np.arange(u0, u1, 2.0), np.arange(v0, v1, 2.0))
    return uu.ravel(), vv.ravel()


def test_the_fallback_follows_the_band_that_stands_out_near_the_load_and_not_busy_ground() -> None:
    # No mixed-polarity cluster: track_cable looks at every busy voxel (2 events each here) around the
    # last line (u = 173, through the attachment point's image), with the predicted end at v = 102.
    previous = fit_line_through(ATTACH_H, *NEAR_PART, np.ones(NEAR_PART[0].size))
    cable = _through_attach(np.arange(100.0, 251.0, 2.0))
    predicted = (173.0, 102.0)
    cloud, _ = _cloud([cable])
    found = track_cable(cloud, previous, predicted, SETTINGS, ATTACH_H)
    assert found is not None and found.members.size == cable[0].size
    np.testing.assert_allclose(found.end, predicted, atol=1e-6)  # the end is the prediction, on the line
    # Busy ground all over: the band does not stand out from the bands beside it.
    cloud, _ = _cloud([cable, _grid(121.0, 230.0, 90.0, 250.0)])
    assert track_cable(cloud, previous, predicted, SETTINGS, ATTACH_H) is None
    # Busy ground only near the camera (v 180-250): near the load the band stands out, and is followed.
    cloud, _ = _cloud([cable, _grid(121.0, 230.0, 180.0, 250.0)])
    found = track_cable(cloud, previous, predicted, SETTINGS, ATTACH_H)
    assert found is not None
    np.testing.assert_allclose(found.end, predicted, atol=1.0)  # ground in the band tilts the line a little


def test_the_fallback_takes_a_band_half_again_as_busy_as_the_bands_beside_it() -> None:
    # The cable (a centroid every 2 px, u = 173) and ground lines 16 px to either side of it, in the
    # bands beside it. Near the predicted end (v = 102) the cable's band holds 17 busy voxels.
    previous = fit_line_through(ATTACH_H, *NEAR_PART, np.ones(NEAR_PART[0].size))
    cable = _through_attach(np.arange(100.0, 251.0, 2.0))
    predicted = (173.0, 102.0)

    def beside(step: float) -> list[tuple[np.ndarray, np.ndarray]]:
        v = np.arange(100.0, 251.0, step)
        return [(np.full(v.size, 157.0), v), (np.full(v.size, 189.0), v)]

    # Every 3 px beside: 10 near the end on each side, the band 1.7 times their mean.
    cloud, _ = _cloud([cable, *beside(3.0)])
    found = track_cable(cloud, previous, predicted, SETTINGS, ATTACH_H)
    assert found is not None and found.members.size == cable[0].size
    # Every 2 px beside: 14 on each side, the band 1.2 times their mean: ground as busy as the cable.
    cloud, _ = _cloud([cable, *beside(2.0)])
    assert track_cable(cloud, previous, predicted, SETTINGS, ATTACH_H) is None
