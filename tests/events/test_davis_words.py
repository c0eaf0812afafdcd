"""The DAVIS 346 word stream: the facts file's worked example, round trips through random transfer splits."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.events.davis_words import DecoderState, decode_words, encode_events
from cableflight.events.types import EVENT_DTYPE


def test_worked_example_from_the_facts() -> None:
    raw = bytes.fromhex("0100058010102030212001700380031159 31".replace(" ", ""))
    state = DecoderState()
    ev = decode_words(raw, state)
    assert [(int(e["t"]), int(e["x"]), int(e["y"]), int(e["p"])) for e in ev] == [
        (5, 32, 16, 1), (5, 33, 16, 0), (32771, 345, 259, 1)]
    assert state.counts.resets == 1


def _events(draw_t: list[int], xs: list[int], ys: list[int], ps: list[int]) -> np.ndarray:
    e = np.zeros(len(draw_t), dtype=EVENT_DTYPE)
    e["t"] = np.cumsum(draw_t)
    e["x"], e["y"], e["p"] = xs, ys, ps
    return e


event_lists = st.integers(1, 300).flatmap(lambda n: st.tuples(
    st.lists(st.sampled_from([0, 0, 1, 3, 700, 40_000, 200_000]), min_size=n, max_size=n),
    st.lists(st.integers(0, 345), min_size=n, max_size=n),
    st.lists(st.integers(0, 259), min_size=n, max_size=n),
    st.lists(st.integers(0, 1), min_size=n, max_size=n)))


@settings(max_examples=80, deadline=None)
@given(event_lists, st.lists(st.integers(1, 97), min_size=1, max_size=20))
def test_decode_of_encode_is_the_events_whatever_the_transfer_splits(ev: tuple[list[int], ...],
                                                                     cuts: list[int]) -> None:
    events = _events(*ev)
    raw = encode_events(events)
    state, got, pos, i = DecoderState(), [], 0, 0
    while pos < len(raw):  # transfers of odd sizes: words split across them
        size = cuts[i % len(cuts)]
        got.append(decode_words(raw[pos : pos + size], state))
        pos, i = pos + size, i + 1
    np.testing.assert_array_equal(np.concatenate(got), events)
    assert state.carry == b""


def test_aps_imu_and_unknown_words_are_skipped_and_counted() -> None:
    events = _events([5, 1], [10, 11], [20, 20], [1, 0])
    words = np.frombuffer(encode_events(events), dtype="<u2").tolist()
    # APS sample, IMU byte, misc10, a reserved special (0), an unknown special (200), an out-of-range Y
    noise = [0x4123, 0x5000, 0x6001, 0x0000, 0x00C8, 0x1000 | 300]
    stream = np.array(words[:3] + noise + words[3:], dtype="<u2").tobytes()
    state = DecoderState()
    np.testing.assert_array_equal(decode_words(stream, state), events)
    c = state.counts
    assert (c.skipped_aps_imu, c.unknown, c.out_of_range) == (3, 2, 1)


def test_garbage_never_crashes() -> None:
    rng = np.random.default_rng(3)
    state = DecoderState()
    for _ in range(50):
        ev = decode_words(rng.integers(0, 256, int(rng.integers(0, 5000)), dtype=np.uint8).tobytes(), state)
        assert np.all(ev["x"] < 346) and np.all(ev["y"] < 260)


def test_imu_samples_decode_into_their_own_stream_across_transfer_splits() -> None:
    from cableflight.events.davis_words import IMU_DTYPE, encode_imu, imu_in_si

    events = _events([5, 1, 2, 40_000, 3], [1, 2, 3, 4, 5], [6, 7, 8, 9, 10], [1, 0, 1, 0, 1])
    imu = np.zeros(2, dtype=IMU_DTYPE)
    imu["accel"] = [[100, -200, 8192], [-32768, 32767, 0]]
    imu["temperature"] = [1234, -5]
    imu["gyro"] = [[1, -1, 655], [0, 7, -7]]
    raw = encode_events(events)
    words = np.frombuffer(raw, dtype="<u2")
    # IMU groups after the 2nd and the 5th event's words (their time is that event's time)
    cut = len(words) // 2
    stream = raw[: 2 * cut] + encode_imu(imu[:1], 0) + raw[2 * cut :] + encode_imu(imu[1:], 0)
    state, got = DecoderState(), []
    for pos in range(0, len(stream), 7):  # odd splits through the IMU bytes too
        got.append(decode_words(stream[pos : pos + 7], state))
    np.testing.assert_array_equal(np.concatenate(got), events)
    samples = state.take_imu()
    assert len(samples) == 2 and len(state.take_imu()) == 0
    np.testing.assert_array_equal(samples["accel"], imu["accel"])
    np.testing.assert_array_equal(samples["gyro"], imu["gyro"])
    np.testing.assert_array_equal(samples["temperature"], imu["temperature"])
    assert samples["t"][1] == events["t"][-1]  # the end word's time: the last event's
    si = imu_in_si(samples, accel_range_g=4.0, gyro_range_deg_s=500.0)
    assert si["accel_m_s2"][0, 2] == np.float64(8192 / 32768 * 4 * 9.80665)


def test_imu_orientation_flips_and_an_incomplete_sample_is_dropped() -> None:
    from cableflight.events.davis_words import IMU_DTYPE, ImuParser, encode_imu

    imu = np.zeros(1, dtype=IMU_DTYPE)
    imu["accel"], imu["gyro"] = [[1, 2, 3]], [[4, 5, 6]]
    state = DecoderState(imu=ImuParser(flip=(True, False, True)))
    decode_words(encode_imu(imu, 0), state)
    s = state.take_imu()
    assert s["accel"].tolist() == [[-1, 2, -3]] and s["gyro"].tolist() == [[-4, 5, -6]]
    cut = encode_imu(imu, 0)
    decode_words(cut[:20] + cut[-2:], state)  # start, type, some bytes, end: not all 14
    assert len(state.take_imu()) == 0
