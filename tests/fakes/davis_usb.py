"""A DAVIS 346 (FX3) behind pyusb's backend interface, so the real usb.core code path runs in tests.

It presents the device and configuration descriptors, answers the standard string requests (serial
number), implements the FPGA configuration vendor requests (0xBF single, 0xC2 multiple; big-endian
values) against a register file, records every control transfer, and serves bulk IN 0x82 from a byte
queue the test fills (with `encode_events` output, garbage, split words). Fault knobs: `unplug()` makes
every later call fail as libusb does when a device is gone; `firmware` and `logic_version` can be wrong.
"""

from __future__ import annotations

import array
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import usb.backend
import usb.core

VID, PID = 0x152A, 0x841A
LIBUSB_ERROR_NO_DEVICE, LIBUSB_ERROR_TIMEOUT = -4, -7


@dataclass
class _Descriptor:
    fields: dict[str, Any]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.fields[name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass
class FakeDavis:
    serial: str = "00000499"
    firmware: int = 6
    logic_version: int = 18
    logic_patch: int = 1
    registers: dict[tuple[int, int], int] = field(default_factory=dict)
    control_log: list[tuple[int, int, int, int, bytes]] = field(default_factory=list)
    bulk: deque[bytes] = field(default_factory=deque)
    unplugged: bool = False
    configuration: int = 0
    claimed: set[int] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        # SYSINFO (module 6): logic version, chip id DAVIS346B, master, clocks (MHz), clock deviation, patch
        sysinfo = {0: self.logic_version, 1: 5, 2: 1, 3: 104, 4: 64, 5: 80, 6: 1000, 7: self.logic_patch}
        for param, value in sysinfo.items():
            self.registers[(6, param)] = value
        self.registers[(1, 0)], self.registers[(1, 1)], self.registers[(1, 2)] = 346, 260, 0

    def unplug(self) -> None:
        self.unplugged = True

    def feed(self, data: bytes) -> None:
        with self.lock:
            self.bulk.append(data)

    def writes(self) -> list[tuple[int, int, int]]:
        """(module, param, value) of every register write, in order (single and multiple requests)."""
        return [w for rt, req, wvalue, windex, payload in self.control_log if rt == 0x40
                for w in _register_writes(req, wvalue, windex, payload)]


class FakeDavisBackend(usb.backend.IBackend):  # type: ignore[misc]
    """pyusb backend with one FakeDavis on bus 1, address 5."""

    def __init__(self, device: FakeDavis) -> None:
        super().__init__()
        self.device = device

    def _check(self) -> None:
        if self.device.unplugged:
            raise usb.core.USBError("No such device (it may have been disconnected)", LIBUSB_ERROR_NO_DEVICE,
                                    LIBUSB_ERROR_NO_DEVICE)

    def enumerate_devices(self) -> Any:
        if not self.device.unplugged:
            yield self.device

    def get_parent(self, dev: Any) -> None:
        return None

    def get_device_descriptor(self, dev: Any) -> _Descriptor:
        return _Descriptor({
            "bLength": 18, "bDescriptorType": 1, "bcdUSB": 0x0300, "bDeviceClass": 0xEF, "bDeviceSubClass": 2,
            "bDeviceProtocol": 1, "bMaxPacketSize0": 9, "idVendor": VID, "idProduct": PID,
            "bcdDevice": 0x0100 | self.device.firmware, "iManufacturer": 1, "iProduct": 2, "iSerialNumber": 3,
            "bNumConfigurations": 1, "address": 5, "bus": 1, "port_number": 2, "port_numbers": (2,), "speed": 4})

    def get_configuration_descriptor(self, dev: Any, config: int) -> _Descriptor:
        return _Descriptor({"bLength": 9, "bDescriptorType": 2, "wTotalLength": 32, "bNumInterfaces": 1,
                            "bConfigurationValue": 1, "iConfiguration": 0, "bmAttributes": 0x80, "bMaxPower": 112,
                            "extra_descriptors": []})

    def get_interface_descriptor(self, dev: Any, intf: int, alt: int, config: int) -> _Descriptor:
        return _Descriptor({"bLength": 9, "bDescriptorType": 4, "bInterfaceNumber": 0, "bAlternateSetting": 0,
                            "bNumEndpoints": 2, "bInterfaceClass": 0xFF, "bInterfaceSubClass": 0,
                            "bInterfaceProtocol": 0, "iInterface": 0, "extra_descriptors": []})

    def get_endpoint_descriptor(self, dev: Any, ep: int, intf: int, alt: int, config: int) -> _Descriptor:
        address, attributes, size = ((0x81, 3, 64), (0x82, 2, 1024))[ep]
        return _Descriptor({"bLength": 7, "bDescriptorType": 5, "bEndpointAddress": address,
                            "bmAttributes": attributes, "wMaxPacketSize": size, "bInterval": 0, "bRefresh": 0,
                            "bSynchAddress": 0, "extra_descriptors": []})

    def open_device(self, dev: Any) -> FakeDavis:
        self._check()
        return self.device

    def close_device(self, dev_handle: Any) -> None:
        return None

    def set_configuration(self, dev_handle: Any, config_value: int) -> None:
        self._check()
        self.device.configuration = config_value

    def get_configuration(self, dev_handle: Any) -> int:
        self._check()
        return self.device.configuration

    def claim_interface(self, dev_handle: Any, intf: int) -> None:
        self._check()
        self.device.claimed.add(intf)

    def release_interface(self, dev_handle: Any, intf: int) -> None:
        self.device.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle: Any, intf: int) -> bool:
        return False

    def clear_halt(self, dev_handle: Any, ep: int) -> None:
        self._check()

    def ctrl_transfer(self, dev_handle: Any, bmRequestType: int, bRequest: int, wValue: int, wIndex: int,
                      data: Any, timeout: int) -> int:
        self._check()
        d = self.device
        if bmRequestType == 0x80 and bRequest == 6:  # GET_DESCRIPTOR (string)
            return self._string(wValue & 0xFF, data)
        if bmRequestType == 0x40:  # vendor OUT
            payload = bytes(data)
            d.control_log.append((bmRequestType, bRequest, wValue, wIndex, payload))
            for module, param, value in _register_writes(bRequest, wValue, wIndex, payload):
                d.registers[(module, param)] = value
            return len(payload)
        if bmRequestType == 0xC0 and bRequest == 0xBF:  # vendor IN: read a register
            d.control_log.append((bmRequestType, bRequest, wValue, wIndex, b""))
            value = struct.pack(">I", d.registers.get((wValue, wIndex), 0))
            data[: len(value)] = array.array("B", value)
            return 4
        raise usb.core.USBError("Pipe error", -9, -9)

    def _string(self, index: int, buf: Any) -> int:
        if index == 0:
            raw = bytes([4, 3, 0x09, 0x04])
        else:
            text = {1: "iniVation", 2: "DAVIS FX3", 3: self.device.serial}.get(index, "")
            encoded = text.encode("utf-16-le")
            raw = bytes([2 + len(encoded), 3]) + encoded
        n = min(len(buf), len(raw))
        buf[:n] = array.array("B", raw[:n])
        return n

    def bulk_read(self, dev_handle: Any, ep: int, intf: int, buff: Any, timeout: int) -> int:
        self._check()
        deadline = time.monotonic() + (timeout or 1000) / 1000.0
        while True:
            with self.device.lock:
                if self.device.bulk:
                    chunk = self.device.bulk.popleft()
                    if len(chunk) > len(buff):
                        self.device.bulk.appendleft(chunk[len(buff):])
                        chunk = chunk[: len(buff)]
                    buff[: len(chunk)] = array.array("B", chunk)
                    return len(chunk)
            self._check()
            if time.monotonic() > deadline:
                raise usb.core.USBTimeoutError("Operation timed out", LIBUSB_ERROR_TIMEOUT, LIBUSB_ERROR_TIMEOUT)
            time.sleep(0.0005)


def _register_writes(request: int, wvalue: int, windex: int, payload: bytes) -> list[tuple[int, int, int]]:
    """The (module, param, value) writes in one vendor request: 0xBF one, 0xC2 many (6 bytes each)."""
    if request == 0xBF and len(payload) == 4:
        return [(wvalue, windex, struct.unpack(">I", payload)[0])]
    if request == 0xC2:
        return [struct.unpack(">BBI", payload[6 * i : 6 * i + 6]) for i in range(wvalue)]
    return []
