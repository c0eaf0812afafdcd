"""The cable's tension for the NMPC: the load cell's reading while it is fresh and plausible, else the
configured tension (the still load's weight unless `[daemon] tension_N` says otherwise)."""

from __future__ import annotations

from cableflight.config import Config

__all__ = ["GRAVITY", "Tension"]

GRAVITY = 9.80665
MAX_TENSION_WEIGHTS = 5.0  # a load cell reading above this many load weights is not believed


class Tension:
    def __init__(self, config: Config) -> None:
        d = config.daemon
        self.value_name, self.max_age_s = d.tension_value_name, d.tension_max_age_s
        self.weight_N = config.cable.load_mass_kg * GRAVITY
        self.configured_N = d.tension_N if d.tension_N is not None else self.weight_N

    def now(self, named_values: dict[str, tuple[float, float]], now_s: float) -> tuple[float, str]:
        """(newtons, where from), from the NAMED_VALUE_FLOATs as (value, host time received)."""
        if self.value_name is None:
            return self.configured_N, "config"
        reading = named_values.get(self.value_name)
        if reading is None:
            return self.configured_N, "config (no load cell reading)"
        value, at = reading
        if now_s - at > self.max_age_s:
            return self.configured_N, "config (load cell stale)"
        # Slack (<= 0) or many times the load's weight is a broken cell or a snag, not a swing: the NMPC's
        # model has a taut cable, and its still-load tension is the safer guess.
        if not 0.0 < value < MAX_TENSION_WEIGHTS * self.weight_N:
            return self.configured_N, "config (load cell implausible)"
        return value, "load cell"
