from __future__ import annotations

from pathlib import Path

import pytest

from cableflight.config import Config, load_config, parse_config
from cableflight.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_root_config_toml_is_valid_and_holds_the_papers_defaults() -> None:
    config = load_config(ROOT / "config.toml")
    assert config.estimator.window_ms == 25.0
    assert (config.estimator.voxel_u_px, config.estimator.voxel_v_px, config.estimator.voxel_ms) == (10, 3, 5.0)
    assert config.estimator.bezier_points == 100
    assert config.estimator.update_period_ms == 5.0
    assert config.nmpc.horizon_s == 2.0 and config.nmpc.intervals == 20
    assert config.vehicle == Config().vehicle and config.nmpc == Config().nmpc  # the file documents the defaults


def test_three_sections_are_a_complete_file(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text(
        "[camera]\nwidth = 346\nheight = 260\nfx = 250.0\nfy = 250.0\ncx = 173.0\ncy = 130.0\n"
        "[mount]\nR_BC = [[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]\nt_BC = [0.12, 0.0, -0.08]\n"
        "[cable]\nlength_m = 1.7\n"
    )
    config = load_config(path)
    assert config.cable.length_m == 1.7
    assert config.estimator == Config().estimator


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("[camera]\nfx = -3.0\n", "c.toml: [camera] fx: Input should be greater than 0, got -3.0"),
        ("[camera]\nfz = 3.0\n", "c.toml: [camera] fz: unknown key"),
        ("[cammera]\nfx = 3.0\n", "c.toml: [cammera]: unknown key"),
        ("[mount]\nR_BC = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]\n", "c.toml: [mount]: R_BC must be"),
        ('[cable]\nlength_m = "long"\n', "c.toml: [cable] length_m: Input should be a valid number"),
        ("[estimator]\nvoxel_ms = 50.0\n", "c.toml: [estimator]: voxel_ms (50.0) must not exceed window_ms"),
        ("[camera\nfx = 1\n", "c.toml: invalid TOML"),
        ('[nmpc]\nbackend = "acado"\n', "c.toml: [nmpc] backend: Input should be 'rti', 'rti-hpipm' or 'ipopt'"),
        ("[nmpc]\nmax_cable_angle_rad = 0.3\n", "c.toml: [nmpc]: max_cable_angle_rad needs backend 'rti-hpipm'"),
        ("[vehicle]\ntau_roll_s = 0.0\n", "c.toml: [vehicle] tau_roll_s: Input should be greater than 0"),
        ("[nmpc]\nweight_position = [1.0, 2.0]\n", "c.toml: [nmpc] weight_position"),
        ("[mavlink]\nthrust_as_thrust = true\n", "c.toml: [mavlink]: thrust_as_thrust = true is not supported"),
    ],
)
def test_bad_config_names_file_section_and_key(tmp_path: Path, toml: str, message: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    text = str(err.value)
    assert text.startswith(str(tmp_path / message.split(":", maxsplit=1)[0]))
    assert message.split(": ", 1)[1] in text
    assert "\n" not in text


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.toml")


def test_config_is_frozen() -> None:
    config = parse_config({}, "x")
    with pytest.raises(Exception, match="frozen"):
        config.camera.fx = 1.0  # type: ignore[misc]
