"""Camera geometry of Eq. 9-13: pixel of the cable's lower end -> cable unit vector and its rate in B.

h(u, v) has a closed form: with the ray r = ((u - cx)/fx, (v - cy)/fy, 1) and p the camera centre relative to
the attachment point in B, Eq. 10 reads |z R_BC r + p| = l, a quadratic a z^2 + 2 b z + c = 0 in z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from cableflight.config import Config

__all__ = ["CableGeometry", "CameraModel"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CameraModel:
    """Pinhole intrinsics with optional OpenCV plumb-bob distortion (k1, k2, p1, p2, k3)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, float, float, float, float] | None = None

    def project(self, X_C: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Points in C (..., 3) with z > 0 -> pixel coordinates (u, v), distortion applied."""
        X = np.asarray(X_C, dtype=float)
        x, y = X[..., 0] / X[..., 2], X[..., 1] / X[..., 2]
        x, y = self._distort(x, y)
        return self.fx * x + self.cx, self.fy * y + self.cy

    def _distort(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        if self.distortion is None:
            return x, y
        k1, k2, p1, p2, k3 = self.distortion
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd

    def distort_pixel(self, u: npt.ArrayLike, v: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Ideal pinhole pixel -> the pixel the real lens shows (the inverse of undistort)."""
        x = (np.asarray(u, dtype=float) - self.cx) / self.fx
        y = (np.asarray(v, dtype=float) - self.cy) / self.fy
        xd, yd = self._distort(x, y)
        return self.fx * xd + self.cx, self.fy * yd + self.cy

    def undistort(self, u: npt.ArrayLike, v: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Pixel -> the pixel an ideal pinhole would have seen (fixed-point iteration, as OpenCV does)."""
        ud, vd = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
        if self.distortion is None:
            return ud, vd
        xd, yd = (ud - self.cx) / self.fx, (vd - self.cy) / self.fy
        x, y = xd.copy(), yd.copy()
        for _ in range(20):
            ex, ey = self._distort(x, y)
            x, y = x - (ex - xd), y - (ey - yd)
        return self.fx * x + self.cx, self.fy * y + self.cy


@dataclass(frozen=True, slots=True)
class CableGeometry:
    """The taut-cable constraint linking a pixel of the lower end to the cable direction in B."""

    camera: CameraModel
    R_BC: FloatArray
    p_B: FloatArray  # camera centre minus attachment point, in B
    length_m: float
    # R_BC and p_B as floats, for the per-update path in scalar arithmetic (see _depth_terms).
    _R: tuple[tuple[float, float, float], ...] = field(init=False, repr=False, compare=False)
    _p: tuple[float, float, float] = field(init=False, repr=False, compare=False)
    _Rp: tuple[float, float, float] = field(init=False, repr=False, compare=False)  # (R_BC column k) . p_B

    def __post_init__(self) -> None:
        R = np.asarray(self.R_BC, dtype=float)
        object.__setattr__(self, "_R", tuple(tuple(float(x) for x in row) for row in R))
        object.__setattr__(self, "_p", tuple(float(x) for x in self.p_B))
        object.__setattr__(self, "_Rp", tuple(float(x) for x in R.T @ self.p_B))

    @classmethod
    def from_config(cls, config: Config, length_m: float | None = None) -> CableGeometry:
        """Build from [camera], [mount] and [cable]: the sphere is at the seen end (length + end offset)."""
        cam = config.camera
        model = CameraModel(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, cam.distortion)
        p = np.asarray(config.mount.t_BC, dtype=float) - np.asarray(config.cable.attach_B, dtype=float)
        length = config.cable.length_m + config.cable.end_offset_m if length_m is None else length_m
        return cls(model, np.asarray(config.mount.R_BC, dtype=float), p, length)

    def ray(self, u: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """Eq. 9 with z = 1: the ray in C through an (undistorted) pixel, shape (..., 3)."""
        uu, vv = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
        cam = self.camera
        return np.stack([(uu - cam.cx) / cam.fx, (vv - cam.cy) / cam.fy, np.ones_like(uu)], axis=-1)

    def depth(self, u: npt.ArrayLike, v: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """h(u, v) of Eq. 10 and its partial derivatives dh/du, dh/dv (NaN where the ray misses the sphere)."""
        r = self.ray(u, v)
        Rr = r @ self.R_BC.T
        a = np.einsum("...i,...i->...", r, r)
        b = Rr @ self.p_B
        c = float(self.p_B @ self.p_B) - self.length_m**2
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            z = (-b + np.sqrt(disc)) / a
        cam = self.camera
        # Implicit differentiation of F(z, u, v) = a z^2 + 2 b z + c = 0.
        dF_dz = 2.0 * (a * z + b)
        da_du, da_dv = 2.0 * r[..., 0] / cam.fx, 2.0 * r[..., 1] / cam.fy
        db_du, db_dv = float(self.R_BC[:, 0] @ self.p_B) / cam.fx, float(self.R_BC[:, 1] @ self.p_B) / cam.fy
        with np.errstate(invalid="ignore", divide="ignore"):
            h_u = -(z * z * da_du + 2.0 * z * db_du) / dF_dz
            h_v = -(z * z * da_dv + 2.0 * z * db_dv) / dF_dz
        return z, h_u, h_v

    def cable_in_body(
        self, u: npt.ArrayLike, v: npt.ArrayLike, u_dot: npt.ArrayLike, v_dot: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Eq. 11 and 13: (n_B, n_B_dot) from the lower end's pixel and pixel rate."""
        z, h_u, h_v = self.depth(u, v)
        r = self.ray(u, v)
        cam = self.camera
        ud, vd = np.asarray(u_dot, dtype=float), np.asarray(v_dot, dtype=float)
        z_dot = h_u * ud + h_v * vd
        r_dot = np.stack([ud / cam.fx, vd / cam.fy, np.zeros_like(ud)], axis=-1)
        x_C = z[..., None] * r
        x_C_dot = z_dot[..., None] * r + z[..., None] * r_dot
        n_B = (x_C @ self.R_BC.T + self.p_B) / self.length_m
        n_B_dot = (x_C_dot @ self.R_BC.T) / self.length_m
        return n_B, n_B_dot

    def _depth_terms(self, u: float, v: float) -> tuple[float, float, float, float, float]:
        """For one pixel: the ray's (rx, ry), the quadratic's a and b, and z = h(u, v) (NaN where the
        ray misses the sphere), in scalar arithmetic."""
        cam, (Rp0, Rp1, Rp2), (p0, p1, p2) = self.camera, self._Rp, self._p
        rx, ry = (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy
        a = rx * rx + ry * ry + 1.0
        b = Rp0 * rx + Rp1 * ry + Rp2  # (R_BC r) . p_B
        disc = b * b - a * (p0 * p0 + p1 * p1 + p2 * p2 - self.length_m**2)
        z = (-b + math.sqrt(disc)) / a if disc >= 0.0 else math.nan
        return rx, ry, a, b, z

    def depth_at(self, u: float, v: float) -> float:
        """h(u, v) for one pixel in scalar arithmetic (NaN where the ray misses the sphere)."""
        return self._depth_terms(u, v)[4]

    def cable_in_body_at(self, u: float, v: float, u_dot: float, v_dot: float) -> tuple[FloatArray, FloatArray]:
        """cable_in_body for one pixel, in scalar arithmetic (the per-update path; numpy's per-call
        overhead dominates for a single point). Same equations, checked against it in the tests."""
        rx, ry, a, b, z = self._depth_terms(u, v)
        if math.isnan(z):
            nan = np.full(3, np.nan)
            return nan, nan
        cam, R, L = self.camera, self._R, self.length_m
        dF_dz = 2.0 * (a * z + b)
        h_u = -(z * z * 2.0 * rx + 2.0 * z * self._Rp[0]) / (cam.fx * dF_dz)
        h_v = -(z * z * 2.0 * ry + 2.0 * z * self._Rp[1]) / (cam.fy * dF_dz)
        z_dot = h_u * u_dot + h_v * v_dot
        x = (z * rx, z * ry, z)  # x_C
        xd = (z_dot * rx + z * u_dot / cam.fx, z_dot * ry + z * v_dot / cam.fy, z_dot)  # its rate
        n_B = [(r[0] * x[0] + r[1] * x[1] + r[2] * x[2] + pk) / L for r, pk in zip(R, self._p, strict=True)]
        n_B_dot = [(r[0] * xd[0] + r[1] * xd[1] + r[2] * xd[2]) / L for r in R]
        return np.array(n_B), np.array(n_B_dot)

    def attach_pixel_homogeneous(self) -> FloatArray:
        """The attachment point projected to the image in homogeneous form (its z says in front or behind)."""
        A_C = self.R_BC.T @ (-self.p_B)
        cam = self.camera
        return np.array([cam.fx * A_C[0] + cam.cx * A_C[2], cam.fy * A_C[1] + cam.cy * A_C[2], A_C[2]])
