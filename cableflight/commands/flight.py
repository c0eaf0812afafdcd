"""The flight's commands: fly (the daemon), sim (the dry run), sitl, mission show / upload / download, ctl
and report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from cableflight.config import Config, load_config
from cableflight.errors import CableflightError

__all__ = ["EXIT_MISSION_FAILED", "ctl", "fly", "mission_download", "mission_show", "mission_upload", "report", "sim",
           "sitl"]

EXIT_MISSION_FAILED = 3  # the simulated mission did not complete (the report says why)


def sitl(args: argparse.Namespace) -> int:
    """cableflight sitl: the simulated ArduCopter on TCP, where SITL listens, until interrupted."""
    import asyncio

    from cableflight.mavlink.autopilot import read_signing_key
    from cableflight.sim.plant import Plant, PlantState, plant_params_from_config
    from cableflight.sim.sitl_server import SitlServer
    from cableflight.sim.vehicle import SimulatedCopter

    config = load_config(args.config) if args.config else Config()
    params = plant_params_from_config(config, (args.wind, 0.0, 0.0), args.gust, hover_learns_load=True)
    vehicle = SimulatedCopter(Plant(params, PlantState.at_rest([0.0, 0.0, 0.0]), seed=args.seed), args.home,
                              seed=args.seed)
    key = read_signing_key(args.signing_key_file, "sitl --signing-key-file")
    server = SitlServer(vehicle, args.host, args.port, args.speedup, signing_key=key)
    print(f"simulated ArduCopter on tcp:{args.host}:{args.port} (speedup {args.speedup:g}"
          f"{', signed' if key else ''}); Ctrl-C stops it",
          file=sys.stderr)
    try:
        asyncio.run(server.run())
    except OSError as exc:  # the port is taken (ArduPilot SITL itself?) or the address is not ours
        raise CableflightError(f"tcp:{args.host}:{args.port}: cannot listen: {exc.strerror or exc}") from None
    return 0


def mission_show(args: argparse.Namespace) -> int:
    """cableflight mission show: the items and what the daemon does with each, the NMPC's reference points
    and the fence of a mission file."""
    from cableflight.mission.files import read_mission
    from cableflight.mission.flyable import check_flyable, plan_items

    mission = read_mission(args.file)
    print(f"home: {mission.home[0]:.7f}, {mission.home[1]:.7f}, {mission.home[2]:.1f} m AMSL")
    print(f"{'seq':>4} {'command':<26}{'frame':>6}{'lat':>14}{'lon':>14}{'alt m':>8}  cableflight")
    for item, planned in zip(mission.items, plan_items(mission), strict=True):
        print(f"{item.seq:>4} {planned.command:<26}{item.frame:>6}{item.x:>14.7f}{item.y:>14.7f}{item.z:>8.1f}  "
              f"{planned.verdict}: {planned.why}")
    print("\nreference points (ENU from home, m):")
    for i, (e, n, u) in enumerate(mission.reference_points(), start=1):
        print(f"{i:>4} east {e:8.2f}  north {n:8.2f}  up {u:6.2f}")
    fence = mission.fence
    print(f"\ngeofence: {len(fence.polygons)} polygon(s), {len(fence.circles)} circle(s)")
    try:
        check_flyable(mission, str(args.file))
        print("\ncableflight fly can fly it")
    except CableflightError as exc:
        print(f"\ncableflight fly refuses it: {exc}")
    return 0


def mission_upload(args: argparse.Namespace) -> int:
    """cableflight mission upload FILE --connect URL."""
    from cableflight.mission.files import read_mission

    mission = read_mission(args.file)
    count = _with_autopilot(args.connect, args.timeout, lambda link: _upload(link, mission))
    print(f"uploaded {count} items (home + {count - 1}) to {args.connect}")
    return 0


def mission_download(args: argparse.Namespace) -> int:
    """cableflight mission download OUT --connect URL (.plan or .waypoints by the file name)."""
    from cableflight.mission.files import write_plan, write_waypoints
    from cableflight.mission.plan import Mission, MissionError

    items = _with_autopilot(args.connect, args.timeout, _download)
    if not items:
        raise MissionError(f"{args.connect}: the vehicle holds no mission")
    home, rest = items[0], tuple(items[1:])
    mission = Mission((home.x, home.y, home.z), rest)
    (write_plan if args.out.suffix == ".plan" else write_waypoints)(mission, args.out)
    print(f"downloaded {len(items)} items to {args.out}")
    return 0


async def _upload(link: Any, mission: Any) -> int:
    from cableflight.mavlink.mission_transfer import upload_mission

    items = mission.autopilot_items()
    await upload_mission(link, items)
    return len(items)


async def _download(link: Any) -> Any:
    from cableflight.mavlink.mission_transfer import download_mission

    return await download_mission(link)


def _with_autopilot(url: str, timeout_s: float, job: Any) -> Any:
    """Connect, wait for the autopilot, run `await job(link)`, disconnect; errors come out as one line."""
    import asyncio

    from cableflight.mavlink.link import MavLink
    from cableflight.mavlink.transport import LinkError

    async def main() -> Any:
        link = MavLink(url)
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(link.run(), name="mavlink-link")
            try:
                if not await link.wait_connected(timeout_s):
                    raise LinkError(f"{url}: no autopilot heartbeat within {timeout_s:g} s")
                return await job(link)
            finally:
                task.cancel()

    try:
        return asyncio.run(main())
    except ExceptionGroup as group:
        first: BaseException = group
        while isinstance(first, BaseExceptionGroup):
            first = first.exceptions[0]
        if isinstance(first, CableflightError):
            raise first from None
        raise


def fly(args: argparse.Namespace) -> int:
    """cableflight fly: the daemon, until SIGTERM/SIGINT (a clean stop), a fatal error, or with
    --exit-when-done the flight's end (DONE)."""
    import asyncio
    import signal

    from cableflight.daemon import Daemon
    from cableflight.mission.files import read_flight_mission

    config = load_config(args.config)
    mission_file = args.mission or config.daemon.mission_file
    mission = read_flight_mission(mission_file) if mission_file else None

    async def main() -> None:
        daemon = Daemon(config, mission, connect=args.connect, auto_start=args.auto_start,
                        exit_when_done=args.exit_when_done)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, daemon.stop)
        await daemon.run()

    asyncio.run(main())
    return 0


def sim(args: argparse.Namespace) -> int:
    """cableflight sim: simulated vehicle + simulated camera + the real daemon; prints the report's summary."""
    from cableflight.mission.files import read_flight_mission
    from cableflight.sim.dry_run import DryRun, dry_run_config, square_mission

    config = load_config(args.config) if args.config else dry_run_config()
    mission = read_flight_mission(args.mission) if args.mission else square_mission()
    sitl_args = ("--wind", str(args.wind), "--gust", str(args.gust))
    summary = DryRun(config, mission, args.out, args.timeout, sitl_args).run()
    print(json.dumps({k: v for k, v in summary.items() if k != "transitions"}, indent=2))
    print(f"report: {args.out / 'report'} (plots and summary.json); flight log: {args.out / 'logs'}")
    return 0 if summary["mission_completed"] else EXIT_MISSION_FAILED


def ctl(args: argparse.Namespace) -> int:
    """cableflight ctl start|stop|resume|status: one operator command to the running daemon."""
    import asyncio

    from cableflight.runtime.operator import send_command

    if args.socket is not None:
        path = args.socket
    else:
        path = Path((load_config(args.config) if args.config else Config()).daemon.operator_socket)
    reply = asyncio.run(send_command(path, args.command))
    print(json.dumps(reply))
    return 0 if reply.get("ok") else 1


def report(args: argparse.Namespace) -> int:
    """cableflight report LOG --out DIR."""
    from cableflight.report import write_report

    summary = write_report(args.log, args.out)
    print(json.dumps({k: v for k, v in summary.items() if k != "transitions"}, indent=2))
    return 0
