"""The pendulum prediction: its model against the simulator's true pendulum, and its capped corrections."""

from __future__ import annotations

import math

import numpy as np

from cableflight.estimation.pendulum_track import PendulumSettings, PendulumTrack
from cableflight.sim.pendulum import PendulumState, step_pendulum

LENGTH_M = 3.88
UP = np.array([0.0, 0.0, 1.0])


def _settings(**overrides: float) -> PendulumSettings:
    values: dict[str, float] = dict(
        length_m=LENGTH_M, position_gain=0.05, rate_gain=0.002, innovation_cap_rad=math.radians(2.0),
        damping_per_s=0.0, period_s=0.005, lost_after=0,
    )
    values.update(overrides)
    return PendulumSettings(**values)  # type: ignore[arg-type]


def _at(deg_x: float, deg_y: float = 0.0) -> np.ndarray:
    """A unit cable vector swung deg_x towards +x and deg_y towards +y from straight down."""
    v = np.array([math.tan(math.radians(deg_x)), math.tan(math.radians(deg_y)), -1.0])
    return v / np.linalg.norm(v)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, float(a @ b))))


def _true_swing(n0: np.ndarray, seconds: float, pivot_accel: np.ndarray) -> np.ndarray:
    state = PendulumState(n0, np.zeros(3))
    steps = round(seconds / 0.001)
    for k in range(steps):
        state = step_pendulum(state, 0.001, LENGTH_M, lambda _t: pivot_accel, k * 0.001)
    return state.n


def test_hover_swing_follows_the_true_nonlinear_pendulum() -> None:
    """Level hover, released at 12 deg: after a second and after a half period it is where RK4 puts it."""
    track = PendulumTrack(_settings())
    n0 = _at(12.0, 5.0)
    track.start(0, n0, np.zeros(3))
    half_period = math.pi * math.sqrt(LENGTH_M / 9.80665)
    for seconds in (1.0, half_period):
        predicted = track.direction_at(round(seconds * 1e6), UP)
        assert predicted is not None
        assert _angle_deg(predicted, _true_swing(n0, seconds, np.zeros(3))) < 0.3
    # Half a period on, the swing is on the other side: x and y both changed sign.
    far_side = track.direction_at(round(half_period * 1e6), UP)
    assert far_side is not None and far_side[0] < -0.15 and far_side[1] < -0.05


def test_an_accelerating_vehicle_tilts_the_equilibrium_with_its_thrust_axis() -> None:
    """Accelerating at 2 m/s^2 along x, the thrust axis leans by atan(2 / g) and the cable hangs along it:
    started there at rest it stays; started straight down it swings towards -x, as the true pendulum does."""
    accel = np.array([2.0, 0.0, 0.0])
    thrust = accel + np.array([0.0, 0.0, 9.80665])
    z_B = thrust / np.linalg.norm(thrust)
    track = PendulumTrack(_settings())
    track.start(0, -z_B, np.zeros(3))
    held = track.direction_at(2_000_000, z_B)
    assert held is not None and _angle_deg(held, -z_B) < 1e-6
    track.start(0, _at(0.0), np.zeros(3))
    swung = track.direction_at(1_000_000, z_B)
    assert swung is not None and swung[0] < -0.1
    assert _angle_deg(swung, _true_swing(_at(0.0), 1.0, accel)) < 0.3


def test_a_jump_moves_the_prediction_by_at_most_the_gain_times_the_cap() -> None:
    track = PendulumTrack(_settings())
    down = _at(0.0)
    track.start(0, down, np.zeros(3))
    track.observe(5_000, _at(20.0), UP)  # 20 deg away: the cable cannot have moved so in 5 ms
    after = track.direction_at(5_000, UP)
    assert after is not None
    assert math.isclose(_angle_deg(after, down), 0.05 * 2.0, rel_tol=0.02)
    # A small innovation, inside the cap, is taken at the gain's share.
    track.start(0, down, np.zeros(3))
    track.observe(5_000, _at(1.0), UP)
    small = track.direction_at(5_000, UP)
    assert small is not None and math.isclose(_angle_deg(small, down), 0.05 * 1.0, rel_tol=0.02)


def test_corrections_pull_a_wrong_start_onto_the_measured_swing() -> None:
    """Started 3 deg and a rate off, fed the true swing's directions every 5 ms with 0.3 deg noise, the
    prediction converges onto it and then stays within a fraction of a degree."""
    rng = np.random.default_rng(3)
    state = PendulumState(_at(10.0), np.zeros(3))
    track = PendulumTrack(_settings())
    track.start(0, _at(13.0, 1.0), np.array([0.0, 0.02, 0.0]))
    errors = []
    for k in range(1, 801):
        for j in range(5):
            state = step_pendulum(state, 0.001, LENGTH_M, lambda _t: np.zeros(3), (5 * k + j) * 0.001)
        t_us = 5_000 * k
        predicted = track.direction_at(t_us, UP)
        assert predicted is not None
        errors.append(_angle_deg(predicted, state.n))
        noisy = state.n + rng.normal(0.0, math.radians(0.3), 3)
        track.observe(t_us, noisy / np.linalg.norm(noisy), UP)
    assert errors[0] > 2.5
    assert max(errors[-200:]) < 0.5


def test_stopped_track_predicts_nothing_and_observations_wait_for_a_start() -> None:
    track = PendulumTrack(_settings())
    track.observe(5_000, _at(5.0), UP)
    assert not track.started and track.direction_at(10_000, UP) is None
    track.start(0, _at(5.0), np.zeros(3))
    assert track.started
    track.stop()
    assert not track.started and track.direction_at(10_000, UP) is None


def test_a_pendulum_every_measurement_disagrees_with_has_lost_lock() -> None:
    """Capped for lost_after updates in a row, it stops; one measurement it agrees with resets the count."""
    track = PendulumTrack(_settings(lost_after=4))
    track.start(0, _at(0.0), np.zeros(3))
    for k in range(1, 4):
        track.observe(5_000 * k, _at(15.0), UP)
    assert track.started
    near = track.direction_at(20_000, UP)
    assert near is not None
    track.observe(20_000, near, UP)  # agrees: the count starts again
    for k in range(5, 8):
        track.observe(5_000 * k, _at(15.0), UP)
    assert track.started
    track.observe(40_000, _at(15.0), UP)
    assert not track.started


def test_carried_on_in_steps_the_swing_is_where_one_propagation_puts_it() -> None:
    """advance() (a quiet cable, no measurement) moves the state's time, not the last correction's, and
    carrying on in 5 ms steps lands where one propagation over the same time does."""
    stepped, whole = PendulumTrack(_settings()), PendulumTrack(_settings())
    n0 = _at(10.0, -4.0)
    for track in (stepped, whole):
        track.start(1_000, n0, np.zeros(3))
    for t_us in range(6_000, 801_000, 5_000):
        stepped.advance(t_us, UP)
    assert stepped.corrected_us == 1_000
    a, b = stepped.direction_at(900_000, UP), whole.direction_at(900_000, UP)
    assert a is not None and b is not None
    assert _angle_deg(a, b) < 0.01
    assert _angle_deg(a, _true_swing(n0, 0.899, np.zeros(3))) < 0.3
    stepped.advance(500_000, UP)  # back in time: nothing
    np.testing.assert_array_equal(stepped.direction_at(900_000, UP), a)  # type: ignore[arg-type]
