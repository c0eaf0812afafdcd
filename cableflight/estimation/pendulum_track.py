"""The cable as a pendulum hung along the thrust axis: where the load end will be seen next.

The detector's gate and rules compare each window's candidate ends with a prediction. The Bezier's value
follows the measurements, so a run of wrong ends (the cable's near part while the load end is quiet,
ground texture lined up past it) drags the prediction along within a few updates, and the rules then keep
choosing the wrong end. The pendulum does not follow them. A multirotor accelerates along its thrust axis
z_B: the pivot's acceleration is a_p = (T / m) z_B + g, so the load feels g - a_p = -(T / m) z_B whatever
the vehicle does (the cable's own pull on the vehicle acts along the cable and drops out of the load's
tangential motion). With the height held, T / m = g / (z_B . e_z), and

    n'' = -(g / (L cos tilt)) (I - n n^T) z_B - |n'|^2 n - c n'

for the unit cable vector n in W. The measured directions correct the state as an alpha-beta filter
does, with the innovation capped: a measurement that jumps moves the prediction by at most
position_gain x the cap per update, while the model carries the true swing on. Every correction capped
for lost_after updates in a row means the pendulum itself is wrong (started from a smoother that had
followed a wrong end, or a swing it does not model): it stops, and the caller starts it again.

Over outdoor seeds 1-172 (4 s each): both bounds (phi_L, theta_L, detection) on 147 -> 154 seeds,
theta_L mean 1.51 -> 1.37 deg (27, 50, 54, 58, 93, 100, 135, 140, 152 and 155 fixed; 56, 59, 98, 112 and
133 broken); indoor seeds 1-16 unchanged. The prediction's median error against the true end, outdoor
seed 40: 2.3 px (the Bezier) against 1.3 px. The gains are first choices from the filter's noise (0.3
deg per measurement, 1 m/s^2 unmodelled): a cap of 1 or 4 deg, alpha 0.1, beta 0.005 or no damping gave
152, 149, 152, 150 and 154 seeds. Losing lock after 40 capped updates: 156 (10, 20, 60, 80: 147, 150,
154, 155). On seeds 173-200, simulated after all this was chosen: 23 -> 27 of 28 (26 without the loss of
lock), theta_L mean 1.52 -> 1.27 deg; seeds 173-215 in all 34 -> 39 of 43. Since it starts at rest
(CableEstimator._start_pendulum) the swing it carries is what the corrections put into its rate, and
a run of wrong ends puts in a swing the load does not have: beta 0.001 instead of 0.002 gave 317
against 314 of seeds 1-350 (0.0005: 1-100 97 -> 95; 0.004: 97 -> 95), the largest phi_L 3.37 -> 1.61
deg, and on seeds 351-380, simulated after it was chosen, 26 of 30 either way (theta_L mean 1.432 ->
1.421).

Once settled it is also the estimate (CableEstimator._settled_pendulum), not only the prediction: the
Bezier, the paper's smoother, reads a swing into every jump between a wrong end and the load and
follows a run of wrong ends, while the pendulum moves by its capped correction. Outdoor, the 37 seeds of
1-380 that failed with the Bezier as the estimate: both bounds 0 -> 20; seeds 1-25 and the fresh
381-400 passed and still do, theta_L mean 1.02 -> 0.65 and 1.075 -> 0.707 deg; rate errors a half to a
third (docs/accuracy.md). A model, unlike the fitted curve, may be carried on where nothing is seen
(advance): a cable hanging still makes no events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.frames import GRAVITY_M_S2

__all__ = ["PendulumSettings", "PendulumTrack"]

FloatArray = npt.NDArray[np.float64]
Vec = tuple[float, float, float]  # a 3-vector as floats (see PendulumTrack)
# Integration step: the pendulum's period is seconds, the updates are milliseconds apart.
MAX_STEP_S = 0.005
# The thrust axis is never this close to horizontal in flight; it keeps 1 / cos tilt finite.
MIN_COS_TILT = 0.5
# A cable swinging 30 deg on 1 m peaks near 1.6 rad/s; a rate beyond this is the filter's, not the cable's.
MAX_RATE_RAD_S = 2.0


@dataclass(frozen=True, slots=True)
class PendulumSettings:
    """The model and the filter's gains (config [estimator] pendulum_*)."""

    length_m: float  # pivot to the load's centre
    position_gain: float  # alpha: the share of the innovation taken into the direction
    rate_gain: float  # beta: the share taken into the rate, per update period
    innovation_cap_rad: float
    damping_per_s: float  # air drag on the load, as a rate
    lost_after: int  # this many capped innovations in a row: the track has lost lock and stops (0: never)
    period_s: float  # the estimator's update period, the filter's nominal sample time


class PendulumTrack:
    """The cable direction in W and its rate, propagated by the pendulum and corrected by measurements.

    Three-vectors are kept as float tuples: each update takes a few steps of a few dozen products, which
    numpy's per-call overhead made 120 us of the estimator's 0.7 ms (outdoor seed 1).
    """

    def __init__(self, settings: PendulumSettings) -> None:
        self.settings = settings
        self._n: Vec | None = None
        self._n_dot: Vec = (0.0, 0.0, 0.0)
        self._t_us = 0  # the state's time
        self._corrected_us = 0  # when it was last started or corrected
        self._capped_in_a_row = 0
        self._corrections = 0

    @property
    def started(self) -> bool:
        """Whether the track holds a state to predict from."""
        return self._n is not None

    @property
    def corrections(self) -> int:
        """Measurements taken since the last start (0 when stopped)."""
        return self._corrections if self._n is not None else 0

    @property
    def corrected_us(self) -> int:
        """When the state was last started or corrected (carrying it on with advance() is neither)."""
        return self._corrected_us

    def start(self, t_us: int, n_W: FloatArray, n_W_dot: FloatArray) -> None:
        """Take the state: a direction and a rate (the estimator's choice of rate, the smoother's or
        none: CableEstimator._start_pendulum)."""
        n = _normalized(_vec(n_W))
        self._n, self._n_dot, self._t_us = n, _capped(_tangent(n, _vec(n_W_dot))), t_us
        self._corrected_us = t_us
        self._capped_in_a_row = 0
        self._corrections = 0

    def stop(self) -> None:
        """Forget the state (the cable is lost: the next track starts afresh)."""
        self._n = None

    def observe(self, t_us: int, n_W: FloatArray, z_B: FloatArray) -> None:
        """Propagate to a measurement's time and correct by its direction (z_B: the thrust axis in W)."""
        if self._n is None or t_us <= self._t_us:
            return
        s = self.settings
        n, n_dot = self._propagated(t_us, z_B)
        innovation = _tangent(n, _plus(_vec(n_W), -1.0, n))
        size = math.sqrt(_dot(innovation, innovation))
        if size > s.innovation_cap_rad:
            innovation = _scaled(innovation, s.innovation_cap_rad / size)
            self._capped_in_a_row += 1
            if 0 < s.lost_after <= self._capped_in_a_row:
                self.stop()
                return
        else:
            self._capped_in_a_row = 0
        self._corrections += 1
        n = _normalized(_plus(n, s.position_gain, innovation))
        n_dot = _capped(_tangent(n, _plus(n_dot, s.rate_gain / s.period_s, innovation)))
        self._n, self._n_dot, self._t_us = n, n_dot, t_us
        self._corrected_us = t_us

    def advance(self, t_us: int, z_B: FloatArray) -> None:
        """Carry the state on to t_us without a measurement, the thrust axis at z_B (a quiet cable: each
        later prediction then starts from here, along the thrust axis as it was, not from the last
        correction along today's)."""
        if self._n is None or t_us <= self._t_us:
            return
        self._n, self._n_dot = self._propagated(t_us, z_B)
        self._t_us = t_us

    def direction_at(self, t_us: int, z_B: FloatArray) -> FloatArray | None:
        """The cable direction predicted at t_us, or None before start."""
        if self._n is None:
            return None
        return np.array(self._propagated(t_us, z_B)[0])

    def state_at(self, t_us: int, z_B: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """The cable direction and its rate at t_us, carried on from the last correction, or None
        before start."""
        if self._n is None:
            return None
        n, n_dot = self._propagated(t_us, z_B)
        return np.array(n), np.array(n_dot)

    def _propagated(self, t_us: int, z_B: FloatArray) -> tuple[Vec, Vec]:
        """Semi-implicit Euler steps from the state's time to t_us, the thrust axis held at z_B.

        Written out in scalars: the vector helpers' calls cost more than the arithmetic here."""
        assert self._n is not None
        s = self.settings
        zx, zy, zz = float(z_B[0]), float(z_B[1]), float(z_B[2])
        k = -GRAVITY_M_S2 / (s.length_m * max(zz, MIN_COS_TILT))
        px, py, pz = k * zx, k * zy, k * zz  # the pull per unit length
        (nx, ny, nz), (vx, vy, vz) = self._n, self._n_dot
        c = s.damping_per_s
        remaining = max(t_us - self._t_us, 0) / 1e6
        while remaining > 0.0:
            h = min(MAX_STEP_S, remaining)
            along = nx * px + ny * py + nz * pz  # the pull's part along the cable: the tension takes it
            spin = vx * vx + vy * vy + vz * vz  # |n'|^2: what keeps n on the unit sphere
            vx += h * (px - along * nx - spin * nx - c * vx)
            vy += h * (py - along * ny - spin * ny - c * vy)
            vz += h * (pz - along * nz - spin * nz - c * vz)
            nx, ny, nz = nx + h * vx, ny + h * vy, nz + h * vz
            scale = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
            nx, ny, nz = nx * scale, ny * scale, nz * scale
            radial = nx * vx + ny * vy + nz * vz
            vx, vy, vz = vx - radial * nx, vy - radial * ny, vz - radial * nz
            remaining -= h
        return (nx, ny, nz), (vx, vy, vz)


def _vec(a: FloatArray) -> Vec:
    return float(a[0]), float(a[1]), float(a[2])


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _plus(a: Vec, k: float, b: Vec) -> Vec:
    """a + k b."""
    return a[0] + k * b[0], a[1] + k * b[1], a[2] + k * b[2]


def _scaled(a: Vec, k: float) -> Vec:
    return k * a[0], k * a[1], k * a[2]


def _normalized(a: Vec) -> Vec:
    return _scaled(a, 1.0 / math.sqrt(_dot(a, a)))


def _tangent(n: Vec, x: Vec) -> Vec:
    """x without its component along the unit vector n."""
    return _plus(x, -_dot(n, x), n)


def _capped(rate: Vec) -> Vec:
    size = math.sqrt(_dot(rate, rate))
    return _scaled(rate, MAX_RATE_RAD_S / size) if size > MAX_RATE_RAD_S else rate
