from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.estimation.voxels import VoxelGridSpec, VoxelWindow, voxelize
from cableflight.events import make_events

SPEC = VoxelGridSpec(width=40, height=30, voxel_u=5, voxel_v=5, voxel_us=10_000, window_us=25_000)


def test_centroid_and_mean_polarity_of_hand_made_voxels() -> None:
    # Three events in voxel (0, 0, bin 0), two ON; one OFF event alone in voxel (1, 0, bin 0).
    events = make_events([1000, 2000, 3000, 4000], [0, 2, 4, 7], [1, 1, 4, 2], [1, 1, 0, 0])
    window = VoxelWindow(SPEC)
    window.advance(events, 5000)
    cloud = window.all_voxels()
    order = np.argsort(cloud.u)
    np.testing.assert_allclose(cloud.u[order], [2.0, 7.0])
    np.testing.assert_allclose(cloud.v[order], [2.0, 2.0])
    np.testing.assert_allclose(cloud.t_us[order], [2000.0, 4000.0])
    np.testing.assert_allclose(cloud.polarity[order], [2 / 3, 0.0])
    np.testing.assert_allclose(cloud.count[order], [3, 1])
    mixed = window.mixed_voxels()
    assert len(mixed) == 1 and mixed.u[0] == 2.0


def test_single_polarity_voxels_are_filtered_out() -> None:
    events = make_events([100, 200, 300, 400], [1, 1, 20, 20], [1, 1, 20, 20], [1, 1, 0, 0])
    window = VoxelWindow(SPEC)
    window.advance(events, 500)
    assert len(window.all_voxels()) == 2
    assert len(window.mixed_voxels()) == 0


def test_events_leave_the_window_exactly() -> None:
    events = make_events([1000, 9000], [1, 2], [1, 2], [1, 0])  # one voxel: 10 ms bins
    window = VoxelWindow(SPEC)
    window.advance(events, 9000)
    assert len(window.mixed_voxels()) == 1
    window.advance(events[:0], 26_000)  # the first event is now older than 25 ms
    assert len(window) == 1
    assert len(window.mixed_voxels()) == 0
    window.advance(events[:0], 100_000)
    assert len(window) == 0 and len(window.all_voxels()) == 0


def test_time_bins_close_at_their_end_as_updates_do() -> None:
    # 10 ms bins are (0, 10 ms], (10 ms, 20 ms]: an update at 10 ms takes the event at exactly 10 ms into
    # the bin of the events before it, so its events fill one bin.
    events = make_events([1, 10_000, 10_001], [1, 2, 3], [1, 1, 1], [1, 0, 1])
    window = VoxelWindow(SPEC)
    window.advance(events[:2], 10_000)
    cloud = window.all_voxels()
    assert len(cloud) == 1 and cloud.count[0] == 2 and cloud.t_us[0] == 5000.5
    window.advance(events[2:], 20_000)
    np.testing.assert_array_equal(np.sort(window.all_voxels().cell_t), [0, 1])
    np.testing.assert_array_equal(voxelize(SPEC, events).cell_t, [0, 1])


def _stream(seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 200_000, n))
    return make_events(t, rng.integers(0, 40, n), rng.integers(0, 30, n), rng.integers(0, 2, n))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 3000), st.integers(500, 60_000))
def test_incremental_window_equals_voxelising_from_scratch(seed: int, n: int, period_us: int) -> None:
    events = _stream(seed, n)
    window = VoxelWindow(SPEC)
    lo = 0
    for t_now in range(period_us, 200_000 + period_us, period_us):
        hi = int(np.searchsorted(events["t"], t_now, side="right"))
        window.advance(events[lo:hi], t_now)
        lo = hi
        inside = events[(events["t"] > t_now - SPEC.window_us) & (events["t"] <= t_now)]
        expected = voxelize(SPEC, inside)
        got = window.all_voxels()
        key_e = (expected.cell_t * 1000 + expected.cell_u) * 100 + expected.cell_v
        key_g = (got.cell_t * 1000 + got.cell_u) * 100 + got.cell_v
        oe, og = np.argsort(key_e), np.argsort(key_g)
        np.testing.assert_array_equal(key_e[oe], key_g[og])
        for field in ("u", "v", "t_us", "polarity", "count"):
            np.testing.assert_allclose(getattr(got, field)[og], getattr(expected, field)[oe], rtol=0, atol=1e-6)
        assert len(window) == inside.shape[0]
        mixed, mixed_e = window.mixed_voxels(), expected.subset((expected.polarity > 0) & (expected.polarity < 1))
        np.testing.assert_array_equal(np.sort(mixed.cell_t * 10_000 + mixed.cell_u * 100 + mixed.cell_v),
                                      np.sort(mixed_e.cell_t * 10_000 + mixed_e.cell_u * 100 + mixed_e.cell_v))


def test_an_update_after_a_gap_longer_than_the_window_reuses_slots_exactly() -> None:
    # Events enter before the old ones are expired: after a 70 ms gap the new chunk's bins take the slots
    # the old chunks still hold, and both must come out as if voxelised from scratch.
    events = _stream(11, 3000)
    window, lo = VoxelWindow(SPEC), 0
    for t_now in (5_000, 10_000, 15_000, 85_000, 90_000, 160_000, 200_000):
        hi = int(np.searchsorted(events["t"], t_now, side="right"))
        window.advance(events[lo:hi], t_now)
        lo = hi
        inside = events[(events["t"] > t_now - SPEC.window_us) & (events["t"] <= t_now)]
        expected, got = voxelize(SPEC, inside), window.all_voxels()
        assert len(window) == inside.shape[0] and len(got) == len(expected)
        np.testing.assert_allclose(np.sort(got.t_us), np.sort(expected.t_us))
        np.testing.assert_allclose(np.sort(got.count), np.sort(expected.count))
        mixed = (expected.polarity > 0) & (expected.polarity < 1)
        assert len(window.mixed_voxels()) == int(mixed.sum())


def test_events_outside_the_sensor_are_dropped_not_written_into_other_voxels() -> None:
    # A file made for a larger sensor: x = 45 and y = 31 lie beyond the 40 x 30 grid.
    events = make_events([100, 200, 300, 400], [45, 1, 1, 2], [1, 31, 1, 1], [1, 0, 1, 0])
    window = VoxelWindow(SPEC)
    window.advance(events, 500)
    cloud = window.all_voxels()
    assert len(window) == 2 and len(cloud) == 1
    np.testing.assert_allclose([cloud.u[0], cloud.v[0], cloud.count[0]], [1.5, 1.0, 2.0])
    assert len(window.mixed_voxels()) == 1


def test_a_grid_of_more_cells_than_uint16_holds_keeps_every_voxel_apart() -> None:
    # 1 x 1 px voxels over the DAVIS 346: 89 960 cells a plane, past uint16's 65 536.
    spec = VoxelGridSpec(width=346, height=260, voxel_u=1, voxel_v=1, voxel_us=5_000, window_us=25_000)
    rng = np.random.default_rng(3)
    n = 4000
    events = make_events(np.sort(rng.integers(0, 4_000, n)), rng.integers(0, 346, n), rng.integers(0, 260, n),
                         rng.integers(0, 2, n))
    window = VoxelWindow(spec)
    window.advance(events, 4_000)
    got, expected = window.all_voxels(), voxelize(spec, events)
    key_e = (expected.cell_t * 1000 + expected.cell_u) * 1000 + expected.cell_v
    key_g = (got.cell_t * 1000 + got.cell_u) * 1000 + got.cell_v
    oe, og = np.argsort(key_e), np.argsort(key_g)
    np.testing.assert_array_equal(key_e[oe], key_g[og])
    np.testing.assert_allclose(got.u[og], expected.u[oe])
    np.testing.assert_allclose(got.v[og], expected.v[oe])
    assert int(got.cell_u.max()) > 255 and int(got.cell_v.max()) > 255 - 6
