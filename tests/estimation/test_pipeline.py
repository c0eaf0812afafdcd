"""End to end on simulated scenes: accuracy against the truth, and the fast path against the reference."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Sequence

import numpy as np
import pytest

from cableflight.config import Config
from cableflight.estimation.attitude import AttitudeTrack
from cableflight.estimation.line import CableLine
from cableflight.estimation.offline import EstimateTable, estimate_recording, iter_updates
from cableflight.estimation.pipeline import CableEstimate, CableEstimator
from cableflight.estimation.reference import reference_estimator
from cableflight.estimation.report import TRUTH_HEADER, accuracy
from cableflight.events import make_events
from cableflight.frames import GRAVITY_M_S2, cable_vector
from cableflight.sim.scenes import SimulatedScene


def _truth(scene: SimulatedScene) -> dict[str, np.ndarray]:
    return dict(zip(TRUTH_HEADER, [scene.t_us / 1e6, *scene.truth.T], strict=True))


def _estimate(scene: SimulatedScene, config: Config | None = None) -> EstimateTable:
    track = AttitudeTrack.from_samples(scene.t_us, *scene.attitude.T)
    return estimate_recording(scene.events, config or scene.config, track)


def _rules(config: Config) -> Config:
    """The config with the rules detector: the tests of its held ends, walks and fallbacks."""
    return config.with_detector("rules")


def test_indoor_accuracy_and_detection(indoor_scene: SimulatedScene) -> None:
    table = _estimate(indoor_scene)
    score = accuracy(table, _truth(indoor_scene))
    print(score)
    assert score.detection_rate >= 0.99
    assert score.rmse_phi_L_deg <= 1.0
    assert score.rmse_theta_L_deg <= 1.0
    assert score.rmse_phi_L_dot_deg_s <= 15.0
    # The pendulum's rate (measured 5.6 deg/s; the Bezier's, before the pendulum was the estimate: 9.4).
    assert score.rmse_theta_L_dot_deg_s <= 8.0
    # One estimate every 5 ms whatever the event rate.
    np.testing.assert_array_equal(np.diff(table.t_us), 5000)


def test_outdoor_accuracy_and_detection(outdoor_scene: SimulatedScene) -> None:
    """Blob ground at over 1.5 Mev/s, the vehicle manoeuvring and vibrating, the rules detector (measured:
    1.5 / 1.2 deg, 98 %). The pencil detector scores 0.37 / 1.33 deg here, at 90.5 % detection."""
    table = _estimate(outdoor_scene, _rules(outdoor_scene.config))
    score = accuracy(table, _truth(outdoor_scene))
    print(score)
    assert outdoor_scene.stats["events_per_s"] >= 1.5e6
    assert score.detection_rate >= 0.97
    assert score.rmse_phi_L_deg <= 2.0
    assert score.rmse_theta_L_deg <= 2.0


def test_over_fine_ground_the_pencil_detector_holds_where_the_rules_fail(fine_ground_scene: SimulatedScene) -> None:
    """Ground textured to the pixel, 2-9 Mev/s: the rules detector's clusters span the image and its ends
    go to the ground; the pencil detector finds the cable's ray."""
    pencil = accuracy(_estimate(fine_ground_scene), _truth(fine_ground_scene))
    rules = accuracy(_estimate(fine_ground_scene, _rules(fine_ground_scene.config)), _truth(fine_ground_scene))
    print(pencil, rules)
    assert fine_ground_scene.config.estimator.detector == "pencil"
    assert pencil.detection_rate >= 0.9
    assert max(pencil.rmse_phi_L_deg, pencil.rmse_theta_L_deg) <= 2.0
    assert max(rules.rmse_phi_L_deg, rules.rmse_theta_L_deg) > 2 * max(pencil.rmse_phi_L_deg, pencil.rmse_theta_L_deg)


def test_without_attitude_the_outdoor_estimate_is_worse(outdoor_scene: SimulatedScene) -> None:
    """The vehicle's attitude matters: dropping it must cost accuracy (B != W outdoors)."""
    with_att = accuracy(_estimate(outdoor_scene), _truth(outdoor_scene))
    without = accuracy(estimate_recording(outdoor_scene.events, outdoor_scene.config), _truth(outdoor_scene))
    assert without.rmse_phi_L_deg + without.rmse_theta_L_deg > with_att.rmse_phi_L_deg + with_att.rmse_theta_L_deg


def test_incremental_estimator_equals_the_from_scratch_reference(indoor_scene: SimulatedScene) -> None:
    fast, ref = CableEstimator(_rules(indoor_scene.config)), reference_estimator(indoor_scene.config)
    track = AttitudeTrack.level()
    compared = 0
    for t_now, batch in iter_updates(indoor_scene.events[:200_000], fast.update_period_us):
        a, b = fast.update(batch, t_now, track), ref.update(batch, t_now, track)
        assert a.detected == b.detected and a.candidates == b.candidates
        if a.valid:
            # Same detections; where a Eq. 8 bound binds, the warm and the cold QP stop at OSQP's
            # tolerance from different starts, a few micro-radians apart.
            assert a.u_L == pytest.approx(b.u_L, abs=1e-2)
            assert a.phi_L == pytest.approx(b.phi_L, abs=1e-4)
            assert a.theta_L == pytest.approx(b.theta_L, abs=1e-4)
            compared += 1
    assert compared > 50


def test_no_events_gives_invalid_estimates_not_errors(indoor_scene: SimulatedScene) -> None:
    estimator = CableEstimator(indoor_scene.config)
    empty = make_events([], [], [], [])
    for k in range(1, 20):
        est = estimator.update(empty, k * 5000, AttitudeTrack.level())
        assert not est.detected and not est.valid and np.isnan(est.phi_L)


@pytest.mark.parametrize("seed", range(6))
def test_random_event_storms_never_break_the_estimator(indoor_scene: SimulatedScene, seed: int) -> None:
    """Noise, random lines and bursts: every update returns an estimate (valid or not), nothing raises."""
    rng = np.random.default_rng(seed)
    n = 60_000
    t = np.sort(rng.integers(0, 600_000, n))
    x, y = rng.integers(0, 346, n), rng.integers(0, 260, n)
    # Random line segments through the image, the kind of thing the detector looks for.
    line = rng.random(n) < 0.5
    s = rng.random(n)
    x0, x1 = rng.integers(0, 346, 2)
    x[line] = (x0 + s[line] * (x1 - x0)).astype(int)
    y[line] = (259 * s[line]).astype(int)
    events = make_events(t, x, y, rng.integers(0, 2, n))
    estimator = CableEstimator(indoor_scene.config)
    for t_now, batch in iter_updates(events, estimator.update_period_us):
        est = estimator.update(batch, t_now, AttitudeTrack.level())
        assert est.valid == bool(np.isfinite(est.phi_L))


def test_unix_epoch_timestamps_give_the_same_estimates(indoor_scene: SimulatedScene) -> None:
    """DV recordings stamp events in microseconds since 1970 (about 1.7e15): no precision may be lost."""
    events = indoor_scene.events[:300_000]
    shifted = events.copy()
    shifted["t"] += 1_700_000_000_000_000  # a multiple of the update period, so the grids line up
    a = estimate_recording(events, indoor_scene.config)
    b = estimate_recording(shifted, indoor_scene.config)
    np.testing.assert_array_equal(a.detected, b.detected)
    both = a.valid & b.valid
    assert both.sum() > 100
    np.testing.assert_allclose(a.phi_L[both], b.phi_L[both], atol=1e-5)
    np.testing.assert_allclose(a.theta_L[both], b.theta_L[both], atol=1e-5)


def _swung_cable_events(t0_us: int, t1_us: int, end: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """_cable_events for a cable swung sideways: the image line from the attachment point (173, -245
    px for the default mount) through `end`, from there to the bottom border."""
    rows = np.arange(end[1], 260)
    n = rows.size * 4 * (t1_us - t0_us) // 1000
    t = np.sort(rng.integers(t0_us + 1, t1_us + 1, n))
    jitter = rng.integers(-1, 2, n)  # drawn in _cable_events' order: its tests see the same events
    v = rng.choice(rows, n)
    u = np.rint(end[0] + (v - end[1]) * (end[0] - 173) / (end[1] + 245)).astype(np.int64)
    return make_events(t, u + jitter, v, rng.integers(0, 2, n))


def _cable_events(t0_us: int, t1_us: int, v_end: int, rng: np.random.Generator) -> np.ndarray:
    """Events of a thin cable on the image line through the attachment point (u = 173 for the default
    mount), from the bottom border up to v_end, both polarities in every 3-px voxel row: 4 per row and ms."""
    return _swung_cable_events(t0_us, t1_us, (173, v_end), rng)


def _bare(estimator: dict[str, object] | None = None) -> Config:
    """The defaults, with the [estimator] settings given, for the synthetic cables below: bare lines, with
    no load at their end to step back from (end_offset_m = 0)."""
    return Config.model_validate({"estimator": estimator or {}, "cable": {"end_offset_m": 0.0}})


def _updates(
    est: CableEstimator, ends: Sequence[int | None], rng: np.random.Generator, first: int = 0
) -> Iterator[tuple[int, CableEstimate]]:
    """One 5 ms update per entry of `ends` (the cable's visible end, v px, or None: no events), level,
    from update `first` on: each update's time and estimate, as it is made."""
    track, period = AttitudeTrack.level(), est.update_period_us
    for k, v_end in enumerate(ends, start=first):
        t_now = (k + 1) * period
        events = make_events([], [], [], []) if v_end is None else _cable_events(t_now - period, t_now, v_end, rng)
        yield t_now, est.update(events, t_now, track)


def _seen_v(est: CableEstimator) -> float:
    """The latest measured end's v (NaN before any)."""
    return est.last_measurement.v if est.last_measurement is not None else float("nan")


def _run(est: CableEstimator, ends: list[int | None], rng: np.random.Generator) -> list[float]:
    """_updates over `ends`: the measured end's v after each."""
    return _run_from(est, 0, ends, rng)


def _run_from(est: CableEstimator, first: int, ends: list[int | None], rng: np.random.Generator) -> list[float]:
    """_run from update `first` on (a run continued)."""
    return [_seen_v(est) for _ in _updates(est, ends, rng, first)]


def _last(updates: Iterator[tuple[int, CableEstimate]]) -> CableEstimate:
    """The estimate of the last of these updates."""
    return deque(updates, maxlen=1)[0][1]


def test_an_end_that_jumps_outwards_is_measured_but_not_held_against_the_walk_back() -> None:
    config = _rules(_bare())
    steady = [150] * 120  # longer than the Bezier's history: the track is established, holds may start
    # A load end gone quiet (the walk falls 30 px short, nothing beyond): once the 25 ms window holds
    # none of the old end's events (5 updates), the end is held where it was last seen.
    est = CableEstimator(config)
    seen = _run(est, steady + [180] * 8, np.random.default_rng(1))
    assert seen[119] == pytest.approx(150.0, abs=3.0)
    assert all(v == pytest.approx(150.0, abs=3.0) for v in seen[-3:])
    # Ground texture in line joins the walk for 5 ms, 40 px past the load: that end is measured while
    # its events are in the 25 ms window; when the walk comes back to the load it is not held out there.
    est = CableEstimator(config)
    seen = _run(est, steady + [110] + [150] * 10, np.random.default_rng(1))
    assert all(v == pytest.approx(110.0, abs=3.0) for v in seen[120:125])
    assert all(v == pytest.approx(150.0, abs=3.0) for v in seen[125:])


def test_after_a_loss_a_short_end_is_not_held_until_the_new_track_is_established() -> None:
    # The same quiet load end as above, but after the cable was lost for longer than reacquire_after
    # updates and found again: what a new track sees first may be ground, so it holds nothing yet.
    config = _bare()
    window_updates = round(config.estimator.window_ms / config.estimator.update_period_ms)
    lost = [None] * (window_updates + config.estimator.reacquire_after + 2)  # the window drains first
    est = CableEstimator(config)
    seen = _run(est, [150] * 120 + lost + [150] * 10 + [180] * 8, np.random.default_rng(2))
    assert all(v == pytest.approx(180.0, abs=3.0) for v in seen[-3:])


def test_an_end_falling_back_in_quick_steps_is_held_until_the_load_can_have_moved_there() -> None:
    # A load end gone quiet in two steps of 17 px, each one the moment the 25 ms window drains of the
    # longer walk: each step is within the hold's allowance, but both together are faster than the
    # load moves. Taken as the end last seen, the first step carried the hold's reference up the cable
    # and the second was not held either (the walk's end straight away).
    config = _rules(_bare())
    est = CableEstimator(config)
    seen = _run(est, [150] * 120 + [167] * 3 + [184] * 10, np.random.default_rng(3))
    steps = [round(v) for v in seen[120:]]
    first, second = steps.index(167) + 120, steps.index(184) + 120  # when each step is measured
    assert all(v == pytest.approx(150.0, abs=3.0) for v in seen[:first][-5:])
    # The second step is held where the load was seen, until what the load can have moved since
    # (Eq. 8's speed bound plus the short gap) reaches it: then the reference catches up.
    held = seen[first + 3 : second]
    assert len(held) >= 2 and all(v == pytest.approx(150.0, abs=3.0) for v in held)
    assert all(v == pytest.approx(184.0, abs=3.0) for v in seen[second:])


def test_a_quiet_load_end_is_held_once_the_track_has_lasted_a_share_of_the_bezier_history() -> None:
    # The quiet load end of the first test, on a track 50 detections old (the Bezier holds 100, the
    # hold starts at HOLD_AFTER_HISTORY_SHARE = 40 %): held. On one 30 detections old it may still be
    # on ground texture, and nothing is held yet.
    config = _rules(_bare())
    seen = _run(CableEstimator(config), [150] * 50 + [180] * 8, np.random.default_rng(1))
    assert all(v == pytest.approx(150.0, abs=3.0) for v in seen[-3:])
    seen = _run(CableEstimator(config), [150] * 30 + [180] * 8, np.random.default_rng(1))
    assert all(v == pytest.approx(180.0, abs=3.0) for v in seen[-3:])


def test_an_end_last_seen_off_the_line_does_not_hold_the_reference_back() -> None:
    # The end last seen (a take-over elsewhere, 90 px to the side) is no place along this line: an end
    # short of its projection is a different cable position, not a fall back, and becomes the reference.
    # On the line, the same shortfall (30 px in 5 ms) is a fall back.
    est = CableEstimator(_bare())
    line = CableLine(np.array([173.0, 260.0]), np.array([0.0, -1.0]))
    est.track.last_seen, est.track.last_seen_us = (173.0, 120.0), 1_000_000
    end_short = np.array([173.0, 150.0])
    assert est.track.moved_too_far(end_short, line, 1_005_000)
    est.track.last_seen = (263.0, 120.0)
    assert not est.track.moved_too_far(end_short, line, 1_005_000)


def test_once_the_track_has_lasted_the_pendulum_predicts_where_the_cable_is() -> None:
    """A still cable seen with its end at v = 150: after pendulum_after detections the prediction is the
    pendulum's, started from the smoother and seen through the camera, and it lies on the seen end."""
    rng = np.random.default_rng(5)
    est = CableEstimator(_bare())
    seen = _run(est, [150] * 80, rng)
    assert est.pendulum.started and est.last_prediction is not None and est.last_measurement is not None
    u, v = est.last_prediction
    assert abs(u - est.last_measurement.u) < 1.0 and abs(v - seen[-1]) < 1.5
    off = CableEstimator(_bare({"pendulum_after": 0}))
    _run(off, [150] * 80, rng)
    assert not off.pendulum.started


def _until_the_pendulum_starts(
    est: CableEstimator, ends: list[int], rng: np.random.Generator
) -> tuple[int, CableEstimate]:
    """Updates as in _run until the pendulum has started: the time and estimate of that update."""
    for t_now, estimate in _updates(est, ends, rng):
        if est.pendulum.started:
            return t_now, estimate
    raise AssertionError("the pendulum never started")


def _degrees_between(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(min(1.0, float(a @ b)))))


def test_a_young_track_that_jumped_starts_the_pendulum_at_rest() -> None:
    """A young track whose end jumped 30 px before the pendulum starts (a walk stopping on the cable's
    near part): the smoother reads a swing into the jump and fits its history badly (7 px RMS), and the
    pendulum does not take that rate. Its prediction 100 ms on has moved only as a pendulum released at
    rest does (g / l sin(out) t^2 / 2), not at the smoother's 370 px/s."""
    est = CableEstimator(_bare())
    t_now, estimate = _until_the_pendulum_starts(est, [150] * 25 + [180] * 40, np.random.default_rng(7))
    assert estimate.valid and est.last_fit is not None
    assert float(np.hypot(est.last_fit.u_dot, est.last_fit.v_dot)) > 200.0
    z_B = np.array([0.0, 0.0, 1.0])
    now, later = est.pendulum.direction_at(t_now, z_B), est.pendulum.direction_at(t_now + 100_000, z_B)
    assert now is not None and later is not None
    out = np.arccos(-now[2])
    fall_deg = np.degrees(0.5 * GRAVITY_M_S2 / est.pendulum.settings.length_m * np.sin(out) * 0.1**2)
    assert 2.0 < np.degrees(out) < 12.0
    assert _degrees_between(now, later) == pytest.approx(fall_deg, rel=0.15)


def test_a_smoothly_swinging_track_starts_the_pendulum_with_the_smoothers_rate() -> None:
    """The load end moving steadily, 1 px an update (200 px/s, the indoor rig's swing): the smoother fits
    its history to a fraction of a pixel, and the pendulum starts with its rate rather than at rest,
    which would leave it behind the swing (indoor seed 11: 1.13 deg of phi_L against 0.15)."""
    est = CableEstimator(_bare())
    t_now, _ = _until_the_pendulum_starts(est, [150 + k for k in range(65)], np.random.default_rng(7))
    assert est.last_fit is not None
    z_B = np.array([0.0, 0.0, 1.0])
    state = est.pendulum.state_at(t_now, z_B)
    assert state is not None
    smoother_uv = np.array([est.last_fit.u, est.last_fit.v])
    _, smoother_n_dot = est.geometry.cable_in_body_at(*smoother_uv, est.last_fit.u_dot, est.last_fit.v_dot)
    assert np.linalg.norm(smoother_n_dot) > np.radians(20.0)
    np.testing.assert_allclose(state[1], smoother_n_dot, atol=np.radians(0.5))


def test_the_pendulum_is_the_estimate_once_it_has_settled() -> None:
    """Until the pendulum has taken pendulum_estimate_after corrections since its start the estimate is
    the smoother's; from then on the pendulum's state at the update time, and the end pixel is where the
    camera sees that direction's load."""
    est = CableEstimator(_bare())
    settle = est.config.estimator.pendulum_estimate_after
    before = after = 0
    for t_now, estimate in _updates(est, [150 + k // 4 for k in range(150)], np.random.default_rng(3)):
        if not estimate.valid:
            continue
        state = est.pendulum.state_at(t_now, np.array([0.0, 0.0, 1.0]))
        if est.pendulum.corrections < settle:
            fit = est.last_fit
            assert fit is not None and (estimate.u_L, estimate.v_L) == (fit.u, fit.v)
            n, _ = est.geometry.cable_in_body_at(fit.u, fit.v, 0.0, 0.0)
            before += 1
        else:
            assert state is not None
            n = state[0]
            x_C = est.geometry.R_BC.T @ (est.geometry.length_m * n - est.geometry.p_B)
            u, v = est.geometry.camera.project(x_C)
            assert (estimate.u_L, estimate.v_L) == pytest.approx((float(u), float(v)), abs=1e-6)
            after += 1
        assert cable_vector(estimate.phi_L, estimate.theta_L) == pytest.approx(n, abs=1e-9)
    assert est.pendulum.started and before >= settle and after > 20


def test_a_track_re_acquired_within_the_coast_keeps_the_settled_pendulum_one_after_it_starts_afresh() -> None:
    coast_updates = 50  # pendulum_coast_ms = 250 by default
    settled = [150] * 160
    est = CableEstimator(_rules(_bare()))
    _run(est, settled + [None] * 20, np.random.default_rng(6))
    assert est.last_prediction is None  # re-acquiring: no gate...
    assert est.pendulum.started  # ...but nothing has been seen elsewhere: the old track's state is carried
    at_the_loss = est.pendulum.corrections
    _run_from(est, 180, [150] * 10, np.random.default_rng(7))
    assert est.last_prediction is not None  # tracking again (a new track, 100 ms after the loss)...
    assert est.pendulum.corrections > at_the_loss  # ...on the same pendulum, still the estimate
    late = CableEstimator(_rules(_bare()))
    _run(late, settled + [None] * (coast_updates + 10) + [150] * 10, np.random.default_rng(6))
    assert late.last_prediction is not None  # tracking again, 300 ms after the loss...
    assert not late.pendulum.started  # ...afresh: the smoother predicts until the new track has lasted


def test_a_still_cable_coasts_on_the_settled_pendulum_not_on_the_smoother() -> None:
    """No events for 200 ms (a cable hanging still): the smoother lapses after max_measurement_age_ms,
    the settled pendulum's estimate stays valid until pendulum_coast_ms after its last correction, and
    the direction it gives is where the cable was."""
    config = _bare({"max_measurement_age_ms": 60.0, "pendulum_coast_ms": 150.0})
    est = CableEstimator(config)
    rng, period = np.random.default_rng(8), est.update_period_us
    estimate = _last(_updates(est, [150] * 160, rng))
    assert estimate.valid and est.pendulum.corrections >= config.estimator.pendulum_estimate_after
    last_seen = cable_vector(estimate.phi_L, estimate.theta_L)
    valid_until = None
    for t_now, estimate in _updates(est, [None] * 40, rng, first=160):  # the window empties in 25 ms
        if estimate.valid:
            valid_until = t_now
            assert cable_vector(estimate.phi_L, estimate.theta_L) == pytest.approx(last_seen, abs=np.radians(0.5))
    corrected = est.pendulum.corrected_us
    assert valid_until is not None and corrected > 160 * period - 30_000
    assert corrected + 145_000 <= valid_until <= corrected + 150_000  # coasted 150 ms, far past the smoother's 60
    assert est.history.newest_us == corrected


HANGING_V = 148  # the end of a cable hanging straight below the default mount (0.03 deg off)


def _noise(t0_us: int, t1_us: int, rng: np.random.Generator, per_ms: int = 10) -> np.ndarray:
    """Sensor noise: single events anywhere on the sensor, per_ms of them a millisecond."""
    n = per_ms * (t1_us - t0_us) // 1000
    t = np.sort(rng.integers(t0_us + 1, t1_us + 1, n))
    return make_events(t, rng.integers(0, 346, n), rng.integers(0, 260, n), rng.integers(0, 2, n))


def test_a_quiet_cable_keeps_its_track_and_its_estimate() -> None:
    """The cable hangs still for a second: the camera streams only noise. Those updates are not misses:
    the gate stays where the cable is, the settled pendulum stays the estimate, valid throughout, and
    when the cable moves again the same track (the same pendulum) takes it. The cable hangs straight
    (a still cable held off the vertical would swing in the model, as it would in the air)."""
    config = _bare({"max_measurement_age_ms": 60.0})
    est = CableEstimator(config)
    track, period, rng = AttitudeTrack.level(), est.update_period_us, np.random.default_rng(9)
    estimate = _last(_updates(est, [HANGING_V] * 160, rng))
    settled = est.pendulum.corrections
    assert settled >= config.estimator.pendulum_estimate_after
    before, still = est.last_prediction, cable_vector(estimate.phi_L, estimate.theta_L)
    for k in range(160, 360):
        t_now = (k + 1) * period
        estimate = est.update(_noise(t_now - period, t_now, rng), t_now, track)
        assert estimate.valid, k
        assert est.last_prediction == pytest.approx(before, abs=1.0)
        assert cable_vector(estimate.phi_L, estimate.theta_L) == pytest.approx(still, abs=np.radians(0.2))
        if k == 170:  # the window (25 ms) has let the cable's last events go
            settled = est.pendulum.corrections
        if k > 170:
            assert not estimate.detected and est.pendulum.corrections == settled  # nothing seen or corrected
    for _, estimate in _updates(est, [HANGING_V] * 20, rng, first=360):
        assert estimate.valid and estimate.detected
    assert est.pendulum.corrections > settled  # the same track: no re-acquisition, no restart


def test_a_cable_gone_from_the_gate_is_not_quiet() -> None:
    """The settled track's band near where the cable is expected goes empty while two lines as large as
    each other show up 60 px to either side (beyond the gate; neither dominant, so neither takes over):
    that is no still cable. Those updates are misses and the track is re-acquired, not held at the
    empty gate with a valid estimate."""
    est = CableEstimator(_rules(_bare()))
    track, period, rng = AttitudeTrack.level(), est.update_period_us, np.random.default_rng(10)
    _run(est, [HANGING_V] * 160, rng)
    assert est.pendulum.corrections >= est.config.estimator.pendulum_estimate_after
    expected = est.last_prediction
    assert expected is not None
    re_acquiring = []
    for k in range(160, 200):
        t_now = (k + 1) * period
        events = np.sort(np.concatenate([_swung_cable_events(t_now - period, t_now, (233, 160), rng),
                                         _swung_cable_events(t_now - period, t_now, (113, 160), rng)]), order="t")
        est.update(events, t_now, track)
        if est.last_prediction is None:
            re_acquiring.append(k)
    # The window lets the old cable's events go in 5 updates, then reacquire_after misses.
    assert re_acquiring and re_acquiring[0] <= 160 + 5 + est.config.estimator.reacquire_after + 2


def test_before_the_smoother_is_valid_one_short_end_does_not_move_the_gate() -> None:
    """A young track (the smoother is valid only after 200 ms): the prediction is the median of the last
    ends seen, so the first update that sees the walk stop 30 px short leaves it at the load; the
    third in a row moves it there."""
    est = CableEstimator(_bare())
    ends, seen, predicted = [150] * 12 + [None] * 5 + [180] * 4, [], []
    for _, estimate in _updates(est, ends, np.random.default_rng(7)):
        assert not estimate.valid
        seen.append(_seen_v(est))
        predicted.append(est.last_prediction[1] if est.last_prediction is not None else float("nan"))
    first = ends.index(180)
    assert seen[first] == pytest.approx(180.0, abs=3.0)  # measured at once: the gate holds 40 px
    assert predicted[first + 1] == pytest.approx(150.0, abs=3.0)
    assert predicted[first + 3] == pytest.approx(180.0, abs=3.0)
    # With prediction_median_of = 1 the prediction followed the short end at once (181 px).
    assert est.track.median_end((0.0, 0.0), fresh=True) == (0.0, 0.0)  # a new track forgets the old ends
