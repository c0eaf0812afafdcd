"""structlog set-up: JSON lines under systemd (journald) or a pipe, readable console on a terminal."""

from __future__ import annotations

import logging
import os
import sys
from typing import TextIO

import structlog

__all__ = ["configure_logging", "get_logger"]


def _wants_json(stream: TextIO) -> bool:
    # systemd sets JOURNAL_STREAM when stdout/stderr go to journald; anything not a tty is a machine reader.
    return "JOURNAL_STREAM" in os.environ or not stream.isatty()


def configure_logging(level: str = "info", stream: TextIO | None = None, json: bool | None = None) -> None:
    """Route structlog to `stream` (stderr by default) as JSON lines or console text."""
    out = stream if stream is not None else sys.stderr
    use_json = _wants_json(out) if json is None else json
    renderer: structlog.typing.Processor = (
        structlog.processors.JSONRenderer() if use_json else structlog.dev.ConsoleRenderer(colors=out.isatty())
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(logging.getLevelNamesMapping()[level.upper()]),
        # Without an explicit stream, write to whatever sys.stderr is at the time of the call (it may have
        # been replaced since, e.g. by a test harness), not to the object it was at configuration.
        logger_factory=(structlog.PrintLoggerFactory(file=stream) if stream is not None
                        else lambda *_args: structlog.PrintLogger(sys.stderr)),
        cache_logger_on_first_use=False,
    )


def get_logger(name: str) -> structlog.typing.FilteringBoundLogger:
    """A named logger; libraries under cableflight/ only log from their async shells and CLIs."""
    logger: structlog.typing.FilteringBoundLogger = structlog.get_logger(name)
    return logger
