"""The package stays readable: no module over MAX_MODULE_LINES lines, no class over MAX_CLASS_LINES."""

from __future__ import annotations

import ast
from pathlib import Path

import cableflight

PACKAGE = Path(cableflight.__file__).parent
MAX_MODULE_LINES = 450
MAX_CLASS_LINES = 300


def test_no_module_or_class_is_too_long_to_read() -> None:
    too_long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        name = path.relative_to(PACKAGE.parent)
        if (lines := len(text.splitlines())) > MAX_MODULE_LINES:
            too_long.append(f"{name}: {lines} lines")
        for node in ast.walk(ast.parse(text)):
            span = (node.end_lineno or node.lineno) - node.lineno + 1 if isinstance(node, ast.ClassDef) else 0
            if span > MAX_CLASS_LINES:
                too_long.append(f"{name}: class {getattr(node, 'name', '?')} {span} lines")
    assert not too_long, "; ".join(too_long)
