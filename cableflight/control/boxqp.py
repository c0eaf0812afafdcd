"""Dense strictly convex QP with box constraints, min 1/2 x'Hx + g'x s.t. lb <= x <= ub.

First the unconstrained minimiser: inside the box, it is the answer (one Cholesky solve). Otherwise a
primal-dual active set (Hintermueller, Ito, Kunisch 2002): guess which bounds are active from
x - c (Hx + g), solve the free block exactly, repeat until the guess repeats; then the KKT conditions
hold exactly. Started from x = 0, which in RTI is the previous solution (shifted), so the guess is
usually right at once: one or two Cholesky solves per control step. PDAS can cycle on hard problems,
so after `max_iter` guesses it hands over to OSQP, which always converges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import osqp
import scipy.linalg.lapack
import scipy.sparse

__all__ = ["BoxQpResult", "cholesky", "solve_box_qp"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class BoxQpResult:
    x: FloatArray
    ok: bool
    iterations: int
    method: str


def solve_box_qp(H: FloatArray, g: FloatArray, lb: FloatArray, ub: FloatArray, max_iter: int = 15,
                 factor: FloatArray | None = None) -> BoxQpResult:
    """The minimiser of 1/2 x'Hx + g'x on the box [lb, ub] (H symmetric positive definite, lb <= ub);
    `factor`, H's upper Cholesky factor (`cholesky`) when the caller has it already (RTI's preparation)."""
    n = len(g)
    if not math.isfinite(float(H.sum()) + float(g.sum())):
        return BoxQpResult(np.full(n, np.nan), False, 0, "non_finite")
    unconstrained = _cholesky_solve(H.copy(), -g) if factor is None else _factor_solve(factor, -g)
    if unconstrained is not None and np.all(unconstrained > lb) and np.all(unconstrained < ub):
        # The common case in a control loop at cruise: no bound binds, one Cholesky solve is the answer.
        return BoxQpResult(unconstrained, True, 1, "unconstrained")
    scale = 1.0 / np.diag(H)
    x = np.clip(np.zeros(n), lb, ub)
    lower = upper = np.zeros(n, dtype=bool)
    for iteration in range(1, max_iter + 1):
        trial = x - scale * (H @ x + g) if iteration > 1 or np.any(x) else -scale * g
        new_lower, new_upper = trial <= lb, trial >= ub
        if iteration > 1 and np.array_equal(new_lower, lower) and np.array_equal(new_upper, upper):
            return BoxQpResult(x, True, iteration - 1, "pdas")
        lower, upper = new_lower, new_upper & ~new_lower
        # No bound in the guess: its answer is the unconstrained minimiser, solved (factor and all) above.
        solved = unconstrained if not (lower.any() or upper.any()) else _solve_free(H, g, lb, ub, lower, upper)
        if solved is None:
            break
        x = solved
    return _osqp_fallback(H, g, lb, ub)


def _solve_free(H: FloatArray, g: FloatArray, lb: FloatArray, ub: FloatArray, lower: npt.NDArray[np.bool_],
                upper: npt.NDArray[np.bool_]) -> FloatArray | None:
    """Bounds in the active sets held (some are), the free block solved by Cholesky; None if that block is
    not PD."""
    x = np.where(lower, lb, np.where(upper, ub, 0.0))
    free = ~(lower | upper)
    if not free.any():
        return x
    fixed = ~free
    rhs = -g[free] - H[np.ix_(free, fixed)] @ x[fixed]
    solved = _cholesky_solve(H[np.ix_(free, free)], rhs)
    if solved is None:
        return None
    x[free] = solved
    return x


def cholesky(M: FloatArray) -> FloatArray | None:
    """M's upper Cholesky factor by LAPACK's potrf directly (scipy's cho_factor wrapper doubled the cost at
    this size); None when M is not positive definite. M is left as it was."""
    factor, info = scipy.linalg.lapack.dpotrf(M, lower=0, clean=0)
    return np.asarray(factor) if info == 0 else None


def _cholesky_solve(M: FloatArray, rhs: FloatArray) -> FloatArray | None:
    """M^-1 rhs; None when M is not positive definite. M is overwritten."""
    factor, info = scipy.linalg.lapack.dpotrf(M, lower=0, clean=0, overwrite_a=1)
    if info != 0:
        return None
    return _factor_solve(factor, rhs)


def _factor_solve(factor: FloatArray | None, rhs: FloatArray) -> FloatArray | None:
    if factor is None:
        return None
    x, info = scipy.linalg.lapack.dpotrs(factor, rhs, lower=0)
    return np.asarray(x) if info == 0 else None


def _osqp_fallback(H: FloatArray, g: FloatArray, lb: FloatArray, ub: FloatArray) -> BoxQpResult:
    n = len(g)
    solver = osqp.OSQP()
    try:
        solver.setup(scipy.sparse.csc_matrix(np.triu(H)), g, scipy.sparse.identity(n, format="csc"), lb, ub,
                     verbose=False, eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)
    except (ValueError, osqp.OSQPException):  # H not positive semidefinite after all: no answer, say so
        return BoxQpResult(np.full(n, np.nan), False, 0, "osqp_setup")
    res = solver.solve(raise_error=False)
    ok = res.info.status_val in (1, 2) and res.x is not None and bool(np.all(np.isfinite(res.x)))
    x = np.clip(np.asarray(res.x, dtype=float), lb, ub) if ok else np.full(n, np.nan)
    return BoxQpResult(x, ok, int(res.info.iter), "osqp")
