"""Section IV-C: a Bezier curve through the last N lower-end measurements, fitted by OSQP (Eq. 6-8).

Time is mapped to tau in [0, 1] over [oldest measurement, now], so the estimate is the curve's end point
c_n and its rate n (c_n - c_{n-1}) / span: no extrapolation past the curve. The velocity and acceleration
bounds of Eq. 8 are linear in the control points with a constant matrix; only their bounds scale with the
span, and only P and q change with the data, so one OSQP problem is set up once and updated in place,
warm-started from the previous solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import osqp
from scipy.linalg import lapack
from scipy.sparse import csc_matrix, kron
from scipy.special import comb

__all__ = ["BezierFit", "BezierSettings", "BezierSmoother", "bernstein_matrix", "difference_matrices"]

FloatArray = npt.NDArray[np.float64]
# Two reweighting passes: one leaves a stray detection half its pull (outdoor theta_L 1.8 -> 2.8 deg).
IRLS_PASSES = 2


@dataclass(frozen=True, slots=True)
class BezierSettings:
    """Order n, weight half-life and the image-plane bounds of Eq. 8."""

    order: int
    half_life_s: float
    max_speed_px_s: float
    max_accel_px_s2: float
    huber_px: float = 0.0  # 0: plain least squares, as Eq. 7


@dataclass(frozen=True, slots=True)
class BezierFit:
    """The curve's value and rate at tau = 1 (now), and the solver's status."""

    u: float
    v: float
    u_dot: float
    v_dot: float
    control_points: FloatArray  # (n + 1, 2)
    status: str


def bernstein_matrix(tau: FloatArray, order: int) -> FloatArray:
    """b_{i,n}(tau) for every tau (rows) and i = 0..n (columns)."""
    i = np.arange(order + 1)
    coeff = comb(order, i)
    out: FloatArray = coeff * tau[:, None] ** i * (1.0 - tau[:, None]) ** (order - i)
    return out


def _monomial_to_bernstein(order: int) -> FloatArray:
    """M with [1, tau, .., tau^n] @ M = [b_0n(tau), .., b_nn(tau)]: M[k, i] = (-1)^(k-i) C(n, k) C(k, i)."""
    k, i = np.meshgrid(np.arange(order + 1), np.arange(order + 1), indexing="ij")
    out: FloatArray = np.where(k >= i, (-1.0) ** (k - i) * comb(order, k) * comb(k, i), 0.0)
    return out


def difference_matrices(order: int) -> tuple[FloatArray, FloatArray]:
    """First and second forward differences of the n + 1 control points (rows n and n - 1)."""
    eye = np.eye(order + 1)
    d1 = eye[1:] - eye[:-1]
    d2 = d1[1:] - d1[:-1]
    return d1, d2


class BezierSmoother:
    """Fits the constrained curve of Eq. 7-8 to the last N measurements; one OSQP problem, updated in place."""

    def __init__(self, settings: BezierSettings) -> None:
        self.settings = settings
        n = settings.order
        d1, d2 = difference_matrices(n)
        self._rows_v, self._rows_a = d1.shape[0], d2.shape[0]
        self._D = np.vstack([d1, d2])
        self._A = csc_matrix(kron(np.eye(2), self._D))
        self._warm: FloatArray | None = None
        self._solver: osqp.OSQP | None = None
        self._nvar = 2 * (n + 1)
        self._to_bernstein = _monomial_to_bernstein(n)
        self._per_half_life_us = 1.0 / (1e6 * settings.half_life_s)
        self._upper = np.tril_indices(self._nvar)  # of P^T: P's upper triangle in CSC order
        self._P = np.zeros((self._nvar, self._nvar))
        # Eq. 8's bounds per difference row, before scaling by the span (speed rows, then acceleration).
        rows = self._rows_v + self._rows_a
        self._speed_rows = (np.arange(rows) < self._rows_v).astype(np.float64)[:, None]
        self._accel_rows = 1.0 - self._speed_rows

    def problem(
        self, t_us: npt.NDArray[np.int64], uv: FloatArray, t_now_us: int, quality: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray, float, FloatArray]:
        """Bernstein rows B, weights w, measurements (N, 2) centred on the origin, span in s, the origin."""
        t = t_us.astype(np.float64)
        span_us = float(t_now_us - t[0])
        tau = (t - t[0]) / span_us
        w = np.exp2((t - t_now_us) * self._per_half_life_us)
        if quality is not None:
            w = w * quality
        origin = uv[-1].copy()  # centring keeps OSQP's tolerances meaningful in pixels
        # tau's powers by repeated products, then the constant change of basis: a float power per element,
        # or np.vander, costs several times more at N = 100.
        powers = np.empty((tau.shape[0], self.settings.order + 1))
        powers[:, 0] = 1.0
        for k in range(1, powers.shape[1]):
            np.multiply(powers[:, k - 1], tau, out=powers[:, k])
        B = powers @ self._to_bernstein
        return B, w, uv - origin, span_us / 1e6, origin

    def fit(
        self, t_us: npt.NDArray[np.int64], uv: FloatArray, t_now_us: int, quality: FloatArray | None = None
    ) -> BezierFit:
        """Solve Eq. 7 subject to Eq. 8 over measurements (t_us, uv) and evaluate the curve at t_now_us.

        Eq. 7's weights favour recent measurements; `quality` (0..1 per measurement) scales them further.
        """
        n = self.settings.order
        if t_us.shape[0] <= n:
            raise ValueError(f"need more than {n} measurements, have {t_us.shape[0]}")
        if t_now_us <= int(t_us[0]):
            raise ValueError("t_now_us must be later than the oldest measurement")
        B, w, centred, span_s, origin = self.problem(t_us, uv, t_now_us, quality)
        w = self._robust_weights(B, w, centred)
        WB = w[:, None] * B
        H = B.T @ WB  # u and v share the Bernstein rows and weights
        rhs = WB.T @ centred
        bound = self._bounds(span_s)
        cp_centred = self._unconstrained(H, rhs, bound)
        status = "solved (bounds inactive)"
        if cp_centred is None:
            k = n + 1
            P = self._P
            P[:k, :k] = P[k:, k:] = 2.0 * H
            x, status = self._solve(P, (-2.0 * rhs).T.ravel(), bound)
            cp_centred = x.reshape(2, k).T
        cp = cp_centred + origin
        rate = n * (cp[-1] - cp[-2]) / span_s
        return BezierFit(float(cp[-1, 0]), float(cp[-1, 1]), float(rate[0]), float(rate[1]), cp, status)

    def _robust_weights(self, B: FloatArray, w: FloatArray, centred: FloatArray) -> FloatArray:
        """Eq. 7's weights times Huber weights from a first least-squares fit (IRLS).

        A detection pulled along the line by texture on the ground sits tens of pixels off the curve;
        Huber weights keep its pull to that of a detection huber_px away, while ordinary scatter of a
        few pixels keeps full weight.
        """
        c = self.settings.huber_px
        if c <= 0:
            return w
        for _ in range(IRLS_PASSES):
            WB = w[:, None] * B
            cp = _solve_spd(B.T @ WB, WB.T @ centred)
            if cp is None:
                return w
            residual = B @ cp - centred
            r = np.hypot(residual[:, 0], residual[:, 1])
            w = w * np.minimum(1.0, c / np.maximum(r, 1e-12))
        return w

    def _unconstrained(self, H: FloatArray, rhs: FloatArray, bound: FloatArray) -> FloatArray | None:
        """The least-squares control points if they already satisfy Eq. 8, else None.

        The QP is convex, so an unconstrained minimiser that is feasible is the constrained optimum too;
        OSQP is needed only when a bound binds (then it starts from this point). A 4x4 solve costs a
        fraction of an OSQP call, and with the cable swinging normally no bound binds.
        """
        cp = _solve_spd(H, rhs)
        if cp is None:
            return None
        self._warm = cp.T.ravel()
        # Rows of (D cp) against the bound's rows: u's differences, then v's, as OSQP's constraint vector.
        return cp if bool((np.abs(self._D @ cp) <= bound.reshape(2, -1).T).all()) else None

    def _bounds(self, span_s: float) -> FloatArray:
        s = self.settings
        n = s.order
        dv = s.max_speed_px_s * span_s / n
        da = s.max_accel_px_s2 * span_s**2 / (n * (n - 1))
        one_axis = dv * self._speed_rows + da * self._accel_rows
        return np.concatenate([one_axis, one_axis]).ravel()

    def _solve(self, P: FloatArray, q: FloatArray, bound: FloatArray) -> tuple[FloatArray, str]:
        Px = P.T[self._upper]
        if self._solver is None:
            self._solver = osqp.OSQP()
            # A dense upper-triangular pattern, so later updates keep the same sparsity.
            P_sparse = csc_matrix(np.triu(np.ones_like(P)))
            P_sparse.data = Px
            self._solver.setup(
                P_sparse, q, self._A, -bound, bound,
                verbose=False, polishing=False, eps_abs=1e-4, eps_rel=1e-5, max_iter=4000,
            )
        else:
            self._solver.update(Px=Px, q=q, l=-bound, u=bound)
        if self._warm is not None:
            self._solver.warm_start(x=self._warm)
        result = self._solver.solve(raise_error=False)  # the status is checked here, not raised
        status = str(result.info.status)
        x = np.asarray(result.x, dtype=np.float64)
        if x.shape != (self._nvar,) or not np.all(np.isfinite(x)):
            raise FloatingPointError(f"Bezier QP failed: {status}")
        return x, status


def _solve_spd(H: FloatArray, rhs: FloatArray) -> FloatArray | None:
    """H x = rhs for the normal equations' symmetric positive definite H (Cholesky, LAPACK's dposv),
    or None when H is singular or the result not finite. A quarter of np.linalg.solve's call overhead,
    which is most of the time for a 4x4 system."""
    _, x, info = lapack.dposv(H, rhs)
    if info != 0 or not np.isfinite(x).all():
        return None
    out: FloatArray = x
    return out
