"""MAVLink 2 signing as ArduPilot's GCS_Signing does it, on the project's simulated copter: with a key set,
frames without a good signature are dropped (the daemon's own are signed and obeyed), and SETUP_SIGNING
sets the key for every link."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.cli import main
from cableflight.mavlink.ardupilot import CopterMode
from cableflight.mavlink.link import signing_timestamp

from .conftest import Rig, rig

KEY = bytes(range(1, 33))
GUIDED, LOITER = 4, 5  # ArduCopter's custom mode numbers


@dataclass(eq=False)
class OtherGcs:
    """A second ground station on the vehicle's port, signing with its own key (or none)."""

    reader: asyncio.StreamReader
    writer: asyncio.StreamWriter
    codec: Any  # signs what it sends (with its key, if any)
    reading: Any  # reads the vehicle's frames without judging their signature
    got: list[Any] = field(default_factory=list)

    @classmethod
    async def connect(cls, port: int, key: bytes | None) -> OtherGcs:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        codec = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        if key is not None:
            codec.signing.secret_key, codec.signing.sign_outgoing, codec.signing.link_id = key, True, 7
            codec.signing.timestamp = signing_timestamp()
        reading = mav.MAVLink(None)
        reading.robust_parsing = True
        return cls(reader, writer, codec, reading)

    def send(self, msg: Any) -> None:
        self.writer.write(msg.pack(self.codec))

    async def heartbeats(self, count: int) -> None:
        """Read until `count` more HEARTBEATs have come from the vehicle (its 1 Hz of sim time)."""
        seen = 0
        while seen < count:
            data = await self.reader.read(65536)
            assert data, "the vehicle closed the connection"
            for msg in self.reading.parse_buffer(data) or []:
                self.got.append(msg)
                seen += msg.get_type() == "HEARTBEAT"

    def acks(self) -> list[Any]:
        return [m for m in self.got if m.get_type() == "COMMAND_ACK"]

    def close(self) -> None:
        self.writer.close()


def _commands(gcs: OtherGcs) -> None:
    """What a stranger's ground station would send: LOITER, and arm."""
    gcs.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER))
    gcs.send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))


async def _bounded(body: Any) -> None:
    async with asyncio.timeout(90.0):
        await body()


def test_a_signed_vehicle_drops_a_strangers_commands_and_obeys_the_daemons() -> None:
    async def body() -> None:
        async with rig(signing_key=KEY) as r:
            await _position_known(r)
            await r.autopilot.commander.set_mode("GUIDED")  # signed by the daemon: acknowledged
            assert r.vehicle.mode == CopterMode.GUIDED
            assert r.server.rejected_unsigned == 0
            for key in (None, bytes(32)):  # unsigned, and signed with the wrong key
                before = r.server.rejected_unsigned
                stranger = await OtherGcs.connect(r.server.bound_port, key)
                _commands(stranger)
                await stranger.heartbeats(3)  # the vehicle has long since read and judged both frames
                stranger.close()
                assert stranger.acks() == [] and r.vehicle.mode == CopterMode.GUIDED and not r.vehicle.armed
                assert r.server.rejected_unsigned - before == 2
            await _still_obeys(r)

    asyncio.run(_bounded(body))


async def _position_known(r: Rig) -> None:
    """GUIDED and LOITER need a position estimate (the simulated EKF has one after 0.5 s)."""
    await r.until(lambda: r.autopilot.telemetry.ekf_position_ok, 10.0, "a position estimate")


async def _still_obeys(r: Rig) -> None:
    await r.autopilot.commander.set_mode("LOITER")
    assert r.vehicle.mode == CopterMode.LOITER


def test_setup_signing_signs_every_link_from_then_on() -> None:
    """A ground station sets the key (SETUP_SIGNING, taken unsigned while the vehicle has none): from then on
    an unsigned frame is dropped and a frame signed with the key obeyed, on any link."""
    async def body() -> None:
        async with rig() as r:
            await _position_known(r)
            port = r.server.bound_port
            setter = await OtherGcs.connect(port, None)
            setter.send(mav.MAVLink_setup_signing_message(1, 1, list(KEY), 1))
            await setter.heartbeats(2)
            setter.close()
            assert r.server.signing_key == KEY
            stranger = await OtherGcs.connect(port, None)
            _commands(stranger)
            await stranger.heartbeats(3)
            stranger.close()
            assert stranger.acks() == [] and r.vehicle.mode != CopterMode.LOITER and not r.vehicle.armed
            owner = await OtherGcs.connect(port, KEY)
            owner.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED))
            await owner.heartbeats(2)
            owner.close()
            assert r.vehicle.mode == CopterMode.GUIDED
            assert [a.result for a in owner.acks() if a.command == mav.MAVLINK_MSG_ID_SET_MODE] == [
                mav.MAV_RESULT_ACCEPTED]

    asyncio.run(_bounded(body))


def test_a_bad_key_file_for_the_simulated_copter_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                             ) -> None:
    short = tmp_path / "short.key"
    short.write_bytes(b"0123")
    assert main(["sitl", "--signing-key-file", str(short), "--port", "0"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (f"cableflight: error: sitl --signing-key-file: {short}: need 32 raw bytes or 64 hex digits, "
                   "got 4 bytes")
