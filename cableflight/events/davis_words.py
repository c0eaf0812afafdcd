"""The DAVIS 346's 16-bit USB word stream, decoded and encoded with numpy (no per-word Python loop).

Word format (libcaer's davisCommonEventTranslator, see ../shared/facts/davis346.md section 1.5), little
endian: bit 15 set is a timestamp (wrap base + low 15 bits, us); otherwise code = bits 12-14, data =
bits 0-11: code 0 special (data 1 = timestamp reset), 1 Y address, 2/3 X address with polarity OFF/ON
(an event at the current time and the last Y), 4-6 APS and IMU data (skipped here and counted), 7 wrap
(base += 0x8000 x data). The sequential state (wrap base, current time, last Y, an odd trailing byte)
is carried from one USB transfer to the next in `DecoderState`, so words split across transfers decode
as if the stream were one buffer. Each quantity is a running "latest value set by a word of this kind",
computed with maximum.accumulate over word indices.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from cableflight.events.types import EVENT_DTYPE, EventArray

__all__ = ["IMU_DTYPE", "DecodeCounts", "DecoderState", "ImuParser", "decode_words", "encode_events", "encode_imu",
           "imu_in_si"]

WRAP = 0x8000
_KNOWN_SPECIALS = frozenset(range(1, 18))


@dataclass
class DecodeCounts:
    """What a decode saw besides events (accumulated over calls)."""

    skipped_aps_imu: int = 0  # APS samples, IMU bytes, misc words: not events
    specials: int = 0  # known special words other than resets
    unknown: int = 0  # special codes that mean nothing: counted, never fatal
    out_of_range: int = 0  # X or Y beyond the sensor
    resets: int = 0


IMU_DTYPE = np.dtype([("t", "<i8"), ("accel", "<i2", 3), ("temperature", "<i2"), ("gyro", "<i2", 3)])
_IMU_TEMP, _IMU_GYRO, _IMU_ACCEL = 1, 2, 4
ImuRecord = tuple[int, list[int], int, list[int]]  # t, accel xyz, temperature, gyro xyz (raw counts)


@dataclass
class ImuParser:
    """The IMU sample being assembled (it may straddle transfers), and the orientation flips.

    From jAER's DAVIS FX3 reader (same FPGA word stream as libcaer): special 5 starts a sample; a misc8
    word with code 3 says which parts follow (bit 2 accelerometer, bit 1 gyroscope, bit 0 temperature);
    misc8 code 0 words carry the data bytes, high byte first: accel x, y, z, temperature, gyro x, y, z
    (14 bytes); special 7 ends it, valid when all 14 were counted (absent parts are skipped in the count).
    The IMU orientation register (module 3, parameter 1: bit 2 flip x, bit 1 y, bit 0 z) negates axes.
    Values stay raw counts: their scale is the IMU's configured full range (see `imu_in_si`).
    """

    flip: tuple[bool, bool, bool] = (False, False, False)
    count: int = 14
    kind: int = 0
    high: int = 0
    values: list[int] = field(default_factory=lambda: [0] * 7)

    def word(self, special: int | None, misc8_code: int | None, byte: int, t_us: int) -> ImuRecord | None:
        """Feed one IMU-related word; a finished sample comes back as a tuple for IMU_DTYPE."""
        if special == 5:
            self.count, self.kind = 0, 0
            return None
        if special == 7:
            done = self.count == 14
            self.count = 14
            v = self.values
            return (t_us, v[0:3], v[3], v[4:7]) if done else None
        if misc8_code == 3:
            self.kind = (byte >> 5) & 7
            first = ((_IMU_ACCEL, 0), (_IMU_TEMP, 6), (_IMU_GYRO, 8))
            self.count = next((start for bit, start in first if self.kind & bit), 14)
            return None
        if misc8_code == 0 and self.count < 14:
            self._data_byte(byte)
        return None

    def _data_byte(self, byte: int) -> None:
        c = self.count
        if c % 2 == 0:
            self.high = byte
        else:
            value = int(np.int16(np.uint16((self.high << 8) | byte)))
            slot = c // 2  # 0-2 accel, 3 temperature, 4-6 gyro
            axis = slot if slot < 3 else slot - 4
            if slot != 3 and self.flip[axis]:
                value = -value
            self.values[slot] = value
            if c == 5 and not self.kind & _IMU_TEMP:
                self.count += 2 if self.kind & _IMU_GYRO else 8
            elif c == 7 and not self.kind & _IMU_GYRO:
                self.count += 6
        self.count += 1


@dataclass
class DecoderState:
    """The decoder's memory between transfers."""

    width: int = 346
    height: int = 260
    invert_xy: bool = False
    wrap_add: int = 0
    current_t: int = 0
    last_y: int = -1
    carry: bytes = b""
    counts: DecodeCounts = field(default_factory=DecodeCounts)
    imu: ImuParser = field(default_factory=ImuParser)
    imu_samples: list[ImuRecord] = field(default_factory=list)  # finished samples not yet taken (take_imu)

    def take_imu(self) -> np.ndarray:
        """The IMU samples decoded since the last call, as IMU_DTYPE."""
        out = np.array(self.imu_samples, dtype=IMU_DTYPE)
        self.imu_samples.clear()
        return out


def decode_words(buffer: bytes | bytearray | memoryview, state: DecoderState) -> EventArray:
    """The DVS events in one transfer's bytes (time-ordered), updating `state` for the next transfer."""
    data = state.carry + bytes(buffer) if state.carry else bytes(buffer)
    n = len(data) // 2
    state.carry = data[2 * n :]
    if n == 0:
        return np.empty(0, dtype=EVENT_DTYPE)
    w = np.frombuffer(data, dtype="<u2", count=n)
    hi = w >> 12  # 8-15: a timestamp; else the code
    val = w & 0x0FFF
    is_ts = hi >= 8
    reset = (hi == 0) & (val == 1)
    wrap = hi == 7
    idx = np.arange(n, dtype=np.int32)
    any_wrap, any_reset = bool(wrap.any()), bool(reset.any())
    if any_wrap or any_reset:
        wrap_add = _wrap_base(np.where(wrap, val, 0).astype(np.int64), reset, idx, state.wrap_add)
        setter = is_ts | wrap | reset
        value = np.where(is_ts, wrap_add + (w & 0x7FFF), np.where(reset, 0, wrap_add))
        last_wrap_add = int(wrap_add[-1])
    else:  # the common transfer: no wrap, no reset, one base for all
        setter = is_ts
        value = (w & 0x7FFF).astype(np.int64) + state.wrap_add
        last_wrap_add = state.wrap_add
    y_word = (hi == 1) & (val < state.height)  # an out-of-range Y is ignored: the previous Y stands
    x_word = (hi == 2) | (hi == 3)
    last_set = np.maximum.accumulate(np.where(setter, idx, -1))
    last_y_at = np.maximum.accumulate(np.where(y_word, idx, -1))
    at_x = np.flatnonzero(x_word)
    set_x, y_x = last_set[at_x], last_y_at[at_x]
    ts = np.where(set_x >= 0, value[np.maximum(set_x, 0)], state.current_t)
    ys = np.where(y_x >= 0, val[np.maximum(y_x, 0)].astype(np.int64), state.last_y)
    xs = val[at_x].astype(np.int64)
    ps = hi[at_x] & 1
    if state.invert_xy:
        xs, ys = ys, xs
    ok = (ys >= 0) & (ys < state.height) & (xs < state.width) & (xs >= 0)
    special = hi == 0
    misc8 = hi == 5
    _count(state.counts, hi, val, special, misc8, reset, y_word, int(np.count_nonzero(~ok)))
    # IMU samples come as specials 5 and 7 around misc8 words: most transfers have neither.
    if misc8.any() or (special.any() and bool(np.any(np.isin(val[special], (5, 7))))):
        _imu_words(state, hi, val, special, misc8, value, last_set)
    state.wrap_add = last_wrap_add
    state.current_t = int(value[last_set[-1]]) if last_set[-1] >= 0 else state.current_t
    state.last_y = int(val[last_y_at[-1]]) if last_y_at[-1] >= 0 else state.last_y
    out = np.empty(int(np.count_nonzero(ok)), dtype=EVENT_DTYPE)
    if len(out) == len(ok):
        out["t"], out["x"], out["y"], out["p"] = ts, xs, ys, ps
    else:
        out["t"], out["x"], out["y"], out["p"] = ts[ok], xs[ok], ys[ok], ps[ok]
    return out


def _imu_words(state: DecoderState, hi: np.ndarray, val: np.ndarray, special: np.ndarray, misc8: np.ndarray,
               value: np.ndarray, last_set: np.ndarray) -> None:
    """The few IMU words (specials 5 and 7, misc8 codes 0 and 3) through the sample parser, in order."""
    at = np.flatnonzero(special | misc8)
    data = val[at]
    keep = np.where(hi[at] == 0, (data == 5) | (data == 7), ((data >> 8) == 0) | ((data >> 8) == 3))
    at = at[keep]
    for i in at.tolist():  # a few per IMU sample (at most 1 kHz): not a per-event loop
        t = int(value[last_set[i]]) if last_set[i] >= 0 else state.current_t
        v = int(val[i])
        sample = state.imu.word(v if hi[i] == 0 else None, (v >> 8) if hi[i] == 5 else None, v & 0xFF, t)
        if sample is not None:
            state.imu_samples.append(sample)


def _wrap_base(multiplier: npt.NDArray[np.int64], reset: npt.NDArray[np.bool_], idx: npt.NDArray[np.int32],
               before: int) -> npt.NDArray[np.int64]:
    """The wrap base at each word: wraps accumulate, a reset starts again from 0."""
    total = np.cumsum(multiplier)
    last_reset = np.maximum.accumulate(np.where(reset, idx, -1))
    since_reset = total - total[np.maximum(last_reset, 0)]
    return np.where(last_reset >= 0, since_reset * WRAP, before + total * WRAP)


def _count(counts: DecodeCounts, hi: npt.NDArray[np.integer], val: npt.NDArray[np.integer],
           special: npt.NDArray[np.bool_], misc8: npt.NDArray[np.bool_], reset: npt.NDArray[np.bool_],
           y_word: npt.NDArray[np.bool_], bad_x: int) -> None:
    special_vals = val[special]
    if len(special_vals):
        known = (special_vals >= 1) & (special_vals <= max(_KNOWN_SPECIALS))
        counts.resets += int(np.count_nonzero(reset))
        counts.specials += int(np.count_nonzero(known)) - int(np.count_nonzero(reset))
        counts.unknown += int(np.count_nonzero(~known))
    counts.skipped_aps_imu += int(np.count_nonzero(misc8)) + int(np.count_nonzero((hi == 4) | (hi == 6)))
    counts.out_of_range += bad_x + int(np.count_nonzero(hi == 1)) - int(np.count_nonzero(y_word))


def encode_events(events: EventArray, start_with_reset: bool = True) -> bytes:
    """The word stream a DAVIS would send for these (time-ordered) events: for tests and the fake device.

    Per event, as needed: a wrap word (when t crosses a multiple of 0x8000), a timestamp word (when t
    changes), a Y word (when y changes), then the X word with the polarity.
    """
    t = events["t"].astype(np.int64)
    y = events["y"].astype(np.int64)
    n = len(events)
    prev_t = np.concatenate([[-1], t[:-1]])
    prev_hi = np.concatenate([[0], t[:-1] >> 15])
    need_wrap = (t >> 15) != prev_hi
    need_ts = t != prev_t
    need_y = np.concatenate([[True], y[1:] != y[:-1]])
    counts = need_wrap.astype(np.int64) + need_ts + need_y + 1
    ends = np.cumsum(counts)
    starts = ends - counts
    words = np.zeros(int(ends[-1]) if n else 0, dtype=np.uint16)
    pos = starts.copy()
    words[pos[need_wrap]] = (0x7000 | ((t >> 15) - prev_hi)[need_wrap]).astype(np.uint16)
    pos += need_wrap
    words[pos[need_ts]] = (0x8000 | (t & 0x7FFF)[need_ts]).astype(np.uint16)
    pos += need_ts
    words[pos[need_y]] = (0x1000 | y[need_y]).astype(np.uint16)
    pos += need_y
    words[pos] = ((0x2000 | (events["p"].astype(np.int64) << 12)) | events["x"].astype(np.int64)).astype(np.uint16)
    if (np.diff(t) < 0).any() or ((t >> 15) - prev_hi > 0x0FFF).any():
        raise ValueError("events must be time-ordered, with gaps below 0x0FFF wraps (134 s)")
    head = np.array([0x0001], dtype=np.uint16) if start_with_reset else np.empty(0, dtype=np.uint16)
    return np.concatenate([head, words]).astype("<u2").tobytes()


def encode_imu(samples: np.ndarray, t_us: int) -> bytes:
    """The words an IMU sample group makes (all three parts), at the current time t_us: for tests."""
    words: list[int] = []
    for sample in samples:
        words += [0x0005, 0x5000 | (3 << 8) | (0b111 << 5)]
        raw = [*sample["accel"].tolist(), int(sample["temperature"]), *sample["gyro"].tolist()]
        for value in raw:
            u = value & 0xFFFF
            words += [0x5000 | (u >> 8), 0x5000 | (u & 0xFF)]
        words.append(0x0007)
    return np.array(words, dtype="<u2").tobytes()


def imu_in_si(samples: np.ndarray, accel_range_g: float, gyro_range_deg_s: float) -> dict[str, np.ndarray]:
    """Accelerations (m/s^2) and rates (rad/s) from raw counts, for the full ranges the IMU is set to
    (counts span +-32768 over +-range). Temperature stays in counts: its scale depends on the IMU chip."""
    accel = samples["accel"].astype(float) / 32768.0 * accel_range_g * 9.80665
    gyro = np.radians(samples["gyro"].astype(float) / 32768.0 * gyro_range_deg_s)
    return {"t_us": samples["t"].copy(), "accel_m_s2": accel, "gyro_rad_s": gyro}
