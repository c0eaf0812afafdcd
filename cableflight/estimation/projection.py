"""Where the load end of a cable along a direction in W appears to the camera, the vehicle posed at R_WB:
the inverse of Eq. 9-11, for the track's prediction and the estimate's pixel."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from cableflight.estimation.camera import CableGeometry

__all__ = ["EndProjection"]

FloatArray = npt.NDArray[np.float64]


class EndProjection:
    def __init__(self, geometry: CableGeometry) -> None:
        self.geometry = geometry
        self._p_C = geometry.p_B @ geometry.R_BC
        cam = geometry.camera
        self._focal, self._centre = np.array([cam.fx, cam.fy]), np.array([cam.cx, cam.cy])

    def in_camera(self, n_W: FloatArray, R_WB: FloatArray) -> FloatArray:
        """The load end in C for cable directions in W (rows), the vehicle posed at R_WB."""
        g = self.geometry
        # x_C = R_BC^T (l R_WB^T n_W - p_B) for every n_W, as rows.
        x_C: FloatArray = n_W @ (g.length_m * (R_WB @ g.R_BC)) - self._p_C
        return x_C

    def pinhole(self, x_C: FloatArray) -> FloatArray:
        """Undistorted pixels of points in C (one, or rows), as the smoother's pixels are."""
        out: FloatArray = x_C[..., :2] / x_C[..., 2:] * self._focal + self._centre
        return out

    def undistorted(self, n_W: FloatArray, R_WB: FloatArray) -> tuple[float, float]:
        """The load end's undistorted pixel (as the smoother's are); NaN behind the camera."""
        x_C = self.in_camera(n_W, R_WB)
        if not x_C[2] > 0.0:
            return math.nan, math.nan
        uv = self.pinhole(x_C)
        return float(uv[0]), float(uv[1])

    def distorted(self, n_W: FloatArray, R_WB: FloatArray) -> tuple[float, float] | None:
        """The load end's pixel as the sensor sees it; None behind the camera (no place to gate around)."""
        x_C = self.in_camera(n_W, R_WB)
        if not x_C[2] > 0.0:
            return None
        u, v = self.geometry.camera.project(x_C)
        return float(u), float(v)
