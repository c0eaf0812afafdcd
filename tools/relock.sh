#!/usr/bin/env bash
# Move the pins: resolve the newest release of every dependency (pyproject's lower bounds only) in a fresh
# venv, write them to constraints.txt, then run the README's checks on them. Exits non-zero if a check
# fails; `git diff constraints.txt` shows what moved, `git checkout constraints.txt` takes it back.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$(mktemp -d)/venv"
python3 -m venv "$venv"
"$venv/bin/pip" install -q -e '.[dev]'
python_version="$("$venv/bin/python" -c 'import platform; print(platform.python_version(), platform.machine())')"
{
    sed -n '/^#/!q;p' constraints.txt | sed "s/^# (Python [^)]*)/# (Python ${python_version% *}, ${python_version#* } Linux)/"
    "$venv/bin/pip" freeze --exclude-editable
} > constraints.txt.new
mv constraints.txt.new constraints.txt
git --no-pager diff --stat -- constraints.txt || true
"$venv/bin/python" tools/versions.py
"$venv/bin/ruff" check . && "$venv/bin/mypy" && "$venv/bin/pytest" -q
