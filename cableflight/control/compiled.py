"""CasADi functions compiled to C once and cached on disk, keyed by the hash of the generated source.

The SX virtual machine spends most of an RTI step interpreting the Jacobians of the RK4 map; as compiled C
the same instructions run several times faster. Generating is quick, compiling takes seconds, so the
shared object is kept in the cache directory and reused by every later start with the same OCP.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["CompileError", "compiled", "default_cache_dir"]


class CompileError(RuntimeError):
    """The C compiler is missing or failed; the caller may use the interpreted function instead."""


def default_cache_dir() -> Path:
    """$CABLEFLIGHT_CACHE, else $XDG_CACHE_HOME/cableflight, else ~/.cache/cableflight."""
    if env := os.environ.get("CABLEFLIGHT_CACHE"):
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cableflight"


def compiled(function: ca.Function, cache_dir: Path, compiler: str = "gcc") -> ca.Function:
    """`function` (an SX function) as compiled C, from the cache when an identical source was built before."""
    with tempfile.TemporaryDirectory() as tmp:
        name = f"{function.name()}.c"
        generator = ca.CodeGenerator(name, {"with_header": False})
        generator.add(function)
        generator.generate(tmp + os.sep)
        source = Path(tmp, name).read_bytes()
        digest = hashlib.sha256(source + compiler.encode()).hexdigest()[:20]
        library = cache_dir / f"{function.name()}-{digest}.so"
        if not library.exists():
            _build(Path(tmp, name), library, compiler)
    return ca.external(function.name(), str(library))


def _build(source: Path, library: Path, compiler: str) -> None:
    if shutil.which(compiler) is None:
        raise CompileError(f"C compiler {compiler!r} not found")
    library.parent.mkdir(parents=True, exist_ok=True)
    partial = library.with_suffix(f".{os.getpid()}.tmp")
    # -O1: -O2 took twice as long to build this straight-line code and ran no faster (measured at N = 20).
    cmd = [compiler, "-O1", "-fPIC", "-shared", str(source), "-o", str(partial)]
    try:
        subprocess.run(cmd, check=True, capture_output=True, timeout=900)
    except (OSError, subprocess.SubprocessError) as exc:
        partial.unlink(missing_ok=True)
        raise CompileError(f"compiling {source.name} failed: {exc}") from None
    partial.replace(library)  # atomic: a concurrent start never loads half a library
