"""The DAVIS 346 driver against a fake device behind pyusb's backend interface (the real usb.core runs)."""

from __future__ import annotations

import contextlib
import time

import numpy as np
import pytest

from cableflight.events.davis import (
    CHIP,
    DAVIS346_DEFAULT_BIASES,
    DVS,
    DVS_RUN,
    MUX,
    MUX_RUN,
    MUX_RUN_CHIP,
    MUX_TIMESTAMP_RESET,
    MUX_TIMESTAMP_RUN,
    USB,
    USB_RUN,
    DavisCamera,
    DavisError,
    coarse_fine,
    find_davis,
)
from cableflight.events.davis_words import encode_events
from cableflight.events.types import EVENT_DTYPE
from tests.fakes.davis_usb import FakeDavis, FakeDavisBackend


def _camera(device: FakeDavis) -> DavisCamera:
    return DavisCamera(find_davis(backend=FakeDavisBackend(device)), sleep=lambda _s: None)


def test_finds_checks_and_reads_the_sensor() -> None:
    device = FakeDavis(serial="00000499")
    assert find_davis("00000499", backend=FakeDavisBackend(device)) is not None
    camera = _camera(device)  # held: pyusb releases the interface when its Device object goes away
    info = camera.open()
    assert (info.width, info.height, info.serial, info.logic_version) == (346, 260, "00000499", 18)
    assert device.claimed == {0} and device.configuration == 1


@pytest.mark.parametrize(
    ("device", "message"),
    [(FakeDavis(firmware=5), "firmware 5, need 6"), (FakeDavis(logic_version=17), "logic 17.1, need 18.1")],
)
def test_wrong_firmware_or_logic_is_one_clear_error(device: FakeDavis, message: str) -> None:
    with pytest.raises(DavisError, match=message):
        _camera(device).open()


def test_missing_device_and_wrong_serial() -> None:
    gone = FakeDavis()
    gone.unplug()
    with pytest.raises(DavisError, match=r"no DAVIS 346 found \(USB 152a:841a\)"):
        find_davis(backend=FakeDavisBackend(gone))
    with pytest.raises(DavisError, match="no DAVIS 346 with serial 'X'"):
        find_davis("X", backend=FakeDavisBackend(FakeDavis()))


def test_configuration_and_the_start_sequence_as_libcaer_sends_them() -> None:
    device = FakeDavis()
    camera = _camera(device)
    camera.open()
    camera.configure()
    camera.start(lambda _e: None)
    camera.stop()
    writes = device.writes()
    biases = {p: v for m, p, v in writes if m == CHIP}
    assert biases == DAVIS346_DEFAULT_BIASES
    assert biases[10] == coarse_fine(4, 39) == 0x427F  # DIFFBN: coarse 4, fine 39, n-type, enabled, normal
    order = [(m, p, v) for m, p, v in writes if (m, p) in
             {(MUX, MUX_RUN_CHIP), (USB, USB_RUN), (MUX, MUX_TIMESTAMP_RUN), (MUX, MUX_RUN), (DVS, DVS_RUN),
              (MUX, MUX_TIMESTAMP_RESET)} and v == 1]
    assert order[:6] == [(MUX, MUX_RUN_CHIP, 1), (USB, USB_RUN, 1), (MUX, MUX_TIMESTAMP_RUN, 1), (MUX, MUX_RUN, 1),
                         (DVS, DVS_RUN, 1), (MUX, MUX_TIMESTAMP_RESET, 1)]
    assert device.registers[(DVS, DVS_RUN)] == 0 and device.registers[(MUX, MUX_RUN_CHIP)] == 0  # stopped


def test_streams_events_through_split_transfers_and_garbage() -> None:
    rng = np.random.default_rng(5)
    events = np.zeros(20_000, dtype=EVENT_DTYPE)
    events["t"] = np.sort(rng.integers(0, 3_000_000, len(events)))
    events["x"], events["y"], events["p"] = rng.integers(0, 346, len(events)), rng.integers(0, 260, len(events)), \
        rng.integers(0, 2, len(events))
    raw = encode_events(events)
    device = FakeDavis()
    got: list[np.ndarray] = []
    camera = _camera(device)
    camera.start(got.append)
    pos = 0
    for size in rng.integers(1, 20_000, 10_000):  # odd sizes: words split across transfers
        device.feed(raw[pos : pos + int(size)])
        pos += int(size)
        if pos >= len(raw):
            break
    deadline = time.monotonic() + 10
    while sum(len(g) for g in got) < len(events) and time.monotonic() < deadline:
        time.sleep(0.01)
    camera.stop()
    np.testing.assert_array_equal(np.concatenate(got), events)


def test_unplugging_mid_stream_is_reported_and_keeps_what_arrived() -> None:
    device = FakeDavis()
    got: list[np.ndarray] = []
    camera = _camera(device)
    camera.start(got.append)
    events = np.zeros(100, dtype=EVENT_DTYPE)
    events["t"] = np.arange(100)
    device.feed(encode_events(events))
    deadline = time.monotonic() + 5
    while not got and time.monotonic() < deadline:
        time.sleep(0.01)
    device.unplug()
    while camera.streaming and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not camera.streaming and isinstance(camera.error, DavisError) and "read failed" in str(camera.error)
    assert sum(len(g) for g in got) == 100
    camera.stop()  # a gone device: stopping is quiet


def test_the_source_reconnects_after_an_unplug() -> None:
    import asyncio

    from cableflight.events.davis_source import DavisSource, SourceState

    device = FakeDavis()
    got: list[np.ndarray] = []

    def open_camera() -> DavisCamera:
        return _camera(device)

    async def body() -> None:
        source = DavisSource(open_camera, got.append, backoff_max_s=0.5)
        task = asyncio.create_task(source.run())
        one = np.zeros(50, dtype=EVENT_DTYPE)
        one["t"] = np.arange(50)
        while source.state is not SourceState.STREAMING:
            await asyncio.sleep(0.01)
        device.feed(encode_events(one))
        while source.events_delivered < 50:
            await asyncio.sleep(0.01)
        device.unplug()
        while source.state is not SourceState.RECONNECTING:
            await asyncio.sleep(0.01)
        assert source.last_error is not None  # "read failed", then "no DAVIS 346 found" while it is away
        await asyncio.sleep(1.2)  # a few failed attempts while it is gone
        device.unplugged = False  # plugged back in
        while source.state is not SourceState.STREAMING:
            await asyncio.sleep(0.01)
        device.feed(encode_events(one))
        while source.events_delivered < 100:
            await asyncio.sleep(0.01)
        assert source.reconnects == 1 and source.clock.ready
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        assert source.state is SourceState.STOPPED

    async def bounded() -> None:
        async with asyncio.timeout(20):
            await body()

    asyncio.run(bounded())


def test_imu_samples_reach_their_callback_with_the_orientation_applied() -> None:
    from cableflight.events.davis import IMU, IMU_RUN_ACCEL, IMU_RUN_GYRO, IMU_RUN_TEMP
    from cableflight.events.davis_words import IMU_DTYPE, encode_imu

    device = FakeDavis()
    device.registers[(IMU, 1)] = 0b100  # the IMU chip is mounted with x flipped
    got: list[np.ndarray] = []
    camera = _camera(device)
    camera.imu, camera.on_imu = True, got.append
    camera.start(lambda _e: None)
    sample = np.zeros(1, dtype=IMU_DTYPE)
    sample["accel"], sample["gyro"], sample["temperature"] = [[10, 20, 8192]], [[1, 2, 3]], 99
    device.feed(encode_events(np.zeros(1, dtype=EVENT_DTYPE)) + encode_imu(sample, 0))
    deadline = time.monotonic() + 5
    while not got and time.monotonic() < deadline:
        time.sleep(0.01)
    camera.stop()
    assert got and got[0]["accel"].tolist() == [[-10, 20, 8192]] and got[0]["gyro"].tolist() == [[-1, 2, 3]]
    runs = [(m, p, v) for m, p, v in device.writes() if m == IMU and v == 1]
    assert {p for _m, p, _v in runs} == {IMU_RUN_ACCEL, IMU_RUN_GYRO, IMU_RUN_TEMP}


def test_aps_words_and_garbage_on_the_wire_do_not_stop_the_stream() -> None:
    rng = np.random.default_rng(8)
    device = FakeDavis()
    got: list[np.ndarray] = []
    camera = _camera(device)
    camera.start(got.append)
    aps = np.array([0x4000 | 123, 0x4FFF, 0x6001], dtype="<u2").tobytes()  # APS samples and misc10: skipped
    device.feed(aps + rng.integers(0, 256, 4097, dtype=np.uint8).tobytes())  # garbage, an odd length too
    after = np.zeros(500, dtype=EVENT_DTYPE)
    after["t"] = 5_000_000 + np.arange(500) * 7
    after["x"], after["y"], after["p"] = np.arange(500) % 346, np.arange(500) % 260, np.arange(500) % 2
    device.feed(b"\x00" + encode_events(after))  # the odd byte realigns the words; the reset resynchronises
    deadline = time.monotonic() + 5
    while (not got or got[-1]["t"][-1] != after["t"][-1]) and time.monotonic() < deadline:
        time.sleep(0.01)
    camera.stop()
    delivered = np.concatenate(got)
    np.testing.assert_array_equal(delivered[-500:], after)
    assert camera.decoder is not None and camera.decoder.counts.skipped_aps_imu >= 3
