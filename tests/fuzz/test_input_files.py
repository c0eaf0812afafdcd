"""Random and mutated input of every kind a user hands the daemon: DAVIS transfers, event files of every
format (truncated, wrong magic, huge counts, time going backwards), mission files and config files.
Each gives events, a mission or a config, or one clear one-line error naming the file; never a traceback,
never memory out of proportion to the input."""

from __future__ import annotations

import math
import os
import tempfile
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.config import load_config
from cableflight.errors import CableflightError
from cableflight.events.davis_words import DecoderState, decode_words, encode_events
from cableflight.events.formats import read_events, write_events
from cableflight.events.types import make_events
from cableflight.mission.files import read_flight_mission, read_mission, write_plan, write_waypoints
from cableflight.sim.dry_run import square_mission

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = int(os.environ.get("CABLEFLIGHT_FUZZ_EXAMPLES", "150"))  # more for a campaign (docs/reliability.md)
# The default run draws the same cases every time (a green main stays green); a campaign draws afresh.
CAMPAIGN = "CABLEFLIGHT_FUZZ_EXAMPLES" in os.environ
MAX_PEAK_BYTES = 64 << 20  # a file of a few kB may not make the reader hold more than this
WRITABLE = (".npz", ".h5", ".txt", ".aedat4", ".bag")
# Headers of the formats read but not written, to mutate what follows them.
MAGIC = {".aedat": b"#!AER-DAT3.1\r\n#!END-HEADER\r\n", ".dat": b"#!AER-DAT2.0\r\n"}


def _one_line_error_or(value: Callable[[], Any]) -> Any:
    """value(), or None when it raised the project's one-line error; anything else fails the test."""
    tracemalloc.start()
    try:
        return value()
    except CableflightError as exc:
        assert "\n" not in str(exc) and str(exc), repr(exc)
        return None
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert peak < MAX_PEAK_BYTES, f"{peak / 1e6:.0f} MB held"


def _valid_file(directory: Path, suffix: str, n: int) -> bytes:
    t = np.sort(np.random.default_rng(n).integers(0, 50_000, n))
    events = make_events(t, np.arange(n) % 346, np.arange(n) % 260, np.arange(n) % 2)
    path = directory / f"valid{suffix}"
    write_events(path, events, 346, 260)
    return path.read_bytes()


@st.composite
def mutated(draw: st.DrawFn, base: bytes) -> bytes:
    data = bytearray(base)
    for _ in range(draw(st.integers(0, 8))):
        op = draw(st.sampled_from(["flip", "cut", "insert", "big"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "flip" and data:
            data[at] ^= draw(st.integers(1, 255))
        elif op == "cut":
            del data[at:]
        elif op == "insert":
            data[at:at] = draw(st.binary(max_size=16))
        elif op == "big" and len(data) >= at + 4:  # a count or a size field made huge
            data[at:at + 4] = b"\xff\xff\xff\x7f"
    return bytes(data)


@settings(max_examples=EXAMPLES * 2, deadline=None, derandomize=not CAMPAIGN)
@given(st.lists(st.binary(max_size=300), min_size=1, max_size=5))
def test_davis_transfers_of_any_bytes_decode_to_events_on_the_sensor(transfers: list[bytes]) -> None:
    state = DecoderState()
    for data in transfers:
        events = decode_words(data, state)
        assert len(events) <= len(data) // 2 + 1
        assert np.all(events["x"] < 346) and np.all(events["y"] < 260) and np.all(np.diff(events["t"]) >= 0)


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not CAMPAIGN)
@given(st.integers(1, 40), st.data())
def test_a_mutated_davis_stream_never_raises(n: int, data: st.DataObject) -> None:
    t = np.arange(n, dtype=np.int64) * 37
    good = encode_events(make_events(t, np.arange(n) % 346, np.arange(n) % 260, np.arange(n) % 2))
    events = decode_words(data.draw(mutated(good)), DecoderState())
    assert np.all(events["x"] < 346) and np.all(events["y"] < 260)


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not CAMPAIGN)
@given(st.sampled_from(WRITABLE + tuple(MAGIC)), st.integers(0, 30), st.data())
def test_event_files_mutated_give_events_or_one_line(suffix: str, n: int, data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as work:
        base = MAGIC[suffix] + data.draw(st.binary(max_size=200)) if suffix in MAGIC else _valid_file(
            Path(work), suffix, n)
        path = Path(work) / f"fuzzed{suffix}"
        path.write_bytes(data.draw(mutated(base)))
        recording = _one_line_error_or(lambda: read_events(path))
        if recording is not None:
            ev = recording.events
            assert np.all(np.diff(ev["t"]) >= 0), "time going backwards must be refused or sorted out"


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not CAMPAIGN)
@given(st.sampled_from([".plan", ".waypoints"]), st.data())
def test_mission_files_mutated_give_a_mission_or_one_line(suffix: str, data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as work:
        path = Path(work) / f"m{suffix}"
        (write_plan if suffix == ".plan" else write_waypoints)(square_mission(), path)
        path.write_bytes(data.draw(mutated(path.read_bytes())))
        _one_line_error_or(lambda: read_mission(path))
        _one_line_error_or(lambda: read_flight_mission(path))


toml_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats() | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4), max_leaves=8)


def _toml(doc: dict[str, dict[str, Any]]) -> str:
    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ") + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v if x is not None) + "]"
        if isinstance(v, float) and math.isnan(v):
            return "nan"
        return "inf" if v == math.inf else "-inf" if v == -math.inf else str(v)
    lines = []
    for section, keys in doc.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {value(v)}" for k, v in keys.items() if v is not None]
    return "\n".join(lines) + "\n"


SHIPPED = (ROOT / "config.toml").read_text()
SECTIONS = ["camera", "mount", "cable", "estimator", "vehicle", "nmpc", "mavlink", "failsafe", "davis", "daemon"]
KEYS = sorted({line.split("=")[0].strip() for line in SHIPPED.splitlines() if "=" in line and not line.startswith("#")})


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not CAMPAIGN)
@given(st.dictionaries(st.sampled_from([*SECTIONS, "nosuch"]),
                       st.dictionaries(st.sampled_from([*KEYS, "nosuch_key"]), toml_values, max_size=4), max_size=4))
def test_config_files_of_any_values_give_a_config_or_one_line(doc: dict[str, dict[str, Any]]) -> None:
    with tempfile.TemporaryDirectory() as work:
        path = Path(work) / "c.toml"
        path.write_text(_toml(doc))
        _one_line_error_or(lambda: load_config(path))


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not CAMPAIGN)
@given(st.data())
def test_the_shipped_config_mutated_gives_a_config_or_one_line(data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as work:
        path = Path(work) / "c.toml"
        path.write_bytes(data.draw(mutated(SHIPPED.encode())))
        _one_line_error_or(lambda: load_config(path))
