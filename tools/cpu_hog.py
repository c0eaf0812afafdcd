"""Keep N cores busy while something else runs, to find tests that depend on the machine's speed.

    python tools/cpu_hog.py --cores 1 -- .venv/bin/pytest -q

runs the command with one core spinning beside it and exits with the command's exit code; without a
command it spins until interrupted.
"""

from __future__ import annotations

import argparse
import multiprocessing
import subprocess
import sys


def _spin() -> None:
    x = 0
    while True:
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cores", type=int, default=1, help="how many cores to keep busy (default 1)")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="the command to run beside the load, after --")
    args = parser.parse_args(argv)
    if args.cores < 1:
        parser.error(f"--cores must be at least 1, not {args.cores}")
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    hogs = [multiprocessing.Process(target=_spin, daemon=True) for _ in range(args.cores)]
    for hog in hogs:
        hog.start()
    try:
        if not command:
            for hog in hogs:
                hog.join()
            return 0
        return subprocess.call(command)
    except KeyboardInterrupt:
        return 130
    finally:
        for hog in hogs:
            hog.terminate()


if __name__ == "__main__":
    sys.exit(main())
