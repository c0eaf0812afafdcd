"""The DAVIS 346 over pyusb: find, check, configure, start, read in a thread, stop.

Written from the protocol facts in ../shared/facts/davis346.md (libcaer's behaviour), not from its code.
Configuration is the FPGA's "SPI config" over vendor requests: 0xBF writes or reads one 32-bit big-endian
parameter (wValue = module, wIndex = parameter), 0xC2 writes several (6 bytes each). The start sequence is
libcaer's: everything off, clear the bulk endpoint's halt, bias generator on (200 ms to settle), USB and
timestamps and the multiplexer on (50 ms), then the DVS; a timestamp reset follows, as rpg_dvs_ros does.

pyusb has no asynchronous transfers, so libcaer's 8 x 8 KB transfers in flight are approximated: one thread
only reads (64 KB per request, the next asked for as soon as one returns, a few tens of microseconds later)
and hands the bytes to a second thread that decodes; the endpoint is never left idle for a decode.
"""

from __future__ import annotations

import contextlib
import queue
import struct
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from cableflight.errors import CableflightError
from cableflight.events.davis_words import DecoderState, ImuParser, decode_words
from cableflight.events.types import EventArray

if TYPE_CHECKING:
    from cableflight.config import DavisConfig

__all__ = ["DAVIS346_DEFAULT_BIASES", "DavisCamera", "DavisError", "DavisInfo", "biases_with_overrides",
           "camera_from_config", "find_davis"]

VENDOR_ID, PRODUCT_ID_FX3 = 0x152A, 0x841A
REQUIRED_FIRMWARE, REQUIRED_LOGIC, MIN_LOGIC_PATCH = 6, 18, 1
REQUEST_CONFIG, REQUEST_CONFIG_MULTIPLE = 0xBF, 0xC2
DATA_ENDPOINT = 0x82
TRANSFER_BYTES, TRANSFERS = 8192, 8
RAW_QUEUE_TRANSFERS = 512  # 32 MB of raw words between the reader and the decoder: a second at 12 Mev/s
READ_TIMEOUT_MS = 100  # short, so the thread notices a stop request within a tenth of a second
UDEV_RULE = 'SUBSYSTEM=="usb", ATTR{idVendor}=="152a", ATTR{idProduct}=="84[0-1]?", MODE="0666"'

MUX, DVS, APS, IMU, EXTINPUT, CHIP, SYSINFO, USB = 0, 1, 2, 3, 4, 5, 6, 9
MUX_RUN, MUX_TIMESTAMP_RUN, MUX_TIMESTAMP_RESET, MUX_RUN_CHIP = 0, 1, 2, 3
MUX_DROP_EXTINPUT, MUX_DROP_DVS_ON_STALL = 4, 5
DVS_SIZE_COLUMNS, DVS_SIZE_ROWS, DVS_ORIENTATION, DVS_RUN = 0, 1, 2, 3
DVS_WAIT_ON_STALL, DVS_EXTERNAL_AER = 4, 5
DVS_FILTER_BA_ENABLE, DVS_FILTER_BA_TIME, DVS_FILTER_REFRACTORY_ENABLE, DVS_FILTER_REFRACTORY_TIME = 30, 31, 32, 33
APS_RUN, IMU_RUN_ACCEL, IMU_RUN_GYRO, IMU_RUN_TEMP, EXTINPUT_RUN = 4, 2, 3, 4, 0
IMU_ORIENTATION = 1  # read-only: bit 2 flip x, bit 1 flip y, bit 0 flip z
USB_RUN, USB_EARLY_PACKET_DELAY = 0, 1
SYSINFO_LOGIC_VERSION, SYSINFO_USB_CLOCK, SYSINFO_CLOCK_DEVIATION, SYSINFO_LOGIC_PATCH = 0, 5, 6, 7


class DavisError(CableflightError):
    """The camera is missing, refused, or failed; the message says which and what to do."""


def coarse_fine(coarse: int, fine: int, p_type: bool = False, enabled: bool = True) -> int:
    """A coarse-fine bias: bit0 enabled, bit1 sex N, bit2 type normal, bit3 current level normal,
    bits 4-11 fine, bits 12-14 coarse (caerBiasCoarseFineGenerate)."""
    flags = (1 if enabled else 0) | (0 if p_type else 2) | 4 | 8
    return flags | (fine & 0xFF) << 4 | (coarse & 0x7) << 12


def vdac(voltage: int, current: int) -> int:
    """A voltage DAC bias: voltage bits 0-5, current bits 6-8."""
    return (voltage & 0x3F) | (current & 0x7) << 6


def _n(coarse: int, fine: int) -> int:
    return coarse_fine(coarse, fine)


def _p(coarse: int, fine: int) -> int:
    return coarse_fine(coarse, fine, p_type=True)


# libcaer's DAVIS346 defaults (chip module 5, parameter addresses per the facts file).
DAVIS346_DEFAULT_BIASES: dict[int, int] = {
    0: vdac(27, 6), 1: vdac(21, 6), 2: vdac(32, 7), 3: vdac(1, 7), 4: vdac(21, 7),
    8: _n(5, 164), 9: coarse_fine(7, 215, enabled=False), 10: _n(4, 39), 11: _n(5, 255), 12: _n(4, 1),
    13: _n(6, 144), 14: _p(2, 58), 15: _p(1, 16), 16: _p(4, 25), 17: _p(6, 20), 18: _n(6, 219), 19: _p(5, 20),
    20: _n(0, 1), 21: _p(6, 60), 22: _n(5, 49), 23: _n(6, 91), 24: _p(4, 80), 25: _p(7, 152), 26: _n(5, 255),
    27: _n(5, 255), 34: _n(5, 254),
}


# Names of the coarse-fine biases (chip module 5 addresses) a user may override by name in [davis.biases].
BIAS_ADDRESSES = {
    "LOCALBUFBN": 8, "PADFOLLBN": 9, "DIFFBN": 10, "ONBN": 11, "OFFBN": 12, "PIXINVBN": 13, "PRBP": 14,
    "PRSFBP": 15, "REFRBP": 16, "READOUTBUFBP": 17, "APSROSFBN": 18, "ADCCOMPBP": 19, "COLSELLOWBN": 20,
    "DACBUFBP": 21, "LCOLTIMEOUTBN": 22, "AEPDBN": 23, "AEPUXBP": 24, "AEPUYBP": 25, "IFREFRBN": 26,
    "IFTHRBN": 27, "BIASBUFFER": 34,
}
P_TYPE = frozenset({"PRBP", "PRSFBP", "REFRBP", "READOUTBUFBP", "ADCCOMPBP", "DACBUFBP", "AEPUXBP", "AEPUYBP"})


def biases_with_overrides(overrides: Mapping[str, tuple[int, int]]) -> dict[int, int]:
    """libcaer's defaults with named coarse-fine biases replaced: {"DIFFBN": (coarse, fine), ...}."""
    biases = dict(DAVIS346_DEFAULT_BIASES)
    for name, (coarse, fine) in overrides.items():
        biases[BIAS_ADDRESSES[name]] = coarse_fine(coarse, fine, p_type=name in P_TYPE)
    return biases


@dataclass(frozen=True, slots=True)
class DavisInfo:
    serial: str
    firmware: int
    logic_version: int
    logic_patch: int
    width: int
    height: int
    invert_xy: bool
    usb_clock_mhz: float
    imu_flip: tuple[bool, bool, bool] = (False, False, False)


def find_davis(serial: str | None = None, backend: Any = None) -> Any:
    """The pyusb device of a DAVIS 346 FX3 (the one with `serial` when several are plugged in)."""
    import usb.core
    import usb.util

    try:
        devices = list(usb.core.find(find_all=True, idVendor=VENDOR_ID, idProduct=PRODUCT_ID_FX3, backend=backend))
    except usb.core.NoBackendError:
        raise DavisError("no libusb backend for pyusb: install libusb-1.0 (apt install libusb-1.0-0)") from None
    if not devices:
        raise DavisError("no DAVIS 346 found (USB 152a:841a): is it plugged in? (lsusb)")
    if serial is None:
        if len(devices) > 1:
            raise DavisError(f"{len(devices)} DAVIS cameras plugged in: give the serial number to use")
        return devices[0]
    for dev in devices:
        try:
            if usb.util.get_string(dev, dev.iSerialNumber) == serial:
                return dev
        except (usb.core.USBError, ValueError) as exc:
            raise _permission_or(exc, "cannot read a DAVIS serial number") from None
    raise DavisError(f"no DAVIS 346 with serial {serial!r} among the {len(devices)} plugged in")


def _permission_or(exc: Exception, what: str) -> DavisError:
    if "Access denied" in str(exc) or getattr(exc, "errno", None) == 13:
        return DavisError(f"{what}: permission denied; install the udev rule: echo '{UDEV_RULE}' | "
                          "sudo tee /etc/udev/rules.d/65-inivation.rules && sudo udevadm control --reload")
    return DavisError(f"{what}: {exc}")


def camera_from_config(device: Any, config: DavisConfig) -> DavisCamera:
    """A camera with the [davis] section's filters and bias overrides."""
    return DavisCamera(device, biases_with_overrides({k: (b.coarse, b.fine) for k, b in config.biases.items()}),
                       background_filter_us=config.background_filter_us or None,
                       refractory_us=config.refractory_us or None)


@dataclass
class DavisCamera:
    """One opened camera. `open()`, `configure()`, `start(on_events)`, `stop()`; errors as DavisError."""

    device: Any
    biases: Mapping[int, int] = field(default_factory=lambda: dict(DAVIS346_DEFAULT_BIASES))
    background_filter_us: int | None = 2000  # libcaer's default: on, 8 x 250 us
    refractory_us: int | None = None
    sleep: Callable[[float], None] = time.sleep
    info: DavisInfo | None = None
    _thread: threading.Thread | None = None
    _stop: threading.Event = field(default_factory=threading.Event)
    error: Exception | None = None
    bytes_read: int = 0
    decoder: DecoderState | None = None
    imu: bool = False  # run the IMU (accelerometer, gyroscope, temperature) too
    transfers_dropped: int = 0
    _decoder_thread: threading.Thread | None = None
    _raw: queue.Queue[Any] = field(default_factory=queue.Queue)
    on_imu: Callable[[np.ndarray], None] | None = None  # IMU samples (IMU_DTYPE) as they arrive

    # ---- set-up -------------------------------------------------------------------------------------

    def open(self) -> DavisInfo:
        """Check firmware and logic, claim the interface, read the sensor's size and orientation."""
        import usb.core
        import usb.util

        dev = self.device
        firmware = dev.bcdDevice & 0xFF
        if firmware != REQUIRED_FIRMWARE:
            raise DavisError(f"DAVIS firmware {firmware}, need {REQUIRED_FIRMWARE}: update it with DV's flashy tool")
        try:
            if dev.get_active_configuration() is None:
                dev.set_configuration(1)
        except usb.core.USBError:
            dev.set_configuration(1)
        try:
            usb.util.claim_interface(dev, 0)
            serial = usb.util.get_string(dev, dev.iSerialNumber) or ""
        except (usb.core.USBError, ValueError) as exc:
            raise _permission_or(exc, "cannot open the DAVIS 346") from None
        logic, patch = self.read(SYSINFO, SYSINFO_LOGIC_VERSION), self.read(SYSINFO, SYSINFO_LOGIC_PATCH)
        if logic != REQUIRED_LOGIC or patch < MIN_LOGIC_PATCH:
            raise DavisError(f"DAVIS logic {logic}.{patch}, need {REQUIRED_LOGIC}.{MIN_LOGIC_PATCH} or later: "
                             "update the FPGA logic")
        width, height = self.read(DVS, DVS_SIZE_COLUMNS), self.read(DVS, DVS_SIZE_ROWS)
        invert = bool(self.read(DVS, DVS_ORIENTATION) & 0b100)
        usb_clock = self.read(SYSINFO, SYSINFO_USB_CLOCK) * self.read(SYSINFO, SYSINFO_CLOCK_DEVIATION) / 1000.0
        if invert:
            width, height = height, width
        orientation = self.read(IMU, IMU_ORIENTATION)
        flips = (bool(orientation & 0b100), bool(orientation & 0b010), bool(orientation & 0b001))
        self.info = DavisInfo(serial, firmware, logic, patch, width, height, invert, usb_clock, flips)
        return self.info

    def read(self, module: int, param: int) -> int:
        raw = self._control(0xC0, REQUEST_CONFIG, module, param, 4)
        return int(struct.unpack(">I", bytes(raw))[0])

    def write(self, module: int, param: int, value: int) -> None:
        self._control(0x40, REQUEST_CONFIG, module, param, struct.pack(">I", value & 0xFFFFFFFF))

    def write_many(self, writes: list[tuple[int, int, int]]) -> None:
        payload = b"".join(struct.pack(">BBI", m, p, v & 0xFFFFFFFF) for m, p, v in writes)
        self._control(0x40, REQUEST_CONFIG_MULTIPLE, len(writes), 0, payload)

    def _control(self, request_type: int, request: int, value: int, index: int, data: Any) -> Any:
        import usb.core

        try:
            return self.device.ctrl_transfer(request_type, request, value, index, data, timeout=1000)
        except usb.core.USBError as exc:
            raise DavisError(f"DAVIS control transfer {request:#x} ({value}.{index}) failed: {exc}") from None

    def configure(self) -> None:
        """Biases, the multiplexer's drop policy, the DVS filters and the USB packet delay."""
        self.write_many([(CHIP, address, value) for address, value in sorted(self.biases.items())])
        filters = [(MUX, MUX_DROP_EXTINPUT, 1), (MUX, MUX_DROP_DVS_ON_STALL, 1), (DVS, DVS_WAIT_ON_STALL, 0),
                   (DVS, DVS_EXTERNAL_AER, 0),
                   (DVS, DVS_FILTER_BA_ENABLE, int(self.background_filter_us is not None)),
                   (DVS, DVS_FILTER_BA_TIME, (self.background_filter_us or 2000) // 250),
                   (DVS, DVS_FILTER_REFRACTORY_ENABLE, int(self.refractory_us is not None)),
                   (DVS, DVS_FILTER_REFRACTORY_TIME, (self.refractory_us or 250) // 250)]
        clock = self.info.usb_clock_mhz if self.info is not None else 80.0
        # 8 host units of 125 us = 1 ms, sent in USB clock cycles.
        filters.append((USB, USB_EARLY_PACKET_DELAY, round(8 * 125 * clock)))
        self.write_many(filters)

    # ---- streaming ----------------------------------------------------------------------------------

    def _all_off(self) -> None:
        for module, param in ((DVS, DVS_RUN), (APS, APS_RUN), (IMU, IMU_RUN_ACCEL), (IMU, IMU_RUN_GYRO),
                              (IMU, IMU_RUN_TEMP), (EXTINPUT, EXTINPUT_RUN), (MUX, MUX_RUN),
                              (MUX, MUX_TIMESTAMP_RUN), (USB, USB_RUN), (MUX, MUX_RUN_CHIP)):
            self.write(module, param, 0)

    def start(self, on_events: Callable[[EventArray], None]) -> None:
        """libcaer's start sequence, a timestamp reset, then the reader thread."""
        if self.info is None:
            self.open()
        self._all_off()
        self.sleep(0.010)
        import usb.core

        try:
            self.device.clear_halt(DATA_ENDPOINT)
        except usb.core.USBError as exc:
            raise DavisError(f"DAVIS bulk endpoint: {exc}") from None
        self.write(MUX, MUX_RUN_CHIP, 1)
        self.sleep(0.200)  # the bias generator settles
        for module, param in ((USB, USB_RUN), (MUX, MUX_TIMESTAMP_RUN), (MUX, MUX_RUN)):
            self.write(module, param, 1)
        self.sleep(0.050)
        self.write(DVS, DVS_RUN, 1)
        if self.imu:
            for imu_param in (IMU_RUN_ACCEL, IMU_RUN_GYRO, IMU_RUN_TEMP):
                self.write(IMU, imu_param, 1)
        self.write_many([(MUX, MUX_TIMESTAMP_RESET, 1), (MUX, MUX_TIMESTAMP_RESET, 0)])
        self._stop.clear()
        self.error = None
        self._raw = queue.Queue(maxsize=RAW_QUEUE_TRANSFERS)
        self._thread = threading.Thread(target=self._read_loop, name="davis-reader", daemon=True)
        self._decoder_thread = threading.Thread(target=self._decode_loop, args=(on_events,), name="davis-decoder",
                                                daemon=True)
        self._thread.start()
        self._decoder_thread.start()

    def _read_loop(self) -> None:
        """Only read: the next read is asked for as soon as one returns, decoding happens elsewhere."""
        import usb.core

        raw = self._raw
        while not self._stop.is_set():
            try:
                data = self.device.read(DATA_ENDPOINT, TRANSFER_BYTES * TRANSFERS, timeout=READ_TIMEOUT_MS)
            except usb.core.USBTimeoutError:
                continue
            except usb.core.USBError as exc:  # unplugged, or the bus failed: the source decides
                self.error = DavisError(f"DAVIS read failed: {exc}")
                break
            self.bytes_read += len(data)
            try:
                raw.put_nowait(data)
            except queue.Full:  # the decoder fell behind by a whole queue: drop the oldest transfer
                with contextlib.suppress(queue.Empty):
                    raw.get_nowait()
                    self.transfers_dropped += 1
                raw.put_nowait(data)
        raw.put(None)  # tells the decoder there is no more

    def _decode_loop(self, on_events: Callable[[EventArray], None]) -> None:
        info = self.info if self.info is not None else DavisInfo("", 0, 0, 0, 346, 260, False, 80.0)
        state = DecoderState(info.width, info.height, info.invert_xy, imu=ImuParser(flip=info.imu_flip))
        self.decoder = state
        while (data := self._raw.get()) is not None:
            events = decode_words(memoryview(data), state)
            if len(events):
                on_events(events)
            if state.imu_samples:
                samples = state.take_imu()
                if self.on_imu is not None:
                    self.on_imu(samples)

    @property
    def streaming(self) -> bool:
        return self._decoder_thread is not None and self._decoder_thread.is_alive()

    def stop(self) -> None:
        """Stop the reader, then turn everything off (ignoring a device that is already gone)."""
        self._stop.set()
        for thread in (self._thread, self._decoder_thread):
            if thread is not None:
                thread.join(2.0)
        self._thread = self._decoder_thread = None
        if self.error is None:
            with contextlib.suppress(DavisError):  # unplugged while stopping: nothing left to turn off
                self._all_off()

