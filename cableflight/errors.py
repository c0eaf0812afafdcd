"""The root of every error cableflight raises on purpose; the CLI prints these as one line."""

from __future__ import annotations

__all__ = ["CableflightError", "ConfigError", "InputFileError"]


class CableflightError(Exception):
    """Base class: the message is complete and names what went wrong and where."""


class ConfigError(CableflightError):
    """A configuration file or value is invalid (message names file, section and key)."""


class InputFileError(CableflightError):
    """An input file (events, CSV) is missing, malformed or truncated (message names file and position)."""
