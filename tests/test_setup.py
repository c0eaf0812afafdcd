"""The set-up a fresh machine runs: the README's two commands, .ci/run, and the lock they install from."""

from __future__ import annotations

import importlib.util
import re
import tomllib
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent


def _readme_commands() -> list[str]:
    return [line for line in (ROOT / "README.md").read_text().splitlines() if line.startswith("python3 -m venv .venv")]


def _versions_tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("versions", ROOT / "tools" / "versions.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _name(requirement: str) -> str:
    match = re.match(r"[A-Za-z0-9_.\-]+", requirement)
    assert match is not None, requirement
    name: str = _versions_tool().normalised_name(match.group())
    return name


def test_ci_runs_exactly_the_readme_test_command() -> None:
    dry_run, tests = _readme_commands()
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line.startswith("python3")]
    assert ci == [tests]
    assert "cableflight sim" in dry_run and "pytest" in tests


def test_both_readme_commands_install_from_the_lock_and_the_tests_show_what_they_run_with() -> None:
    for command in _readme_commands():
        assert "pip install -q -c constraints.txt " in command, command
    assert _readme_commands()[1].index("tools/versions.py") < _readme_commands()[1].index("ruff check")


def test_the_lock_pins_every_dependency_exactly_and_pyproject_keeps_lower_bounds() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = project["dependencies"] + project["optional-dependencies"]["dev"]
    for requirement in wanted:
        assert "==" not in requirement, f"pyproject pins {requirement}: users get lower bounds, the lock pins"
    lock = (ROOT / "constraints.txt").read_text()
    pinned = {_name(line) for line in lock.splitlines() if "==" in line and not line.startswith("#")}
    assert {_name(r) for r in wanted} <= pinned, {_name(r) for r in wanted} - pinned
    assert {"mypy", "ruff", "pytest", "hypothesis", "numpy", "casadi"} <= pinned


def test_the_versions_tool_names_each_pin_the_environment_differs_from() -> None:
    tool = _versions_tool()
    installed_pytest = tool._installed("pytest")
    count, differences = tool.lock_differences(
        f"# a comment\npytest=={installed_pytest}\nnumpy==0.0.1\nno-such-package-here==1.0\n")
    assert count == 3
    assert differences == ["numpy 0.0.1 -> " + str(tool._installed("numpy")), "no-such-package-here 1.0 -> missing"]
