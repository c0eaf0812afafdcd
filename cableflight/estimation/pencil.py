"""The pencil of lines through a, the attachment point's image: the only lines the cable's image can lie on.

The cable hangs from A, fixed in the camera, so its image lies on a line through A's image a: one
parameter (the line's angle about a) picks the line, and the cable runs along it from the image border
(where the cable leaves the lens's field, towards A) to the load. Ground texture makes events at every
angle; the cable piles its events into one.

So the events are binned in the pencil's own coordinates rather than on image axes: a ray bin (the
angle about a, ray_bin_px wide where the image centre lies) and a cell along the ray (ray_cell_px long),
both taken from every pixel's undistorted position once, as a table. The window is the running sum of
the last window_ms of updates' cell counts: adding an update costs a bincount of its events, dropping
the oldest one pass over the cells, whatever the event rate.

Coordinates along a ray, s, grow towards the load: the load is the visible point nearest a when A is
behind the camera (the usual downward mount), the farthest from a when A is in front of it, and for a at
infinity (A in the lens's plane) the rays are parallel and s runs along a's direction. See line.py.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.estimation.camera import CameraModel
from cableflight.estimation.line import CableLine
from cableflight.events.types import EventArray

__all__ = ["Pencil", "PencilWindow"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class Pencil:
    """Every pixel's place in the pencil of lines through a: its ray bin and its cell along the ray."""

    def __init__(self, camera: CameraModel, attach_C: FloatArray, diameter_m: float, ray_bin_px: float,
                 ray_cell_px: float) -> None:
        self.camera = camera
        A = np.asarray(attach_C, dtype=float)
        attach_h = np.array([camera.fx * A[0] + camera.cx * A[2], camera.fy * A[1] + camera.cy * A[2], A[2]])
        self.attach_h = attach_h
        scale = max(1.0, math.hypot(float(attach_h[0]), float(attach_h[1])))
        self.at_infinity = abs(float(attach_h[2])) < 1e-9 * scale
        self.behind = float(attach_h[2]) < 0.0
        xs, ys = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
        ux, uy = camera.undistort(xs.ravel(), ys.ravel())
        centre = np.array([camera.cx, camera.cy])
        if self.at_infinity:
            d = self.attach_h[:2] / np.hypot(self.attach_h[0], self.attach_h[1])
            self.a = centre.copy()
            self._axis = d  # rays run along d; a ray's coordinate is its offset across d at the centre
            across = -(ux - centre[0]) * d[1] + (uy - centre[1]) * d[0]
            along = (ux - centre[0]) * d[0] + (uy - centre[1]) * d[1]
            self.step = ray_bin_px  # px of offset per ray bin
            ray_coord, s = across, along
        else:
            self.a = self.attach_h[:2] / float(attach_h[2])
            to_centre = centre - self.a
            r_centre = float(np.hypot(*to_centre))
            # The bins are ray_bin_px wide where the image centre is; a inside the frame (a camera looking
            # along the cable) would make that radius 0, so never narrower than across half the frame.
            r_ref = max(r_centre, 0.5 * math.hypot(camera.width, camera.height))
            self._axis = to_centre / r_centre if r_centre > 0 else np.array([1.0, 0.0])
            du, dv = ux - self.a[0], uy - self.a[1]
            ray_coord = np.arctan2(-du * self._axis[1] + dv * self._axis[0], du * self._axis[0] + dv * self._axis[1])
            r = np.hypot(du, dv)
            s = -r if self.behind else r
            self.step = ray_bin_px / r_ref  # rad per ray bin
        self.ray_lo = float(ray_coord.min())
        self.s_lo = float(s.min())
        self.cell_px = ray_cell_px
        ray = np.floor((ray_coord - self.ray_lo) / self.step).astype(np.int64)
        cell = np.floor((s - self.s_lo) / ray_cell_px).astype(np.int64)
        self.rays = int(ray.max()) + 1
        self.cells = int(cell.max()) + 1
        self.index = (ray * self.cells + cell).astype(np.int32)  # by pixel y * width + x
        area = np.bincount(self.index, minlength=self.rays * self.cells).astype(np.float64)
        self.area = area.reshape(self.rays, self.cells)
        self.depth = self._cable_depth(A)
        self.half_width = self.reach(diameter_m)
        self.cable_share = self._share(diameter_m, self.half_width)

    def reach(self, width_m: float) -> npt.NDArray[np.int64]:
        """Per cell, in ray bins each side of the ray: how far the image of something width_m across at the
        cable's depth there reaches (half a bin of blur added, one bin at least)."""
        width_px, per_bin = self._image_width(width_m)
        half: npt.NDArray[np.int64] = np.maximum(np.ceil(0.5 * width_px / per_bin + 0.5), 1).astype(np.int64)
        return half

    def _share(self, width_m: float, half: npt.NDArray[np.int64]) -> FloatArray:
        """Per cell, the share of a band of `half` bins each side of the ray that something width_m across
        at the cable's depth covers (at most 1; 0 where no cable can be seen)."""
        width_px, per_bin = self._image_width(width_m)
        share: FloatArray = np.minimum(width_px / ((2 * half + 1) * per_bin), 1.0)
        return share

    def _image_width(self, width_m: float) -> tuple[FloatArray, FloatArray]:
        """Per cell, the image width (px) of something width_m across at the cable's depth, and (1, cells)
        the pixels one ray bin spans there."""
        width_px: FloatArray = self.camera.fx * width_m / self.depth
        s = self.s_lo + (np.arange(self.cells) + 0.5) * self.cell_px
        per_bin = np.array([[self.px_per_ray(float(x)) for x in s]])
        return width_px, per_bin

    def _cable_depth(self, A: FloatArray) -> FloatArray:
        """Per cell, the depth (m along the optical axis) of the cable point seen there, inf where none is.

        The depth is that of a cable hanging from A as near the camera's axis as the ray's plane allows
        (the plane through the lens centre, A and the image line): near the lens a 12 mm cable is 10-15 px
        wide, a wedge whose two edges are separate lines, at 4 m under a pixel.
        """
        cam = self.camera
        rays = np.arange(self.rays) + 0.5
        cells = np.arange(self.cells) + 0.5
        coord = self.ray_lo + rays[:, None] * self.step
        s = self.s_lo + cells[None, :] * self.cell_px
        shape = (self.rays, self.cells)
        u, v = self._points(np.broadcast_to(coord, shape), np.broadcast_to(s, shape))
        d = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)
        normal = np.cross(A, d)
        normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
        axis = np.array([0.0, 0.0, 1.0])
        n = axis - (normal @ axis)[..., None] * normal
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        # A + lambda n = mu d, least squares in (lambda, mu): the depth of the cable point is mu.
        nn, dd, nd = (n * n).sum(-1), (d * d).sum(-1), (n * d).sum(-1)
        an, ad = n @ A, d @ A
        det = nn * dd - nd * nd
        safe = np.where(np.abs(det) > 1e-12, det, 1.0)
        mu, lam = (nn * ad - nd * an) / safe, (nd * ad - dd * an) / safe
        # No solution below A in front of the lens: the cable seen there points well off the axis, and
        # what of it can be seen there is far (towards its vanishing point): thin.
        hangs = (np.abs(det) > 1e-12) & (mu > 0) & (lam > 0)
        z: FloatArray = np.where(hangs, np.clip(mu * d[..., 2], 0.03, None), np.inf)
        return z

    def ray_angle(self, ray: float) -> float:
        """The pencil coordinate (rad about a, or px across) of a fractional ray bin's centre."""
        return self.ray_lo + (ray + 0.5) * self.step

    def cell_s(self, cell: float) -> float:
        """The s (px towards the load) of a fractional cell's centre."""
        return self.s_lo + (cell + 0.5) * self.cell_px

    def _points(self, coord: FloatArray, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """point() over arrays."""
        if self.at_infinity:
            d = self._axis
            return self.a[0] + s * d[0] - coord * d[1], self.a[1] + s * d[1] + coord * d[0]
        ax = self._axis
        c, sn = np.cos(coord), np.sin(coord)
        r = -s if self.behind else s
        return self.a[0] + r * (ax[0] * c - ax[1] * sn), self.a[1] + r * (ax[1] * c + ax[0] * sn)

    def point(self, ray_coord: float, s: float) -> tuple[float, float]:
        """The undistorted pixel at pencil coordinates (ray_coord, s)."""
        u, v = self._points(np.asarray(ray_coord), np.asarray(s))
        return float(u), float(v)

    def coordinates(self, u: float, v: float) -> tuple[float, float]:
        """(ray coordinate, s) of an undistorted pixel: the inverse of point()."""
        if self.at_infinity:
            d, (cu, cv) = self._axis, self.a
            return -(u - cu) * d[1] + (v - cv) * d[0], (u - cu) * d[0] + (v - cv) * d[1]
        du, dv = u - float(self.a[0]), v - float(self.a[1])
        ax = self._axis
        angle = math.atan2(-du * ax[1] + dv * ax[0], du * ax[0] + dv * ax[1])
        r = math.hypot(du, dv)
        return angle, (-r if self.behind else r)

    def across(self, ray_coord: npt.ArrayLike, uv: tuple[float, float]) -> tuple[FloatArray, float]:
        """How far (px) rays at these pencil coordinates lie across from the ray through the undistorted
        pixel uv, measured where uv is along it; and uv's s."""
        ray_uv, s_uv = self.coordinates(*uv)
        scale = 1.0 if self.at_infinity else abs(s_uv)
        out: FloatArray = (np.asarray(ray_coord, dtype=float) - ray_uv) * scale
        return out, s_uv

    def line(self, ray_coord: float) -> CableLine:
        """The image line of this ray (undistorted), oriented towards the load, along() = s."""
        u0, v0 = self.point(ray_coord, 0.0)
        u1, v1 = self.point(ray_coord, 1.0)
        if self.at_infinity:
            return CableLine(np.array([u0, v0]), np.array([u1 - u0, v1 - v0]))
        return CableLine(self.a.copy(), np.array([u1 - u0, v1 - v0]))

    def px_per_ray(self, s: float) -> float:
        """How many pixels across one ray bin is at s along the ray."""
        return self.step if self.at_infinity else self.step * abs(s)


@dataclass(slots=True)
class _Update:
    """One update's share of the window: its events' counts per cell and their time sums."""

    t_now_us: int
    counts: FloatArray
    time_sums: FloatArray
    on_counts: FloatArray


class PencilWindow:
    """The last window_us of events in pencil cells: counts, and time sums for when they were seen.

    Every event counts, of either polarity. A moving cable's two edges are one polarity each, and near
    the lens they lie several pixels apart: the paper's mixed-polarity filter drops them there, and over
    ground textured to the pixel it passes almost every voxel anyway. What tells the cable from the
    ground here is where the events lie (ray_detection.py), not their polarity.
    """

    def __init__(self, pencil: Pencil, window_us: int) -> None:
        self.pencil = pencil
        self.window_us = window_us
        n = pencil.rays * pencil.cells
        self.counts = np.zeros(n)
        self.time_sums = np.zeros(n)  # sum of count x (the update's mean event time - epoch)
        self.on_counts = np.zeros(n)  # the counts' ON events
        self.epoch_us: int | None = None
        self._updates: deque[_Update] = deque()
        self._t_now = -(2**62)
        self._width, self._height = pencil.camera.width, pencil.camera.height
        self._off_cell = pencil.index * 2  # by pixel (int32, as the index: half the cache of intp)

    @property
    def newest_us(self) -> int:
        """The latest update's time."""
        return self._t_now

    def advance(self, events: EventArray, t_now_us: int) -> None:
        """Add the events since the last update (t <= t_now_us) and drop the updates older than the window."""
        if t_now_us < self._t_now:
            raise ValueError(f"window cannot go back in time ({t_now_us} < {self._t_now})")
        self._t_now = t_now_us
        if self.epoch_us is None:
            self.epoch_us = t_now_us
        x, y = events["x"].astype(np.intp), events["y"].astype(np.intp)
        on_sensor = (x < self._width) & (y < self._height)
        if not bool(on_sensor.all()):
            events, x, y = events[on_sensor], x[on_sensor], y[on_sensor]
        # Each cell's OFF and ON events in one count (one bincount for both: a second costs as much again).
        cells = self._off_cell[y * self._width + x] + (events["p"] > 0)
        by_polarity = np.bincount(cells, minlength=2 * self.counts.size).astype(np.float64).reshape(-1, 2)
        on = by_polarity[:, 1].copy()
        counts = by_polarity[:, 0] + on  # (sum(axis=1) over pairs takes 20x as long)
        # An update's events span one update period: their cells' time is the update's mean event time,
        # rounded to the microsecond so the sums stay integers and leave the window exactly.
        t_mean = round(float(events["t"].astype(np.float64).mean())) - self.epoch_us if events.shape[0] else 0
        update = _Update(t_now_us, counts, counts * t_mean, on)
        self._updates.append(update)
        self.counts += update.counts
        self.time_sums += update.time_sums
        self.on_counts += update.on_counts
        oldest_kept = t_now_us - self.window_us
        while self._updates and self._updates[0].t_now_us <= oldest_kept:
            gone = self._updates.popleft()
            self.counts -= gone.counts
            self.time_sums -= gone.time_sums
            self.on_counts -= gone.on_counts

    def grid(self) -> FloatArray:
        """The window's event counts as (rays, cells)."""
        return self.counts.reshape(self.pencil.rays, self.pencil.cells)

    def on_grid(self) -> FloatArray:
        """The window's ON event counts as (rays, cells)."""
        return self.on_counts.reshape(self.pencil.rays, self.pencil.cells)

    def time_grid(self) -> FloatArray:
        """The counts' time sums (us since epoch_us) as (rays, cells)."""
        return self.time_sums.reshape(self.pencil.rays, self.pencil.cells)
