"""Writing a simulated recording to a folder: events, truth.csv, attitude.csv and a matching config.toml."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cableflight.config import Config
from cableflight.estimation.report import TRUTH_HEADER
from cableflight.events.formats import write_events
from cableflight.sim.scenes import SimulatedScene
from cableflight.tables import write_table

__all__ = ["ATTITUDE_HEADER", "config_toml", "write_recording"]

ATTITUDE_HEADER = ("t_s", "roll_rad", "pitch_rad", "yaw_rad")


def _toml_value(value: Any) -> str:
    # Numbers, booleans, strings and (nested) arrays of them: JSON spells these as TOML does.
    return json.dumps(value)


def config_toml(config: Config) -> str:
    """The config as TOML, one table per section (keys at None, such as no distortion, are omitted)."""
    lines = ["# Written by cableflight simulate-events for the recording beside it."]
    for section, keys in config.model_dump(mode="json", exclude_none=True).items():
        lines += ["", f"[{section}]"] + [f"{k} = {_toml_value(v)}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


def write_recording(scene: SimulatedScene, out_dir: Path, events_name: str = "events.npz") -> dict[str, Path]:
    """Write every file of a recording into out_dir (created if needed); returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cam = scene.config.camera
    paths = {
        "events": out_dir / events_name,
        "truth": out_dir / "truth.csv",
        "attitude": out_dir / "attitude.csv",
        "config": out_dir / "config.toml",
    }
    write_events(paths["events"], scene.events, cam.width, cam.height)
    t_s = scene.t_us / 1e6
    write_table(paths["truth"], TRUTH_HEADER, [t_s, *scene.truth.T], ["%.6f"] + ["%.9f"] * 4)
    write_table(paths["attitude"], ATTITUDE_HEADER, [t_s, *scene.attitude.T], ["%.6f"] + ["%.9f"] * 3)
    paths["config"].write_text(config_toml(scene.config), encoding="utf-8")
    return paths
