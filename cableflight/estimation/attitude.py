"""The vehicle attitude along a recording: R_WB and the body rate at any time, from sampled Euler angles."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.frames import rotation_zyx

__all__ = ["AttitudeTrack"]

FloatArray = npt.NDArray[np.float64]

@dataclass(frozen=True, slots=True)
class AttitudeTrack:
    """Time-ordered samples (t_us, roll, pitch, yaw), B in W as Rz(yaw) Ry(pitch) Rx(roll)."""

    t_us: npt.NDArray[np.int64]
    roll: FloatArray
    pitch: FloatArray
    yaw: FloatArray  # unwrapped, so interpolation never crosses the +-pi seam the long way

    @classmethod
    def level(cls) -> AttitudeTrack:
        """B = W at all times (the indoor rig of the paper, where the world frame is the body frame)."""
        z = np.zeros(1)
        return cls(np.zeros(1, dtype=np.int64), z, z, z)

    @classmethod
    def from_samples(
        cls, t_us: npt.ArrayLike, roll: npt.ArrayLike, pitch: npt.ArrayLike, yaw: npt.ArrayLike
    ) -> AttitudeTrack:
        """Build from samples; yaw is unwrapped here."""
        return cls(
            np.asarray(t_us, dtype=np.int64),
            np.asarray(roll, dtype=float),
            np.asarray(pitch, dtype=float),
            np.unwrap(np.asarray(yaw, dtype=float)),
        )

    def rotation(self, t_us: npt.ArrayLike) -> FloatArray:
        """R_WB at the given time(s), linear in the Euler angles between samples, held at the ends."""
        if isinstance(t_us, int | float):
            return self._rotation_at(float(t_us))
        t = np.asarray(t_us, dtype=float)
        angles = (np.interp(t, self.t_us, a) for a in (self.roll, self.pitch, self.yaw))
        return rotation_zyx(*angles)

    def _rotation_at(self, t: float) -> FloatArray:
        """One time: a bisection and scalar trigonometry (the estimator asks twice per update)."""
        ts = self.t_us
        # Samples at or before t are those at or before floor(t) (the times are integers); searched with a
        # float, the int64 times would be cast whole to float64 first (2 us a lookup, 0.4 with an int).
        k = int(np.searchsorted(ts, math.floor(t) if math.isfinite(t) else t, side="right"))
        if k <= 0 or k >= ts.shape[0]:
            i = 0 if k <= 0 else ts.shape[0] - 1
            r, p, y = float(self.roll[i]), float(self.pitch[i]), float(self.yaw[i])
        else:
            w = (t - float(ts[k - 1])) / float(ts[k] - ts[k - 1])
            r, p, y = ((1 - w) * float(a[k - 1]) + w * float(a[k]) for a in (self.roll, self.pitch, self.yaw))
        cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
        return np.array([
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ])
