"""The command line as a user meets it: real subcommands on real files, one-line errors, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cableflight.cli import main
from tests.mission.items import same_items


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rec")
    assert main(["simulate-events", "--scene", "indoor", "--duration", "1.0", "--seed", "3", "--out", str(out)]) == 0
    return out


def _estimate(recording: Path, out: Path, *extra: str, events: Path | None = None, config: Path | None = None) -> int:
    """Run `cableflight estimate` on the recording (or the given events/config) with extra options."""
    events = events or recording / "events.npz"
    config = config or recording / "config.toml"
    return main(["estimate", str(events), "--config", str(config), "--out", str(out), *extra])


def test_simulate_events_writes_a_complete_recording(recording: Path) -> None:
    for name in ("events.npz", "truth.csv", "attitude.csv", "config.toml"):
        assert (recording / name).stat().st_size > 0
    assert (recording / "truth.csv").read_text().splitlines()[0] == (
        "t_s,phi_L_rad,theta_L_rad,phi_L_dot_rad_s,theta_L_dot_rad_s"
    )


def test_estimate_writes_csv_report_and_plot(recording: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = recording / "est.csv"
    code = _estimate(
        recording,
        out,
        "--attitude",
        str(recording / "attitude.csv"),
        "--truth",
        str(recording / "truth.csv"),
        "--report",
        str(recording / "r.json"),
        "--plot",
        str(recording / "fig.png"),
    )
    assert code == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "t_s,phi_L_rad,theta_L_rad,phi_L_dot_rad_s,theta_L_dot_rad_s,u_L_px,v_L_px,detected"
    assert len(lines) == 1 + 200  # 1 s at 5 ms
    report = json.loads((recording / "r.json").read_text())
    assert report["accuracy"]["detection_rate"] > 0.9
    assert report["timings_us"]["total"]["median_us"] > 0
    assert {"window", "line_fit", "bezier"} <= report["timings_us"].keys()
    assert (recording / "fig.png").read_bytes()[:4] == b"\x89PNG"
    assert "phi_L" in capsys.readouterr().out


def test_estimate_without_attitude_or_truth(recording: Path) -> None:
    assert _estimate(recording, recording / "plain.csv") == 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["simulate-events", "--duration", "-1", "--out", "x"], "argument --duration: must be > 0"),
        (["simulate-events", "--scene", "moon", "--out", "x"], "invalid choice: 'moon'"),
        (["simulate-events", "--ground", "moss", "--out", "x"], "argument --ground: 'moss' is not one of"),
        (["nosuch"], "invalid choice"),
        (["estimate", "e.npz", "--out", "o.csv"], "the following arguments are required: --config"),
    ],
)
def test_usage_errors_are_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    with pytest.raises(SystemExit) as caught:
        main(args)
    assert caught.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err


def test_missing_files_are_one_line_and_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["estimate", str(tmp_path / "e.npz"), "--config", str(tmp_path / "c.toml"), "--out", "o.csv"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"cableflight: error: {tmp_path / 'c.toml'}: config file not found"


def test_bad_event_file_and_mismatched_sensor(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("0.1 1 2 1\n0.2 1 2 7\n")
    assert _estimate(recording, tmp_path / "o.csv", events=bad) == 1
    assert "bad.txt: line 2: polarity must be 0 or 1, got 7" in capsys.readouterr().err
    config = tmp_path / "small.toml"
    config.write_text((recording / "config.toml").read_text().replace("width = 346", "width = 240"))
    assert _estimate(recording, tmp_path / "o.csv", config=config) == 1
    assert "recorded by a 346x260 sensor, but the config's [camera] is 240x260" in capsys.readouterr().err


def test_bad_attitude_csv_names_the_line(recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    att = tmp_path / "att.csv"
    att.write_text("t_s,roll_rad,pitch_rad,yaw_rad\n0.0,0,0,0\n0.1,0,zero,0\n")
    assert _estimate(recording, tmp_path / "o.csv", "--attitude", str(att)) == 1
    assert "att.csv: line 3: not a number" in capsys.readouterr().err


def test_unwritable_output_is_one_line(recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no" / "such" / "dir" / "est.csv"
    assert _estimate(recording, missing) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"cableflight: error: {missing}: No such file or directory"
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["simulate-events", "--duration", "0.05", "--out", str(blocker / "sub")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("cableflight: error: ") and "Traceback" not in err and "\n" not in err
    assert main(["simulate-events", "--scene", "indoor", "--ground", "fine", "--out", str(tmp_path / "s")]) == 1
    err = capsys.readouterr().err.strip()
    assert err == ("cableflight: error: simulate-events: --ground, --height, --motion, --no-cable and --no-sun "
                   "apply to --scene outdoor only")


def test_study_feedback_prints_writes_json_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, fig = tmp_path / "study.json", tmp_path / "fig8.png"
    assert main(["study", "feedback", "--duration", "6", "--json", str(out), "--plot", str(fig)]) == 0
    printed = capsys.readouterr().out
    assert "max swing, event / frame" in printed
    result = json.loads(out.read_text())
    assert set(result) == {"event", "frame", "none"}
    assert set(result["event"]) == {"max_swing_deg", "rms_swing_deg", "mission_time_s"}
    # Without cable feedback the first leg already swings far more than with either pipeline.
    assert result["none"]["max_swing_deg"] > 1.2 * max(result["event"]["max_swing_deg"],
                                                       result["frame"]["max_swing_deg"])
    assert fig.stat().st_size > 10_000


def test_study_feedback_bad_config_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "c.toml"
    bad.write_text('[nmpc]\nbackend = "acado"\n')
    assert main(["study", "feedback", "--config", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("cableflight: error:") and "[nmpc] backend" in err and "\n" not in err
    with pytest.raises(SystemExit) as caught:
        main(["study", "frames"])
    assert caught.value.code == 2


def test_mission_upload_and_download_against_a_simulated_vehicle(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    import asyncio
    import contextlib
    import threading

    from cableflight.sim.plant import Plant, PlantParams, PlantState
    from cableflight.sim.sitl_server import SitlServer
    from cableflight.sim.vehicle import SimulatedCopter

    vehicle = SimulatedCopter(Plant(PlantParams(), PlantState.at_rest([0.0, 0.0, 0.0])), (37.9755, 23.783, 150.0))
    server = SitlServer(vehicle, port=0, speedup=5.0)
    loop = asyncio.new_event_loop()
    ready = threading.Event()

    async def serve() -> None:
        task = asyncio.create_task(server.run())
        await server.ready.wait()
        ready.set()
        await task

    def target() -> None:
        with contextlib.suppress(asyncio.CancelledError):
            loop.run_until_complete(serve())

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    try:
        assert ready.wait(10)
        url = f"tcp:127.0.0.1:{server.bound_port}"
        root = Path(__file__).resolve().parents[1]
        assert main(["mission", "upload", str(root / "missions" / "square-5m.plan"), "--connect", url]) == 0
        assert main(["mission", "download", str(tmp_path / "back.plan"), "--connect", url]) == 0
        assert "uploaded 7 items" in capsys.readouterr().out
        from cableflight.mission.files import read_mission

        back, sent = read_mission(tmp_path / "back.plan"), read_mission(root / "missions" / "square-5m.plan")
        assert back.items == sent.items and back.home == sent.home
        # Any item a ground station writes goes up and comes back as written (DO_ items, unset params).
        survey = root / "tests" / "data" / "survey-camera.plan"
        assert main(["mission", "upload", str(survey), "--connect", url]) == 0
        assert main(["mission", "download", str(tmp_path / "survey.waypoints"), "--connect", url]) == 0
        assert same_items(read_mission(tmp_path / "survey.waypoints").items, read_mission(survey).items)
        assert main(["mission", "upload", str(root / "missions" / "nope.plan"), "--connect", url]) == 1
        assert "mission file not found" in capsys.readouterr().err
    finally:
        loop.call_soon_threadsafe(lambda: [t.cancel() for t in asyncio.all_tasks(loop)])
        thread.join(5)


def test_mission_upload_to_nobody_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mission", "upload", "missions/square-5m.plan", "--connect", "tcp:127.0.0.1:9",
                 "--timeout", "0.5"]) == 1
    err = capsys.readouterr().err.strip()
    # The link logs its failed connect (a structured log line); the error itself is one line, no traceback.
    assert err.splitlines()[-1] == "cableflight: error: tcp:127.0.0.1:9: no autopilot heartbeat within 0.5 s"
    assert "Traceback" not in err


def test_sitl_on_a_taken_port_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["sitl", "--port", str(port)]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"cableflight: error: tcp:127.0.0.1:{port}: cannot listen")
