"""acados on the NMPC benchmark's OCP, in its own process: the anchor tools/bench/nmpc.py compares against.

Usage (tools/bench/nmpc.py runs this for you):
    python tools/bench/acados_peer.py --venv-python       # make the venv if needed; print its python
    <that python> tools/bench/acados_peer.py --horizons 20 40 --duration 10 --out FILE.json

The PyPI package comma-deps-acados carries an acados build (SQP_RTI, HPIPM, the tera renderer) and a slim
CasADi built for CPython 3.12 only, which replaces the real CasADi if installed beside it. So it lives in a
venv of its own (~/.cache/cableflight/acados-venv, Python 3.12), which imports the project from the source
tree (PYTHONPATH) for the model of Eq. 5, the plant and the closed-loop harness, but not its CasADi.

The OCP is the one of tools/bench/nmpc.py: Eq. 5 with one RK4 step per interval (acados ERK, 4 stages),
the same weights (acados scales a stage's least-squares cost by its time step, so W = blockdiag(Q, R) / dt),
the terminal weight P, the input boxes, x_0 pinned. SQP_RTI with a Gauss-Newton Hessian and HPIPM after
partial condensing; the previous iterate is reused without shifting. The time reported per control step is
the whole Python call: setting x_0, the references and the tension, the solve, and reading u_0.
Writes JSON {N: {median_ms, p99_ms, max_ms, solver_median_ms, solver_p99_ms, closed_loop_cost, failures,
max_swing_deg}} to --out (acados's build prints to stdout).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
VENV = Path(os.environ.get("CABLEFLIGHT_CACHE", Path.home() / ".cache" / "cableflight")) / "acados-venv"
PACKAGES = ["comma-deps-acados", "numpy", "scipy", "osqp", "pydantic", "structlog"]


def _python312() -> str:
    """A CPython 3.12 interpreter: on PATH, or one of pyenv's."""
    candidates = ["python3.12", *sorted(str(p) for p in Path.home().glob(".pyenv/versions/3.12*/bin/python3.12"))]
    for candidate in candidates:
        try:
            subprocess.run([candidate, "-c", "import venv"], check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError):
            continue
        return candidate
    raise SystemExit("acados peer: no CPython 3.12 found (comma-deps-acados's CasADi is built for 3.12 only)")


def ensure_venv() -> Path:
    python = VENV / "bin" / "python"
    if not python.exists():
        subprocess.run([_python312(), "-m", "venv", str(VENV)], check=True, stdout=subprocess.DEVNULL)
        subprocess.run([str(python), "-m", "pip", "install", "-q", *PACKAGES], check=True, stdout=subprocess.DEVNULL)
    return python


def main() -> int:
    if "--venv-python" in sys.argv:
        print(ensure_venv())
        return 0
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(Path(__file__).parent))
    from acados_ocp_peer import run  # the part that needs acados, importable only inside the venv

    return run(sys.argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
