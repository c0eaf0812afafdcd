"""Renders what the downward camera sees: textured ground, the load and the cable, as log intensity.

Rays of every pixel are cast once through the (possibly distorted) pinhole; per render the ground is
ray-traced (a plane with a periodic multi-scale texture, so it moves in the image with the vehicle), then
the load (a sphere, drawn as a disc) and the cable (a thin cylinder, drawn as a segment whose width follows
1/depth, which is affine along the projected segment) are blended in with anti-aliased coverage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.estimation.camera import CameraModel

__all__ = ["CameraPose", "GroundTexture", "SceneRenderer"]

FloatArray = npt.NDArray[np.float64]

_NEAR_M = 0.03  # near clip: parts of the cable closer to the lens than this are out of focus and off-frame
_LOG_EPS = 1e-3  # dark level added before the log, as a photoreceptor's dark current does


class GroundTexture:
    """A periodic ground reflectance from filtered noise (1/f^beta spectrum), sampled bilinearly."""

    def __init__(self, rng: np.random.Generator, size_px: int, texel_m: float, beta: float,
                 mean: float, log_contrast: float) -> None:
        if size_px & (size_px - 1):
            raise ValueError(f"texture size must be a power of two, got {size_px}")
        noise = rng.normal(size=(size_px, size_px))
        f = np.fft.fftfreq(size_px)
        fr = np.hypot(f[:, None], f[None, :])
        fr[0, 0] = 1.0
        spectrum = np.fft.fft2(noise) / fr**beta
        spectrum[0, 0] = 0.0
        field = np.real(np.fft.ifft2(spectrum))
        field /= field.std()
        # Log-normal radiance: sunlit and shadowed ground spans a decade or more, which the sensor's
        # logarithmic pixels see as smooth large-scale gradients.
        self.reflectance = mean * np.exp(log_contrast * field)
        self._flat = self.reflectance.ravel()
        self.uniform = log_contrast == 0.0  # a plain surface: nothing to sample
        self.mean = mean
        self.texel_m = texel_m
        self.size_px = size_px

    def sample(self, x_m: FloatArray, y_m: FloatArray) -> FloatArray:
        """Reflectance at ground points (bilinear, wrapping)."""
        gx, gy = x_m / self.texel_m, y_m / self.texel_m
        x0, y0 = np.floor(gx), np.floor(gy)
        fx, fy = gx - x0, gy - y0
        mask = self.size_px - 1  # the size is a power of two, so wrapping is a bit mask
        ix0 = x0.astype(np.int64) & mask
        row0 = (y0.astype(np.int64) & mask) * self.size_px
        ix1 = (ix0 + 1) & mask
        row1 = (row0 + self.size_px) & (self.size_px * self.size_px - 1)
        tex = self._flat
        top = tex[row0 + ix0] * (1 - fx) + tex[row0 + ix1] * fx
        bottom = tex[row1 + ix0] * (1 - fx) + tex[row1 + ix1] * fx
        out: FloatArray = top * (1 - fy) + bottom * fy
        return out


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Camera centre in W and R_WC."""

    centre_W: FloatArray
    R_WC: FloatArray

    def to_camera(self, X_W: FloatArray) -> FloatArray:
        """World points (..., 3) in the camera frame."""
        out: FloatArray = (X_W - self.centre_W) @ self.R_WC
        return out


class SceneRenderer:
    """Log-intensity images of the ground plane z = ground_z_m, a spherical load and the cable."""

    def __init__(self, camera: CameraModel, ground: GroundTexture, ground_z_m: float,
                 cable_reflectance: float, load_reflectance: float) -> None:
        self.camera = camera
        self.ground = ground
        self.ground_z_m = ground_z_m
        self.cable_reflectance = cable_reflectance
        self.load_reflectance = load_reflectance
        xs, ys = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
        ux, uy = camera.undistort(xs, ys)
        self._rays_C = np.stack(
            [(ux - camera.cx) / camera.fx, (uy - camera.cy) / camera.fy, np.ones_like(ux)], axis=-1
        ).reshape(-1, 3)
        self._xs, self._ys = xs, ys
        self._cached: tuple[tuple[float, ...], FloatArray] | None = None

    def ground_image(self, pose: CameraPose) -> FloatArray:
        """Linear intensity of the ground (and a bright sky where rays point up), shape (H, W)."""
        key = (*pose.centre_W.tolist(), *pose.R_WC.ravel().tolist())
        if self._cached is not None and self._cached[0] == key:
            return self._cached[1].copy()  # a still camera (the indoor rig) sees a still floor
        img = self._trace_ground(pose)
        self._cached = (key, img)
        return img.copy()

    def _trace_ground(self, pose: CameraPose) -> FloatArray:
        d = self._rays_C @ pose.R_WC.T
        c = pose.centre_W
        down = d[:, 2] < -1e-6
        lam = np.where(down, (self.ground_z_m - c[2]) / np.where(down, d[:, 2], -1.0), 0.0)
        if self.ground.uniform:
            img = np.where(down, self.ground.mean, 1.0)
            return img.reshape(self.camera.height, self.camera.width)
        gx, gy = c[0] + lam * d[:, 0], c[1] + lam * d[:, 1]
        img = np.where(down, self.ground.sample(gx, gy), 1.0)
        return img.reshape(self.camera.height, self.camera.width)

    def render(self, pose: CameraPose, pivot_W: FloatArray, n_W: FloatArray, length_m: float,
               diameter_m: float, load_radius_m: float, with_cable: bool = True) -> FloatArray:
        """Log intensity of the whole frame with the load and cable (or the ground alone), shape (H, W)."""
        img = self.ground_image(pose)
        if not with_cable:
            return np.log(img + _LOG_EPS)
        if load_radius_m > 0:
            centre_C = pose.to_camera(pivot_W + (length_m + load_radius_m) * n_W)
            self._draw_disc(img, centre_C, load_radius_m, self.load_reflectance)
        top_C = pose.to_camera(pivot_W)
        end_C = pose.to_camera(pivot_W + length_m * n_W)
        self._draw_segment(img, top_C, end_C, diameter_m, self.cable_reflectance)
        out: FloatArray = np.log(img + _LOG_EPS)
        return out

    def _box(self, u: FloatArray, v: FloatArray, margin: float) -> tuple[slice, slice] | None:
        cam = self.camera
        x0, x1 = int(max(np.floor(u.min() - margin), 0)), int(min(np.ceil(u.max() + margin), cam.width - 1))
        y0, y1 = int(max(np.floor(v.min() - margin), 0)), int(min(np.ceil(v.max() + margin), cam.height - 1))
        if x0 > x1 or y0 > y1:
            return None
        return slice(y0, y1 + 1), slice(x0, x1 + 1)

    def _draw_disc(self, img: FloatArray, centre_C: FloatArray, radius_m: float, value: float) -> None:
        if centre_C[2] <= _NEAR_M + radius_m:
            return
        u, v = self.camera.project(centre_C)
        r_px = self.camera.fx * radius_m / math.sqrt(max(float(centre_C @ centre_C) - radius_m**2, 1e-9))
        box = self._box(np.array([u]), np.array([v]), r_px + 2)
        if box is None:
            return
        dist = np.hypot(self._xs[box] - u, self._ys[box] - v)
        cover = np.clip(r_px - dist + 0.5, 0.0, 1.0)
        img[box] = img[box] * (1 - cover) + value * cover

    def _draw_segment(self, img: FloatArray, a_C: FloatArray, b_C: FloatArray, diameter_m: float,
                      value: float) -> None:
        if a_C[2] < _NEAR_M and b_C[2] < _NEAR_M:
            return
        if a_C[2] < _NEAR_M:
            a_C = a_C + (b_C - a_C) * (_NEAR_M - a_C[2]) / (b_C[2] - a_C[2])
        elif b_C[2] < _NEAR_M:
            b_C = b_C + (a_C - b_C) * (_NEAR_M - b_C[2]) / (a_C[2] - b_C[2])
        ends = np.stack([a_C, b_C])
        u, v = self.camera.project(ends)
        inv_z = 1.0 / ends[:, 2]
        w_max = self.camera.fx * diameter_m * float(inv_z.max())
        box = self._box(u, v, w_max / 2 + 2)
        if box is None:
            return
        px, py = self._xs[box], self._ys[box]
        du, dv = u[1] - u[0], v[1] - v[0]
        seg2 = du * du + dv * dv
        s = np.clip(((px - u[0]) * du + (py - v[0]) * dv) / max(seg2, 1e-12), 0.0, 1.0)
        dist = np.hypot(px - (u[0] + s * du), py - (v[0] + s * dv))
        width = self.camera.fx * diameter_m * (inv_z[0] + s * (inv_z[1] - inv_z[0]))
        # A line thinner than a pixel darkens it in proportion to the area it covers.
        cover = np.minimum(width, 1.0) * np.clip(np.maximum(width, 1.0) / 2 - dist + 0.5, 0.0, 1.0)
        img[box] = img[box] * (1 - cover) + value * cover
