"""Random and mutated bytes on the MAVLink link: the reader, the telemetry and every listener the daemon
hangs on it (the estimator's attitude feed, the simulated camera) never raise; garbage is counted as bad
data, a frame with a good checksum but absurd values (NaN attitudes, unknown modes, huge counts) is taken
or ignored, never a traceback that would end the link's task."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.config import Config
from cableflight.daemon.cable_feed import CableFeed
from cableflight.estimation.worker import EstimatorWorker
from cableflight.flightlog import FlightLog
from cableflight.mavlink.autopilot import Autopilot
from cableflight.runtime.sources import EventIntake
from cableflight.sim.camera_source import SimCameraFeed

EXAMPLES = int(os.environ.get("CABLEFLIGHT_FUZZ_EXAMPLES", "300"))  # more for a campaign (docs/reliability.md)
# The default run draws the same cases every time (a green main stays green); a campaign draws afresh.
CAMPAIGN = "CABLEFLIGHT_FUZZ_EXAMPLES" in os.environ
# What an ArduCopter streams to the daemon and answers it with.
MESSAGES = [mav.MAVLink_heartbeat_message, mav.MAVLink_attitude_message, mav.MAVLink_local_position_ned_message,
            mav.MAVLink_global_position_int_message, mav.MAVLink_home_position_message,
            mav.MAVLink_extended_sys_state_message, mav.MAVLink_sys_status_message,
            mav.MAVLink_battery_status_message, mav.MAVLink_ekf_status_report_message,
            mav.MAVLink_named_value_float_message, mav.MAVLink_statustext_message, mav.MAVLink_command_ack_message,
            mav.MAVLink_param_value_message, mav.MAVLink_timesync_message, mav.MAVLink_system_time_message,
            mav.MAVLink_mission_count_message, mav.MAVLink_mission_item_int_message, mav.MAVLink_mission_ack_message,
            mav.MAVLink_mission_request_int_message, mav.MAVLink_autopilot_version_message]
_INT_RANGES = {"uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1), "uint16_t": (0, 2**16 - 1),
               "int16_t": (-(2**15), 2**15 - 1), "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
               "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1)}


def _field(kind: str, length: int) -> st.SearchStrategy[Any]:
    if kind == "char":
        return st.binary(max_size=length)
    if kind in ("float", "double"):
        one = st.floats(width=32 if kind == "float" else 64)  # NaN and infinities included
    else:
        lo, hi = _INT_RANGES[kind]
        one = st.integers(lo, hi)
    return st.lists(one, min_size=length, max_size=length) if length else one


@st.composite
def frames(draw: st.DrawFn) -> bytes:
    """One frame of a telemetry message with arbitrary field values, packed with a good checksum, from the
    autopilot (system 1, component 1)."""
    cls = draw(st.sampled_from(MESSAGES))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # in wire order, types are not
    by_name = {name: draw(_field(kind, lengths[name])) for name, kind in zip(cls.fieldnames, cls.fieldtypes,
                                                                              strict=True)}
    codec = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(cls(*[by_name[name] for name in cls.fieldnames]).pack(codec))


@st.composite
def streams(draw: st.DrawFn) -> bytes:
    """Good frames, flipped bytes, cut frames and noise, run together as a radio delivers them."""
    parts = []
    for good in draw(st.lists(frames(), min_size=1, max_size=6)):
        damage, part = draw(st.sampled_from(["none", "flip", "cut", "noise"])), good
        if damage == "flip" and good:
            at = draw(st.integers(0, len(good) - 1))
            part = good[:at] + bytes([good[at] ^ draw(st.integers(1, 255))]) + good[at + 1:]
        elif damage == "cut":
            part = good[:draw(st.integers(0, len(good)))]
        elif damage == "noise":
            part = draw(st.binary(max_size=64)) + good
        parts.append(part)
    return b"".join(parts)


@pytest.fixture(scope="module")
def listened(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Autopilot, mav.MAVLink]]:
    """An autopilot link with the daemon's listeners on it, and the reader's codec."""
    config = Config()
    config = config.model_copy(update={"daemon": config.daemon.model_copy(update={"source": "sim"})})
    ap = Autopilot("tcp:127.0.0.1:9")
    flightlog = FlightLog(tmp_path_factory.mktemp("fuzz") / "logs")
    worker = EstimatorWorker(config)
    intake = EventIntake(worker)
    camera = SimCameraFeed(config, intake, flightlog.write)
    cable = CableFeed(worker, intake, camera, flightlog, 20)
    ap.subscribe(cable.on_telemetry)
    camera.subscribe(ap)
    codec = mav.MAVLink(None)
    codec.robust_parsing = True
    yield ap, codec
    camera.close()
    worker.close()
    flightlog.close()


def _feed(ap: Autopilot, codec: mav.MAVLink, data: bytes) -> None:
    for msg in codec.parse_buffer(data) or []:
        ap.link._dispatch(msg)  # the reader's own step, minus the socket


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not CAMPAIGN,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=600))
def test_noise_is_counted_never_raised(listened: tuple[Autopilot, mav.MAVLink], data: bytes) -> None:
    ap, codec = listened
    _feed(ap, codec, data)


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not CAMPAIGN,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(streams())
def test_frames_with_any_values_and_any_damage_never_raise(listened: tuple[Autopilot, mav.MAVLink],
                                                           data: bytes) -> None:
    ap, codec = listened
    before = ap.link.stats["received"] + ap.link.stats["bad"]
    _feed(ap, codec, data)
    assert ap.link.stats["received"] + ap.link.stats["bad"] >= before
    tm = ap.telemetry
    assert isinstance(tm.battery_remaining_pct, int) and tm.position_m.shape == (3,)
    assert tm.home is None or all(isinstance(v, float) for v in tm.home)


def test_the_stream_goes_on_after_the_garbage(listened: tuple[Autopilot, mav.MAVLink]) -> None:
    """After all of the above, a good ATTITUDE still lands in the telemetry."""
    ap, codec = listened
    good = mav.MAVLink_attitude_message(123_000, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0).pack(
        mav.MAVLink(None, srcSystem=1, srcComponent=1))
    # A false start swallows what its length byte claims (up to a frame's 280 bytes, the next frames' heads
    # with it, as pymavlink parses: the fuzzing before may have left one half read); what follows is read.
    _feed(ap, codec, b"\xfd\x09garbage" + bytes(good) * 10)
    assert np.allclose(ap.telemetry.attitude_rad[:2], [0.1, 0.2], atol=1e-6)  # FRD in NED -> FLU in ENU
    assert math.isfinite(ap.telemetry.attitude_rad[2])


def test_a_nan_pose_is_not_taken_and_reaches_no_listener() -> None:
    ap = Autopilot("tcp:127.0.0.1:9")
    heard: list[str] = []
    ap.subscribe(lambda msg, tm: heard.append(msg.get_type()))
    codec, autopilot = mav.MAVLink(None), mav.MAVLink(None, srcSystem=1, srcComponent=1)
    good = mav.MAVLink_attitude_message(1000, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0).pack(autopilot)
    nan = mav.MAVLink_attitude_message(2000, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0).pack(autopilot)
    other = mav.MAVLink_attitude_message(3000, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav.MAVLink(None, srcSystem=7))
    _feed(ap, codec, bytes(good + nan + other))
    assert heard == ["ATTITUDE"] and ap.telemetry.rejected == 1  # the NaN one dropped, another system ignored
    assert ap.telemetry.attitude_rad[0] == pytest.approx(0.1) and ap.telemetry.autopilot_boot_s == 1.0
