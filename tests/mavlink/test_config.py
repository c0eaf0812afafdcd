"""The [mavlink] section: URLs checked at load, the signing key read from its file."""

from __future__ import annotations

from pathlib import Path

import pytest

from cableflight.config import MavlinkConfig, parse_config
from cableflight.errors import ConfigError
from cableflight.mavlink.autopilot import Autopilot


def test_a_bad_url_is_a_config_error_naming_the_key() -> None:
    with pytest.raises(ConfigError, match=r"c.toml: \[mavlink\]: 'tcp:5760': missing HOST:PORT"):
        parse_config({"mavlink": {"connect": "tcp:5760"}}, "c.toml")


@pytest.mark.parametrize("form", ["raw", "hex"])
def test_signing_key_from_file(tmp_path: Path, form: str) -> None:
    key = bytes(range(32))
    path = tmp_path / "k"
    path.write_bytes(key if form == "raw" else key.hex().encode() + b"\n")
    ap = Autopilot.from_config(MavlinkConfig(signing_key_file=str(path)))
    assert ap.link.signing_key == key


def test_a_bad_signing_key_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "short"
    path.write_bytes(b"123")
    with pytest.raises(ConfigError, match="need 32 raw bytes or 64 hex digits, got 3 bytes"):
        Autopilot.from_config(MavlinkConfig(signing_key_file=str(path)))
    with pytest.raises(ConfigError, match="No such file"):
        Autopilot.from_config(MavlinkConfig(signing_key_file=str(tmp_path / "none")))
