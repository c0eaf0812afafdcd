"""Against a real ArduCopter SITL (../shared/sitl, V4.7.0-dev): the parameters preflight audits are there,
a vehicle set up to read the thrust field as thrust is refused, missions round-trip, and with a signing
key set it obeys only the daemon's signed frames."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import socket
import subprocess
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.cli import main
from cableflight.daemon.preflight import AUDITED_PARAMS
from cableflight.mavlink.ardupilot import CopterMode
from cableflight.mavlink.autopilot import Autopilot
from cableflight.mavlink.link import signing_timestamp
from cableflight.mission.files import read_mission
from cableflight.mission.preflight import PreflightSnapshot, check
from cableflight.sim.dry_run import stop_process

SITL_DIR = Path(__file__).resolve().parents[3] / "shared" / "sitl"
SITL = SITL_DIR / "arducopter"
pytestmark = pytest.mark.skipif(not SITL.is_file(), reason=f"no ArduCopter SITL binary at {SITL}")


def _free_instance() -> int:
    """A SITL instance number (-I N: TCP ports 5760 + 10 N and up) whose ports nobody holds."""
    for instance in range(7, 60):
        with contextlib.ExitStack() as stack:
            try:
                for offset in (0, 2, 3):
                    s = stack.enter_context(socket.socket())
                    s.bind(("127.0.0.1", 5760 + 10 * instance + offset))
            except OSError:
                continue
            return instance
    raise RuntimeError("no free SITL instance ports")


@contextlib.contextmanager
def _arducopter(run_dir: Path) -> Iterator[int]:
    instance = _free_instance()
    command = [str(SITL), "--model", "quad", "--speedup", "5", "--defaults", str(SITL_DIR / "copter.parm"),
               f"-I{instance}", "--home", "37.4133,-121.9960,10,0", "-w"]
    proc = subprocess.Popen(command, cwd=run_dir, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield 5760 + 10 * instance
    finally:
        stop_process(proc, 10.0)


@contextlib.asynccontextmanager
async def _configured(port: int, timeout_s: float = 120.0) -> AsyncIterator[Autopilot]:
    """The autopilot, running, once it has answered the daemon's set-up; stopped after."""
    ap = Autopilot(f"tcp:127.0.0.1:{port}")
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(ap.run())
        try:
            async with asyncio.timeout(timeout_s):
                await ap.configured.wait()
                yield ap
        finally:
            task.cancel()


async def _booted(port: int) -> None:
    """Until the autopilot knows its home (a GPS fix: ArduPilot keeps home as the mission's item 0, and
    gives 0, 0 back before it has one)."""
    async with _configured(port) as ap:
        while ap.telemetry.home is None:
            await asyncio.sleep(0.2)


def _snapshot(params: dict[str, float], vehicle_type: int) -> PreflightSnapshot:
    """Everything but the vehicle's parameters and type as a ready flight has it."""
    return PreflightSnapshot(params=params, camera_event_age_s=0.01, estimator_running_for_s=5.0, ekf_position_ok=True,
                             battery_pct=100, references_m=np.zeros((0, 3)), references_in_fence=True,
                             vehicle_type=vehicle_type)


def test_real_arducopter_gives_every_audited_parameter_and_is_refused_in_thrust_mode(tmp_path: Path) -> None:
    async def body(port: int) -> tuple[PreflightSnapshot, PreflightSnapshot]:
        async with _configured(port, 90.0) as ap:
            params = {name: await ap.commander.get_param(name) for name in AUDITED_PARAMS}
            params["MAV_GCS_SYSID"] = await ap.commander.get_param("MAV_GCS_SYSID")  # 4.7's name for SYSID_MYGCS
            heartbeat = ap.link.autopilot_heartbeat
            assert heartbeat is not None
            before = _snapshot(params, int(heartbeat.type))
            await ap.commander.set_param("GUID_OPTIONS", 8, mav.MAV_PARAM_TYPE_INT32)
            after = _snapshot(params | {"GUID_OPTIONS": await ap.commander.get_param("GUID_OPTIONS")},
                              int(heartbeat.type))
        return before, after

    with _arducopter(tmp_path) as port:
        before, after = asyncio.run(body(port))
    assert before.vehicle_type == mav.MAV_TYPE_QUADROTOR
    assert before.params["ANGLE_MAX"] == 3000 and before.params["WPNAV_SPEED_UP"] > 0  # as copter.parm leaves them
    assert before.params["MAV_GCS_SYSID"] == 255
    report = check(before)
    assert report.passed, report.reason
    gcs_on_us = dataclasses.replace(before, params=before.params | {"FS_GCS_ENABLE": 1.0, "MAV_GCS_SYSID": 1.0})
    assert "MAV_GCS_SYSID is 1, the daemon's own system id" in check(gcs_on_us).reason
    refused = check(after)
    assert refused.problems == ["GUID_OPTIONS is 8: bit 3 reads the thrust field as thrust, but the daemon commands "
                                "a climb rate; set GUID_OPTIONS = 0"]


def test_real_arducopter_stores_every_item_a_ground_station_writes(tmp_path: Path) -> None:
    """DO_ items, a condition, unset params: ArduPilot takes them all (it flies them in AUTO) and gives them
    back; the daemon's upload sends them unchanged."""
    survey = Path(__file__).resolve().parents[1] / "data" / "survey-camera.plan"
    sent = read_mission(survey)
    with _arducopter(tmp_path) as port:
        url = f"tcp:127.0.0.1:{port}"
        asyncio.run(_booted(port))
        assert main(["mission", "upload", str(survey), "--connect", url, "--timeout", "60"]) == 0
        assert main(["mission", "download", str(tmp_path / "back.plan"), "--connect", url, "--timeout", "60"]) == 0
    back = read_mission(tmp_path / "back.plan")
    assert [(i.seq, i.command) for i in back.items] == [(i.seq, i.command) for i in sent.items]
    for got, want in zip(back.items, sent.items, strict=True):
        # ArduPilot keeps each command's own fields (a DO_SET_SERVO's channel and PWM, a DO_DIGICAM_CONTROL's
        # shutter in param5, a waypoint's place to its 1e-7 degrees; DO_ items come back in frame 0).
        assert abs(got.x - want.x) < 1e-6 and abs(got.y - want.y) < 1e-6, (got, want)
    assert back.items[3].x == 1.0  # DO_DIGICAM_CONTROL's param5: shoot
    servo = back.items[5]
    assert (servo.param1, servo.param2) == (9.0, 1900.0)
    assert back.items[2].z == pytest.approx(8.0)


def test_real_arducopter_with_a_signing_key_obeys_the_daemons_signed_frames_only(tmp_path: Path) -> None:
    """SETUP_SIGNING over SERIAL0 (ArduPilot takes it unsigned there, its USB port); then on SERIAL1 a
    stranger's unsigned SET_MODE and COMMAND_LONG, obeyed before, are dropped, and the daemon's Autopilot,
    signing with the key, is configured and its mode change obeyed."""
    key = bytes(range(101, 133))

    async def stranger_on(port: int, mode: CopterMode) -> tuple[list[int], int]:
        """The commands the vehicle acknowledged to an unsigned stranger asking for `mode` and a message,
        and the mode its last heartbeat gave."""
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        codec, reading = mav.MAVLink(None, srcSystem=255, srcComponent=190), mav.MAVLink(None)
        reading.robust_parsing = True
        writer.write(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode)).pack(codec))
        request = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                                   mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        writer.write(request.pack(codec))
        acks: list[int] = []
        heartbeats: list[int] = []
        while len(heartbeats) < 4:  # ArduPilot's 1 Hz: long after both frames were read and judged
            data = await reader.read(65536)
            assert data, "SITL closed SERIAL1"
            for m in reading.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_ACK":
                    acks.append(m.command)
                elif m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                    heartbeats.append(m.custom_mode)
        writer.close()
        return acks, heartbeats[-1]

    async def body(port: int) -> tuple[tuple[list[int], int], tuple[list[int], int]]:
        async with _configured(port) as ap:
            while ap.telemetry.home is None or not ap.telemetry.ekf_position_ok:
                await asyncio.sleep(0.2)
            before = await stranger_on(port + 2, CopterMode.ALT_HOLD)  # obeyed: the vehicle has no key
            ap.link.send(mav.MAVLink_setup_signing_message(1, 1, list(key), signing_timestamp()))
            await asyncio.sleep(0.5)
        after = await stranger_on(port + 2, CopterMode.LOITER)
        signed = Autopilot(f"tcp:127.0.0.1:{port + 2}", signing_key=key)
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(signed.run())
            async with asyncio.timeout(60.0):
                await signed.configured.wait()
                await signed.commander.set_mode("LOITER")
                while signed.telemetry.mode != CopterMode.LOITER:
                    await asyncio.sleep(0.1)
            task.cancel()
        return before, after

    with _arducopter(tmp_path) as port:
        (acked, mode), (acked_after, mode_after) = asyncio.run(body(port))
    assert mav.MAV_CMD_REQUEST_MESSAGE in acked and mode == CopterMode.ALT_HOLD
    assert acked_after == [] and mode_after == CopterMode.ALT_HOLD  # with the key set, neither was obeyed
