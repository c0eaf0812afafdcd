"""DAVIS 346 word-stream decoding throughput (target: >= 25 million events/s, twice the sensor's maximum).

Usage:
    python tools/bench/davis_decode.py [--events N] [--no-append]

Encodes N synthetic events at 12 Mev/s (row bursts of a busy outdoor scene: several X per Y, a new
timestamp every microsecond) and decodes them in libcaer's transfer size (8192 bytes, 8 in flight) and in
larger reads. Pinned to one thread. Prints a table and appends it to docs/benchmarks.md.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from record import append_section  # noqa: E402

from cableflight.events.davis_words import DecoderState, decode_words, encode_events  # noqa: E402
from cableflight.events.types import EVENT_DTYPE  # noqa: E402


def synthetic(n: int, rate_hz: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    e = np.zeros(n, dtype=EVENT_DTYPE)
    e["t"] = np.sort(rng.integers(0, int(n / rate_hz * 1e6), n))
    rows = rng.integers(0, 260, n // 4 + 1)
    e["y"] = np.repeat(rows, 4)[:n]  # bursts of four events on a row, as the readout groups them
    e["x"] = rng.integers(0, 346, n)
    e["p"] = rng.integers(0, 2, n)
    return e


def decode_rate(raw: bytes, chunk: int, n_events: int) -> float:
    state = DecoderState()
    view = memoryview(raw)
    started = time.perf_counter()
    total = 0
    for pos in range(0, len(raw), chunk):
        total += len(decode_words(view[pos : pos + chunk], state))
    elapsed = time.perf_counter() - started
    assert total == n_events, (total, n_events)
    return n_events / elapsed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--events", type=int, default=5_000_000)
    parser.add_argument("--no-append", action="store_true")
    args = parser.parse_args()
    events = synthetic(args.events, 12e6)
    raw = encode_events(events)
    rows = []
    for chunk in (8192, 65536, 1 << 20):
        rates = [decode_rate(raw, chunk, len(events)) for _ in range(3)]
        rows.append(f"| {chunk} | {np.median(rates) / 1e6:.1f} | {min(rates) / 1e6:.1f} |")
    text = ("| transfer bytes | median Mev/s | worst Mev/s |\n|---|---|---|\n" + "\n".join(rows) + "\n"
            + f"\n{len(events):,} events, {len(raw) / len(events):.2f} bytes per event, 3 runs each.\n")
    print(text)
    if not args.no_append:
        append_section("benchmarks.md", "DAVIS 346 word decoding", "Target >= 25 Mev/s (twice the sensor's 12).",
                       text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
