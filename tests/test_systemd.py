"""The shipped systemd unit, udev rule and sysusers file: systemd's own verifier accepts the unit without a
warning, and what they name agrees with the daemon's defaults and the camera driver."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cableflight.cli import _build_parser
from cableflight.config import DaemonConfig
from cableflight.events.davis import PRODUCT_ID_FX3, VENDOR_ID

SYSTEMD = Path(__file__).resolve().parents[1] / "systemd"
UNIT = SYSTEMD / "cableflight.service"


def _settings(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verify_passes_without_a_warning(tmp_path: Path) -> None:
    # verify checks that ExecStart's program exists: point it at this environment's console script.
    here = Path(sys.executable).parent / "cableflight"
    assert here.exists(), "the package is not installed in this environment"
    unit = tmp_path / UNIT.name
    unit.write_text(UNIT.read_text().replace("/opt/cableflight/.venv/bin/cableflight", str(here)))
    run = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, check=False)
    assert run.returncode == 0 and run.stderr.strip() == "", run.stderr


def test_the_unit_is_a_notify_service_with_a_watchdog_a_user_and_hardening() -> None:
    s = _settings(UNIT.read_text())
    assert s["Type"] == ["notify"] and int(s["WatchdogSec"][0]) > 0 and s["Restart"] == ["on-failure"]
    assert s["User"] == ["cableflight"]
    for key in ("NoNewPrivileges", "ProtectHome", "PrivateTmp"):
        assert s[key] == ["yes"], key
    assert s["ProtectSystem"] == ["strict"] and s["DevicePolicy"] == ["closed"]
    allowed = " ".join(s["DeviceAllow"])
    assert "char-usb_device" in allowed and "/dev/ttyTHS0" in allowed


def test_the_unit_runs_the_daemon_where_its_defaults_expect_it() -> None:
    s = _settings(UNIT.read_text())
    argv = shlex.split(s["ExecStart"][0])
    args = _build_parser().parse_args(argv[1:])
    assert args.command == "fly" and not args.auto_start  # a service never arms on its own
    defaults = DaemonConfig()
    assert defaults.state_dir == "/var/lib/" + s["StateDirectory"][0]
    assert Path(defaults.operator_socket).parent == Path("/run") / s["RuntimeDirectory"][0]
    assert str(args.config).startswith("/etc/" + s["ConfigurationDirectory"][0] + "/")


def test_the_udev_rule_matches_the_davis_346_for_the_service_group() -> None:
    rule = (SYSTEMD / "65-cableflight-davis.rules").read_text()
    line = next(ln for ln in rule.splitlines() if ln.startswith("SUBSYSTEM"))
    assert f'ATTR{{idVendor}}=="{VENDOR_ID:04x}"' in line and 'GROUP="cableflight"' in line
    pattern = re.search(r'ATTR\{idProduct\}=="([^"]+)"', line)
    assert pattern is not None
    glob = pattern.group(1).replace("?", ".").replace("[0-1]", "[01]")
    assert re.fullmatch(glob, f"{PRODUCT_ID_FX3:04x}")
    users = (SYSTEMD / "cableflight.sysusers.conf").read_text()
    assert re.search(r"^u cableflight ", users, re.M) and re.search(r"^m cableflight dialout$", users, re.M)
