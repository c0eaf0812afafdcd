"""Does the DAVIS reader thread keep up with 12 million events/s? (Fake device through real pyusb.)

Usage:
    python tools/bench/davis_reader.py [--rate MEVS] [--seconds S] [--no-append]

A feeder thread pushes the encoded word stream of a busy scene into the fake DAVIS at the given event rate,
in real time, in libcaer-sized transfers; the driver's reader thread reads, decodes and delivers. Reports
the delivered rate and the backlog left in the device at the end (zero: it kept up). The fake device and
pyusb run in this process, so the numbers include pyusb's own per-read cost.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from davis_decode import synthetic
from record import append_section

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from cableflight.events.davis import DavisCamera, find_davis
from cableflight.events.davis_words import encode_events
from tests.fakes.davis_usb import FakeDavis, FakeDavisBackend


def run(rate_mevs: float, seconds: float) -> dict[str, float]:
    events = synthetic(int(rate_mevs * 1e6 * seconds), rate_mevs * 1e6)
    raw = encode_events(events)
    device = FakeDavis()
    camera = DavisCamera(find_davis(backend=FakeDavisBackend(device)), sleep=lambda _s: None)
    delivered = [0]
    camera.start(lambda e: delivered.__setitem__(0, delivered[0] + len(e)))
    chunk = 8192
    per_s = len(raw) / seconds

    def feed() -> None:
        start = time.monotonic()
        for pos in range(0, len(raw), chunk):
            due = start + pos / per_s
            while time.monotonic() < due:
                time.sleep(0.0002)
            device.feed(raw[pos : pos + chunk])

    feeder = threading.Thread(target=feed)
    started = time.monotonic()
    feeder.start()
    feeder.join()
    fed_s = time.monotonic() - started
    backlog_bytes = sum(len(b) for b in device.bulk)
    time.sleep(0.5)
    camera.stop()
    return {"offered_mevs": len(events) / fed_s / 1e6, "delivered": delivered[0], "events": len(events),
            "backlog_bytes_at_end_of_feed": backlog_bytes}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate", type=float, default=12.0, metavar="MEVS")
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--no-append", action="store_true")
    args = parser.parse_args()
    r = run(args.rate, args.seconds)
    text = ("| offered Mev/s | events | delivered | backlog when the feed ended |\n|---|---|---|---|\n"
            f"| {r['offered_mevs']:.1f} | {r['events']:,} | {r['delivered']:,} | "
            f"{r['backlog_bytes_at_end_of_feed']:,} bytes |\n")
    print(text)
    if not args.no_append:
        append_section("benchmarks.md", "DAVIS reader thread at the sensor's peak rate",
                       "Target: keeps up with 12 Mev/s without dropping.", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
