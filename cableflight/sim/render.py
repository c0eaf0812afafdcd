"""Renders what the downward camera sees: textured ground, the load and the cable, as log intensity.

Rays of every pixel are cast once through the (possibly distorted) pinhole; per render the ground is
ray-traced (a plane with a periodic multi-scale texture, so it moves in the image with the vehicle), then
the load (a sphere, drawn as a disc) and the cable (a thin cylinder, drawn as a segment whose width follows
1/depth, which is affine along the projected segment) are blended in with anti-aliased coverage. Under
a sun (sunlight.py) the ground is shaded where the vehicle, the cable and the load hide it.

Over a plain ground without a sun, every pixel that sees the ground sees the same: the frame changes only
where the cable and the load are, and were. `render_still` draws them on a standing canvas and says
where it drew, so a live camera takes the log and steps its pixels there alone (the full frame, ray-traced,
logged and thresholded 200 times a second, was most of a core of the dry run's two).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.estimation.camera import CameraModel
from cableflight.sim.sunlight import Casters, Sunlight

__all__ = ["LOG_EPS", "CameraPose", "GroundTexture", "SceneRenderer", "noise_field"]

FloatArray = npt.NDArray[np.float64]

_NEAR_M = 0.03  # near clip: parts of the cable closer to the lens than this are out of focus and off-frame
LOG_EPS = 1e-3  # dark level added before the log, as a photoreceptor's dark current does
# The vehicle casting its shadow: a sphere about the camera of a 450-650 mm quad's half span.
VEHICLE_RADIUS_M = 0.3


def noise_field(rng: np.random.Generator, size_px: int, beta: float) -> FloatArray:
    """Periodic noise of unit spread whose amplitude spectrum falls as 1/f^beta."""
    noise = rng.normal(size=(size_px, size_px))
    f = np.fft.fftfreq(size_px)
    fr = np.hypot(f[:, None], f[None, :])
    fr[0, 0] = 1.0
    spectrum = np.fft.fft2(noise) / fr**beta
    spectrum[0, 0] = 0.0
    field: FloatArray = np.real(np.fft.ifft2(spectrum))
    field /= field.std()
    return field


class GroundTexture:
    """A periodic ground reflectance (square, a power of two texels a side), sampled bilinearly."""

    def __init__(self, reflectance: FloatArray, texel_m: float) -> None:
        size_px = reflectance.shape[0]
        if reflectance.shape != (size_px, size_px) or size_px & (size_px - 1):
            raise ValueError(f"a ground texture is square, a power of two a side, got {reflectance.shape}")
        self.reflectance = np.ascontiguousarray(reflectance, dtype=np.float64)
        self._flat = self.reflectance.ravel()  # a view: lines painted on the reflectance show in samples
        self.uniform = bool(np.ptp(self.reflectance) == 0.0)  # a plain surface: nothing to sample
        self.mean = float(self.reflectance.mean())
        self.texel_m = texel_m
        self.size_px = size_px

    @classmethod
    def noise(cls, rng: np.random.Generator, size_px: int, texel_m: float, beta: float, mean: float,
              log_contrast: float) -> GroundTexture:
        """Filtered noise with a 1/f^beta amplitude spectrum. Log-normal radiance: sunlit and shadowed
        ground spans a decade or more, which the sensor's logarithmic pixels see as smooth gradients."""
        if size_px & (size_px - 1):
            raise ValueError(f"texture size must be a power of two, got {size_px}")
        return cls(mean * np.exp(log_contrast * noise_field(rng, size_px, beta)), texel_m)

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


@dataclass(frozen=True, slots=True)
class _Ground:
    """One pose's traced ground: its image, which pixels see it, and the ground points they see (W)."""

    image: FloatArray
    down: npt.NDArray[np.bool_]
    x_m: FloatArray
    y_m: FloatArray


class SceneRenderer:
    """Log-intensity images of the ground plane z = ground_z_m, a spherical load and the cable."""

    def __init__(self, camera: CameraModel, ground: GroundTexture, ground_z_m: float,
                 cable_reflectance: float, load_reflectance: float, sun: Sunlight | None = None,
                 vehicle_radius_m: float = VEHICLE_RADIUS_M) -> None:
        self.camera = camera
        self.ground = ground
        self.ground_z_m = ground_z_m
        self.cable_reflectance = cable_reflectance
        self.load_reflectance = load_reflectance
        self.sun = sun
        self.vehicle_radius_m = vehicle_radius_m
        xs, ys = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
        ux, uy = camera.undistort(xs, ys)
        rays = np.stack([(ux - camera.cx) / camera.fx, (uy - camera.cy) / camera.fy, np.ones_like(ux)], axis=-1)
        self._rays_C = rays.reshape(-1, 3)
        # A linear function of the rays is largest on the image's border (the undistorted image of the
        # sensor's rectangle is bounded by the image of its border): whether any ray points up, from these.
        border = np.zeros(xs.shape, dtype=bool)
        border[[0, -1], :] = border[:, [0, -1]] = True
        self._border_rays_C = rays[border]
        self._xs, self._ys = xs, ys
        self._cached: tuple[tuple[float, ...], _Ground] | None = None
        self._canvas: FloatArray | None = None  # render_still's standing frame: the plain ground
        self._drawn: list[tuple[slice, slice]] = []  # ... and where it last drew on it

    def ground_image(self, pose: CameraPose) -> FloatArray:
        """Linear intensity of the ground (and a bright sky where rays point up), shape (H, W)."""
        return self._ground(pose).image.copy()

    def _ground(self, pose: CameraPose) -> _Ground:
        key = (*pose.centre_W.tolist(), *pose.R_WC.ravel().tolist())
        if self._cached is not None and self._cached[0] == key:
            return self._cached[1]  # a still camera (the indoor rig) sees a still floor
        ground = self._trace_ground(pose)
        self._cached = (key, ground)
        return ground

    def _trace_ground(self, pose: CameraPose) -> _Ground:
        d = self._rays_C @ pose.R_WC.T
        c = pose.centre_W
        down = d[:, 2] < -1e-6
        lam = np.where(down, (self.ground_z_m - c[2]) / np.where(down, d[:, 2], -1.0), 0.0)
        gx, gy = c[0] + lam * d[:, 0], c[1] + lam * d[:, 1]
        shape = (self.camera.height, self.camera.width)
        if self.ground.uniform:
            img = np.where(down, self.ground.mean, 1.0)
        else:
            img = np.where(down, self.ground.sample(gx, gy), 1.0)
        return _Ground(img.reshape(shape), down.reshape(shape), gx[down], gy[down])

    def is_still(self, pose: CameraPose) -> bool:
        """Whether the ground looks the same from this pose as from any other such: a plain surface with
        no sun to shade it, seen by every pixel (no sky in the frame)."""
        if not self.ground.uniform or self.sun is not None:
            return False
        return bool(np.max(self._border_rays_C @ pose.R_WC[2]) < -1e-6)

    def render_still(self, pose: CameraPose, pivot_W: FloatArray, n_W: FloatArray, length_m: float,
                     diameter_m: float, load_radius_m: float) -> tuple[FloatArray, list[tuple[slice, slice]]]:
        """For a pose `is_still`: the linear intensity of the frame, on a standing canvas that is the plain
        ground but inside the returned boxes (where the load and the cable were drawn). Valid until the
        next call, which first wipes those boxes."""
        if self._canvas is None:
            self._canvas = np.full((self.camera.height, self.camera.width), self.ground.mean)
        img = self._canvas
        for box in self._drawn:
            img[box] = self.ground.mean
        self._drawn = self._draw_load_and_cable(img, pose, pivot_W, n_W, length_m, diameter_m, load_radius_m)
        return img, self._drawn

    def render(self, pose: CameraPose, pivot_W: FloatArray, n_W: FloatArray, length_m: float,
               diameter_m: float, load_radius_m: float, with_cable: bool = True) -> FloatArray:
        """Log intensity of the whole frame with the load and cable (or the ground alone), shape (H, W)."""
        ground = self._ground(pose)
        img = ground.image.copy()
        if self.sun is not None:
            end_W = pivot_W + length_m * n_W
            load_W = pivot_W + (length_m + load_radius_m) * n_W
            spheres = [(pose.centre_W, self.vehicle_radius_m)]
            segments: list[tuple[FloatArray, FloatArray, float]] = []
            if with_cable:
                segments.append((pivot_W, end_W, diameter_m))
                if load_radius_m > 0:
                    spheres.append((load_W, load_radius_m))
            casters = Casters(tuple(spheres), tuple(segments))
            img[ground.down] *= self.sun.irradiance(ground.x_m, ground.y_m, self.ground_z_m, casters)
        if with_cable:
            self._draw_load_and_cable(img, pose, pivot_W, n_W, length_m, diameter_m, load_radius_m)
        out: FloatArray = np.log(img + LOG_EPS)
        return out

    def _draw_load_and_cable(self, img: FloatArray, pose: CameraPose, pivot_W: FloatArray, n_W: FloatArray,
                             length_m: float, diameter_m: float, load_radius_m: float) -> list[tuple[slice, slice]]:
        """Blend the load (a disc) and the cable (a segment) in; the boxes drawn in."""
        drawn: list[tuple[slice, slice] | None] = []
        if load_radius_m > 0:
            drawn.append(self._draw_disc(img, pose.to_camera(pivot_W + (length_m + load_radius_m) * n_W),
                                         load_radius_m, self.load_reflectance))
        drawn.append(self._draw_segment(img, pose.to_camera(pivot_W), pose.to_camera(pivot_W + length_m * n_W),
                                        diameter_m, self.cable_reflectance))
        return [b for b in drawn if b is not None]

    def _box(self, u: FloatArray, v: FloatArray, margin: float) -> tuple[slice, slice] | None:
        cam = self.camera
        x0, x1 = int(max(np.floor(u.min() - margin), 0)), int(min(np.ceil(u.max() + margin), cam.width - 1))
        y0, y1 = int(max(np.floor(v.min() - margin), 0)), int(min(np.ceil(v.max() + margin), cam.height - 1))
        if x0 > x1 or y0 > y1:
            return None
        return slice(y0, y1 + 1), slice(x0, x1 + 1)

    def _draw_disc(self, img: FloatArray, centre_C: FloatArray, radius_m: float, value: float
                   ) -> tuple[slice, slice] | None:
        """Blend a disc in; the box drawn in (None: nothing in the frame)."""
        if centre_C[2] <= _NEAR_M + radius_m:
            return None
        u, v = self.camera.project(centre_C)
        r_px = self.camera.fx * radius_m / math.sqrt(max(float(centre_C @ centre_C) - radius_m**2, 1e-9))
        box = self._box(np.array([u]), np.array([v]), r_px + 2)
        if box is None:
            return None
        dist = np.hypot(self._xs[box] - u, self._ys[box] - v)
        cover = np.clip(r_px - dist + 0.5, 0.0, 1.0)
        img[box] = img[box] * (1 - cover) + value * cover
        return box

    def _draw_segment(self, img: FloatArray, a_C: FloatArray, b_C: FloatArray, diameter_m: float,
                      value: float) -> tuple[slice, slice] | None:
        """Blend a segment in; the box drawn in (None: nothing in the frame)."""
        if a_C[2] < _NEAR_M and b_C[2] < _NEAR_M:
            return None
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
            return None
        px, py = self._xs[box], self._ys[box]
        du, dv = u[1] - u[0], v[1] - v[0]
        seg2 = du * du + dv * dv
        s = np.clip(((px - u[0]) * du + (py - v[0]) * dv) / max(seg2, 1e-12), 0.0, 1.0)
        dist = np.hypot(px - (u[0] + s * du), py - (v[0] + s * dv))
        width = self.camera.fx * diameter_m * (inv_z[0] + s * (inv_z[1] - inv_z[0]))
        # A line thinner than a pixel darkens it in proportion to the area it covers.
        cover = np.minimum(width, 1.0) * np.clip(np.maximum(width, 1.0) / 2 - dist + 0.5, 0.0, 1.0)
        img[box] = img[box] * (1 - cover) + value * cover
        return box
