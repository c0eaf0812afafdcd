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

__all__ = ["DecodeCounts", "DecoderState", "decode_words", "encode_events"]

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
    _count(state.counts, hi, val, reset, y_word, int(np.count_nonzero(~ok)))
    state.wrap_add = last_wrap_add
    state.current_t = int(value[last_set[-1]]) if last_set[-1] >= 0 else state.current_t
    state.last_y = int(val[last_y_at[-1]]) if last_y_at[-1] >= 0 else state.last_y
    out = np.empty(int(np.count_nonzero(ok)), dtype=EVENT_DTYPE)
    if len(out) == len(ok):
        out["t"], out["x"], out["y"], out["p"] = ts, xs, ys, ps
    else:
        out["t"], out["x"], out["y"], out["p"] = ts[ok], xs[ok], ys[ok], ps[ok]
    return out


def _wrap_base(multiplier: npt.NDArray[np.int64], reset: npt.NDArray[np.bool_], idx: npt.NDArray[np.int32],
               before: int) -> npt.NDArray[np.int64]:
    """The wrap base at each word: wraps accumulate, a reset starts again from 0."""
    total = np.cumsum(multiplier)
    last_reset = np.maximum.accumulate(np.where(reset, idx, -1))
    since_reset = total - total[np.maximum(last_reset, 0)]
    return np.where(last_reset >= 0, since_reset * WRAP, before + total * WRAP)


def _count(counts: DecodeCounts, hi: npt.NDArray[np.integer], val: npt.NDArray[np.integer],
           reset: npt.NDArray[np.bool_], y_word: npt.NDArray[np.bool_], bad_x: int) -> None:
    special_vals = val[hi == 0]
    if len(special_vals):
        known = (special_vals >= 1) & (special_vals <= max(_KNOWN_SPECIALS))
        counts.resets += int(np.count_nonzero(reset))
        counts.specials += int(np.count_nonzero(known)) - int(np.count_nonzero(reset))
        counts.unknown += int(np.count_nonzero(~known))
    counts.skipped_aps_imu += int(np.count_nonzero((hi >= 4) & (hi <= 6)))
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
