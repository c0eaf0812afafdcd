"""The event files' and the camera's commands: events info, convert and view, and record."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from cableflight.config import Config, load_config
from cableflight.errors import InputFileError
from cableflight.events.formats import read_events

__all__ = ["events_convert", "events_info", "events_view", "record", "record_from_camera"]


def events_info(args: argparse.Namespace) -> int:
    """cableflight events info FILE."""
    from cableflight.events.summary import summarise

    for line in summarise(read_events(args.file)).lines():
        print(line)
    return 0


def events_convert(args: argparse.Namespace) -> int:
    """cableflight events convert IN OUT: any readable format to any writable one (by OUT's suffix)."""
    from cableflight.events.formats import write_events

    recording = read_events(args.input)
    width, height = recording.width or args.width, recording.height or args.height
    write_events(args.output, recording.events, width, height)
    print(f"{len(recording.events):,} events: {args.input} ({recording.format}) -> {args.output}")
    return 0


def record(args: argparse.Namespace) -> int:
    """cableflight record --duration S --out DIR: raw events from the live camera, as rotated AEDAT 4.0 files."""
    from cableflight.events.davis import camera_from_config, find_davis

    config = load_config(args.config).davis if args.config else Config().davis
    camera = camera_from_config(find_davis(args.serial or config.serial), config)
    files, count = record_from_camera(camera, args.out, args.duration)
    print(f"recorded {count:,} events in {len(files)} file(s) under {args.out}")
    return 0


def record_from_camera(camera: Any, out: Path, duration_s: float, max_bytes: int = 512 << 20) -> tuple[list[Path], int]:
    """Open, configure and stream `camera` for duration_s into a Recorder; the files and the event count."""
    import queue
    import time

    from cableflight.events.recorder import Recorder

    info = camera.open()
    camera.configure()
    recorder = Recorder(out, info.width, info.height, max_bytes, f"DAVIS346_{info.serial}")
    batches: queue.Queue[Any] = queue.Queue(maxsize=4096)
    camera.start(batches.put)
    count = 0
    deadline = time.monotonic() + duration_s
    try:
        while time.monotonic() < deadline or not batches.empty():
            try:
                batch = batches.get(timeout=0.05)
            except queue.Empty:
                if not camera.streaming:
                    break
                continue
            recorder.events(batch)
            count += len(batch)
    finally:
        camera.stop()
        recorder.close()
    if camera.error is not None:
        raise camera.error
    return recorder.files, count


def events_view(args: argparse.Namespace) -> int:
    """cableflight events view FILE --at T --out PNG: the window ending T s after the first event."""
    from cableflight.estimation.view import plot_window, window_stages

    recording = read_events(args.file)
    if len(recording.events) == 0:
        raise InputFileError(f"{args.file}: no events")
    config = load_config(args.config) if args.config else Config()
    if recording.width and recording.height:
        camera = config.camera.model_copy(update={"width": recording.width, "height": recording.height,
                                                 "cx": recording.width / 2, "cy": recording.height / 2})
        config = config.model_copy(update={"camera": camera})
    t0 = int(recording.events["t"][0])
    t_end = t0 + round(args.at * 1e6)
    if t_end > int(recording.events["t"][-1]):
        raise InputFileError(f"{args.file}: --at {args.at} s is past the recording's end "
                             f"({recording.duration_us / 1e6:.3f} s)")
    stages = window_stages(recording.events, t_end, config)
    plot_window(stages, args.out, f"{args.file.name}: {config.estimator.window_ms:g} ms ending at {args.at:g} s")
    print(f"{args.out}: " + ", ".join(f"{name} {len(pts):,}" for name, pts in stages.items()))
    return 0
