"""A client nobody here wrote: MAVSDK's mission_raw uploads a .plan to the simulated vehicle and reads it back."""

from __future__ import annotations

from pathlib import Path

import pytest

from .conftest import Rig, run

mavsdk = pytest.importorskip("mavsdk")
PLAN = Path(__file__).resolve().parents[2] / "missions" / "square-5m.plan"


def test_mavsdk_mission_raw_round_trip() -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    async def body(r: Rig) -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"tcpout://127.0.0.1:{r.server.bound_port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            missions = MissionRawAsync(system)
            imported = await missions.import_qgroundcontrol_mission(str(PLAN))
            await missions.upload_mission(imported.mission_items)
            held = r.vehicle.missions[0]
            assert [(m.seq, m.command, m.x, m.y) for m in held] == [
                (i.seq, i.command, i.x, i.y) for i in imported.mission_items]
            back = await missions.download_mission()
            assert [(i.seq, i.command, i.frame, i.x, i.y, i.z) for i in back] == [
                (i.seq, i.command, i.frame, i.x, i.y, i.z) for i in imported.mission_items]

    run(body)
