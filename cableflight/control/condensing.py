"""The condensed RTI's machinery: the dynamics' linearisation into standing buffers, the condensing of the
states out of the QP, and one preparation (what of the QP does not depend on the measured state).

Kept apart from the back-ends (nmpc.py): these are arrays and products, no solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import numpy.typing as npt

from cableflight.control.model import NU, NX
from cableflight.control.ocp import Ocp

__all__ = ["Condenser", "LinearisationBuffers", "RtiPreparation"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class RtiPreparation:
    """An RTI preparation: the linearisation point, and the condensed QP but for x_init and the references.
    Its arrays are views into the back-end's buffers, valid until its next preparation."""

    X: FloatArray  # states (N+1, 13) and inputs (N, 4) linearised at
    U: FloatArray
    tension_N: float
    elapsed_s: float  # the shift it was prepared for
    free: FloatArray  # X_k plus the free response from dx_0 = 0 (N+1, 13)
    initial: FloatArray  # Phi_k, the response to dx_0 (N+1, 13, 13)
    gamma: FloatArray  # the response to du (N+1, 13, 4N)
    H: FloatArray
    factor: FloatArray | None  # H's upper Cholesky factor (None: H is not positive definite)
    weighted: FloatArray  # sqrt(Qbar) Gamma over stages 1..N-1 (13 (N-1), 4N; stage 0 is pinned)
    last_P: FloatArray  # (4N, 13): Gamma_N' P, the gradient from the terminal error

    def fits(self, tension_N: float, elapsed_s: float, dt_s: float) -> bool:
        """A solve may use it if it comes within a quarter interval of the time prepared for (the shift
        is then the same guess to within that), at the same tension."""
        return (abs(elapsed_s - self.elapsed_s) <= 0.25 * dt_s
                and abs(tension_N - self.tension_N) <= 1e-3 * max(abs(self.tension_N), 1.0))


class LinearisationBuffers:
    """Calls the linearisation through CasADi's buffer interface, straight into preallocated numpy arrays.

    An ordinary call converts each DM result to numpy, which cost 120 us for the Jacobians at N = 20 (more
    than computing them); the buffer call costs 4 us.
    """

    def __init__(self, function: ca.Function, ocp: Ocp) -> None:
        N = ocp.N
        # CasADi reads and writes column-major: a (13, N) matrix is numpy's (N, 13), and the (13, 13 N)
        # matrix [A_0 .. A_N-1] lands as the rows of each A_k^T.
        self._X: FloatArray = np.zeros((N, NX))
        self._U: FloatArray = np.zeros((N, NU))
        self._t: FloatArray = np.zeros(1)
        self._F, self._At, self._Bt = np.zeros((N, NX)), np.zeros((N, NX, NX)), np.zeros((N, NU, NX))
        self._buffer, self._trigger = function.buffer()
        # CasADi's type stubs declare a size argument that the binding does not take: it reads the size from
        # the buffer itself.
        for i, arr in enumerate((self._X, self._U, self._t)):
            self._buffer.set_arg(i, arr.data)  # type: ignore[call-arg]
        for i, out in enumerate((self._F, self._At, self._Bt)):
            self._buffer.set_res(i, out.data)  # type: ignore[call-arg]

    def __call__(self, X: FloatArray, U: FloatArray, tension_N: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """F_k (N, 13), A_k (N, 13, 13), B_k (N, 13, 4) at the stages (x_k, u_k), k < N: views into the
        buffers, valid until the next call (the condensing copies them where it needs them)."""
        self._X[:] = X
        self._U[:] = U
        self._t[0] = tension_N
        self._trigger()
        return self._F, self._At.transpose(0, 2, 1), self._Bt.transpose(0, 2, 1)


class Condenser:
    """The states eliminated from dx_{k+1} = A_k dx_k + B_k du_k + gap_k: dx_k = R_k [1; dx_0; du].

    R_k (13, 1+13+4N): column 0 is the free response (dx_0 = 0, du = 0), the next 13 Phi_k (the response
    to dx_0), the rest Gamma_k. Kept apart, dx_0 can come after the condensing (RTI's feedback phase). The
    gap rides in an augmented 14th state that is always 1 in column 0, so each stage is one product over the
    columns that can be non-zero (stage k depends only on the inputs before k); all B_k blocks are placed in
    one scatter, and entries never written stay zero from call to call.
    """

    def __init__(self, N: int) -> None:
        self.N = N
        self._aug = np.zeros((N, NX + 1, NX + 1))
        self._aug[:, NX, NX] = 1.0
        self._out = np.zeros((N + 1, NX + 1, 1 + NX + NU * N))
        self._out[:, NX, 0] = 1.0
        self._out[0, :NX, 1 : 1 + NX] = np.eye(NX)
        k = np.arange(N)
        self._b_index = (k[:, None, None] + 1, np.arange(NX)[None, :, None],
                         1 + NX + NU * k[:, None, None] + np.arange(NU))

    def __call__(self, A: FloatArray, B: FloatArray, gaps: FloatArray) -> FloatArray:
        """R_k for k = 0..N, shape (N+1, 13, 1+13+4N), a view valid until the next call."""
        aug, out = self._aug, self._out
        aug[:, :NX, :NX] = A
        aug[:, :NX, NX] = gaps
        out[self._b_index] = B
        for k in range(self.N):
            cols = 1 + NX + NU * k
            np.matmul(aug[k], out[k, :, :cols], out=out[k + 1, :, :cols])
        return out[:, :NX, :]
