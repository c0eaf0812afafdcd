"""Which ray of the pencil is the cable, and where along it the load is: one score, no special cases.

For every ray and every cell along it, the events beyond (or short of) what the ground would put there
are counted against the noise of that count. The ground's share comes from the rays beside it (the
same cells along, background_rays on each side past the ray's own neighbours): texture varies over the
image, and its density at the same distance from a is the fairest guess for what lies under the cable.
Events of clustered sensor output are not independent: the noise of a count is its expectation (plus
one, for empty ground) times the dispersion the rays scored show, their counts' variance over their mean.

A cell's evidence is its excess less noise_sigmas of that noise. The cable runs from where it enters
the image to the load, so the score of "the load is at cell j of ray k" is the sum of the evidence from
the ray's start to j: a gap in the cable costs what it lacks, a stretch of ground beyond the load costs
its noise, and ground texture lined up with the cable past the load does not add up. While tracking, a
cell where even a still cable could not show itself (its far part, thinner than a pixel, over busy
ground) costs only the allowance's floor (see _standing_out).

The best end of each ray is the maximum of that running sum. Tracking, the cable is the best end within
the gate about where the track expects the load, less a Gaussian prior's cost of its distance from there
(the gate being three sigmas); acquiring, it is the best of all rays, and its score must stand out by
min_sigmas from the spread of the other rays that show a run at all. Either way its end lies inside the
image (a line on the ground runs on to the far border; a load does not), and it is a cable hanging into
view: at least min_length_px of it supported, and (acquiring) at least min_support of its cells from the
border to the end (a cable moving in the image makes events along its whole length; texture lined up
with a ray for a stretch does not); tracking, as far as even a still cable could be seen there.

A band is judged only where the ground on both of its sides lies in the image: judged by one side, where a
ray runs along the image's border, a band stands out by chance twice as often. And a new track's band must
hold both polarities (a cable darkens and lightens what it passes over; the edge of a darker or brighter
region lined up with a ray makes one).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.estimation.line import CableLine
from cableflight.estimation.pencil import Pencil, PencilWindow

__all__ = ["RayDetection", "RayDetector", "RaySettings"]

FloatArray = npt.NDArray[np.float64]
# A bin's squared deviation counts up to 3 sigma (P = 0.3 % under the ground alone): the cable is evidence
# spread along its length, and one bright spot on a ray (a lamp, a glint, a stone) must not outweigh it.
CHI_CAP = 9.0


@dataclass(frozen=True, slots=True)
class RaySettings:
    """What RayDetector.find weighs (config.toml's [estimator] documents each)."""

    background_rays: int
    noise_sigmas: float
    min_sigmas: float
    gate_px: float
    edge_margin_px: float
    min_length_px: float
    min_support: float


@dataclass(frozen=True, slots=True)
class RayDetection:
    """The cable found on one ray: its line, its load end (undistorted, and as the lens shows it), when
    the end was seen, how many cells support it, and (acquiring; NaN tracking) how far its score stands
    out from the other rays'."""

    line: CableLine
    end_uv: tuple[float, float]
    end_px: tuple[float, float]
    t_us: int
    support: int
    sigmas: float


@dataclass(frozen=True, slots=True)
class _Evidence:
    grid: FloatArray  # event counts (rays, cells)
    density: FloatArray  # the ground's events per pixel about each ray and cell (rays, cells)
    running: FloatArray  # each ray's evidence summed from its start (rays, cells)
    above: npt.NDArray[np.bool_]  # cells whose band beats the allowance
    visible: FloatArray | float  # how far a still cable would show in each cell (1 acquiring: everywhere)
    area: FloatArray  # pixels per cell (rays, cells)
    first: int  # the pencil's ray bin of row 0 (the rays scored may be the gate's only)


def _band_sums(values_cs: FloatArray, lo: npt.NDArray[np.intp], hi: npt.NDArray[np.intp]) -> FloatArray:
    """Sums over bins [lo, hi) of each cell's column, from the column-wise cumulative sums (rays + 1, cells);
    lo and hi are flat indices into them (_Bands), which np.take gathers 10x faster than take_along_axis."""
    flat = values_cs.ravel()
    out: FloatArray = np.take(flat, hi) - np.take(flat, lo)
    return out


@dataclass(frozen=True, slots=True)
class _Bands:
    """Per bin and cell of the pencil, as flat indices into (rays + 1, cells) cumulative sums: the bin's
    band (the cable's reach) and the ground beside it on each side; and what only the pencil decides."""

    near_lo: npt.NDArray[np.intp]
    near_hi: npt.NDArray[np.intp]
    far_lo: npt.NDArray[np.intp]
    far_hi: npt.NDArray[np.intp]
    left_area: FloatArray  # pixels in the ground beside each band, at least 1
    right_area: FloatArray
    has_left: npt.NDArray[np.bool_]  # the pencil's edge leaves that side some bins
    has_right: npt.NDArray[np.bool_]
    inside: npt.NDArray[np.bool_]  # judged: in the image, with ground on both sides
    cable_share: FloatArray  # the share of each band the cable's image covers


def _bands(area: FloatArray, half: npt.NDArray[np.int64], share: FloatArray, k: int) -> _Bands:
    """The bands of a block of the pencil's rays (area and half_width rows)."""
    rays, cells = area.shape
    b = np.arange(rays)[:, None]
    column = np.arange(cells)[None, :]

    def flat(bins: npt.NDArray[np.int64]) -> npt.NDArray[np.intp]:
        index: npt.NDArray[np.intp] = (np.clip(bins, 0, rays) * cells + column).astype(np.intp)
        return index

    # The ground about bin b: k bins each side beyond the cable's reach (half) from it.
    near_lo, near_hi = flat(b - half), flat(b + half + 1)
    far_lo, far_hi = flat(b - half - k), flat(b + half + 1 + k)
    area_cs = np.vstack([np.zeros((1, cells)), np.cumsum(area, axis=0)])
    left_area = _band_sums(area_cs, far_lo, near_lo)
    right_area = _band_sums(area_cs, near_hi, far_hi)
    # A band is judged only against ground on both sides, each holding at least its own pixels: where a
    # ray runs along the image's border one side lies off the image, and a band judged by one side
    # stands out by chance twice as often (the no-cable scenes' tracks hugged the side borders).
    band_area = _band_sums(area_cs, near_lo, near_hi)
    judged = (area > 0) & (left_area >= band_area) & (right_area >= band_area)
    return _Bands(near_lo, near_hi, far_lo, far_hi, np.maximum(left_area, 1.0), np.maximum(right_area, 1.0),
                  far_lo < near_lo, near_hi < far_hi, judged, share)


def _standing_out(area: FloatArray, bands: _Bands, grid: FloatArray, noise_sigmas: float, tracking: bool
                  ) -> tuple[FloatArray, FloatArray, FloatArray | float]:
    """Per bin and cell, the band's summed standing out from the ground (in units of its variance,
    capped, less its mean under the ground alone, less noise_sigmas of its spread), the ground's
    density about it, and (tracking; 1 acquiring) how far a still cable could show itself there."""
    inside = bands.inside
    zero = np.zeros((1, grid.shape[1]))
    grid_cs = np.vstack([zero, np.cumsum(grid, axis=0)])
    left = _band_sums(grid_cs, bands.far_lo, bands.near_lo) / bands.left_area
    right = _band_sums(grid_cs, bands.near_hi, bands.far_hi) / bands.right_area
    # A side clipped away by the pencil's edge is judged by the other side alone.
    left = np.where(bands.has_left, left, right)
    right = np.where(bands.has_right, right, left)
    density = 0.5 * (left + right)
    expected = density * area
    residual = np.where(inside, grid - expected, 0.0)
    # The mean squared deviation in units of the Poisson variance, its top 1 % left out (the cable
    # itself covers under 1 % of the cells, and must not raise the noise it is judged against).
    scaled = (residual * residual)[inside] / (expected[inside] + 1.0)
    dispersion = 1.0
    if scaled.size:
        top = int(0.99 * (scaled.size - 1))
        dispersion = max(float(np.partition(scaled, top)[: top + 1].mean()), 1.0)
    # A bin stands out when it differs from the ground on both sides the same way, by the lesser of the
    # two: where the ground's density steps (a shadow's edge, a field's) along a ray, the dense side's
    # bins exceed the sparse side's ground but not their own.
    r_left, r_right = grid - left * area, grid - right * area
    lesser = np.where(r_left * r_right > 0, np.minimum(r_left * r_left, r_right * r_right), 0.0)
    raw = np.where(inside, np.minimum(lesser / (dispersion * (expected + 1.0)), CHI_CAP), 0.0)
    # Less its mean under the ground alone: expected / (expected + 1), 1 where the ground is busy, 0 where it
    # is empty (no events, no deviation: an empty floor is no evidence against the cable, nor for it).
    # Acquiring, that is the Poisson mean, above what the lesser of two sides averages where texture makes
    # the sides differ: a run of ground costs more than its noise, and a new track must show itself the
    # more. Tracking, the cable is known to hang there and the question is where it ends: the mean is
    # scaled down to what this window's ground cells show (their top 1 % left out, as for the dispersion).
    # With the Poisson mean a tracked run ended where the cable's far part became too thin to see, short
    # of the load (fine ground at 6 m, development seed 7002: 12 px short at the median, theta_L 6.8 deg;
    # 0.67 with the measured mean).
    null = np.where(inside, expected / (expected + 1.0), 0.0)
    if tracking and scaled.size:
        ground_raw, ground_null = raw[inside], null[inside]
        kept = ground_raw <= np.partition(ground_raw, top)[top]
        null *= min(float(ground_raw[kept].sum()) / max(float(ground_null[kept].sum()), 1e-9), 1.0)
    chi = np.where(inside, raw - null, 0.0)
    chi_cs = np.vstack([zero, np.cumsum(chi, axis=0)])
    null_cs = np.vstack([zero, np.cumsum(null * null, axis=0)])
    # Tracking, the cable is known to hang there: what would a still cable show in this cell? It hides
    # its share of the ground's events in the band. Where that deficit is lost in the ground's noise
    # (the cable's far part, thinner than a pixel, over busy ground) the cell can show nothing either
    # way, and costs only the floor of the allowance: the cable's end is then where the load shows, not
    # where the cable became too thin to see. Acquiring, a cable must show itself along its whole run.
    visible: FloatArray | float = 1.0
    if tracking:
        expected_cs = np.vstack([zero, np.cumsum(np.where(inside, expected, 0.0), axis=0)])
        band_expected = _band_sums(expected_cs, bands.near_lo, bands.near_hi)
        hidden = bands.cable_share * band_expected
        visible = np.minimum(hidden * hidden / (dispersion * (band_expected + 1.0)), 1.0)
    cable = _band_sums(chi_cs, bands.near_lo, bands.near_hi) - noise_sigmas * _allowance(
        null_cs, bands.near_lo, bands.near_hi, visible)
    return cable, density, visible


def _evidence(area: FloatArray, bands: _Bands, grid: FloatArray, settings: RaySettings, first: int = 0,
              tracking: bool = False) -> _Evidence:
    band, density, visible = _standing_out(area, bands, grid, settings.noise_sigmas, tracking)
    evidence = np.where(bands.inside, band, 0.0)
    return _Evidence(grid, density, np.cumsum(evidence, axis=1), evidence > 0.0, visible, area, first)


def _allowance(null_cs: FloatArray, lo: npt.NDArray[np.intp], hi: npt.NDArray[np.intp],
               visible: FloatArray | float) -> FloatArray:
    """A band's spread under the ground alone: sqrt(2) per busy bin in quadrature (a chi-square's), as
    far as a still cable would be visible there, and one unit more, so that a stray event on empty
    ground is not evidence."""
    out: FloatArray = np.sqrt(2.0 * _band_sums(null_cs, lo, hi) * visible + 1.0)
    return out


def _distance2(pencil: Pencil, shape: tuple[int, int], predicted_uv: tuple[float, float], first: int = 0
               ) -> FloatArray:
    """Per bin (from `first`) and cell, the squared distance (px^2) of its centre from the predicted end."""
    across, s_p = pencil.across(pencil.ray_lo + (first + np.arange(shape[0]) + 0.5) * pencil.step, predicted_uv)
    s = pencil.s_lo + (np.arange(shape[1]) + 0.5) * pencil.cell_px
    out: FloatArray = across[:, None] ** 2 + (s[None, :] - s_p) ** 2
    return out


def _gate(pencil: Pencil, shape: tuple[int, int], predicted_uv: tuple[float, float], gate_px: float,
          first: int = 0) -> npt.NDArray[np.bool_]:
    """The bins (from `first`) and cells whose centre lies within gate_px of the predicted end."""
    return np.asarray(_distance2(pencil, shape, predicted_uv, first) <= gate_px * gate_px)


# The gate is three sigmas of the track's prediction: within it, an end further from the prediction
# needs that much more evidence (a Gaussian prior, in the evidence's chi-square units).
GATE_SIGMAS = 3.0
# Gated blocks of rays whose bands are kept, the least recently used let go first (the gate moves slowly:
# the same few blocks recur). A block's bands are about 300 KB: 256 of them, cleared when full, grew the
# worker by 80 MB as the gate wandered over the ground; 16 MB still grew it 7.5 % over a 30 minute soak
# (196 -> 207 MB in its first ten minutes, flat after). 4 MB holds 13 blocks, the gate and its neighbours.
BLOCK_BYTES_KEPT = 4 << 20


class RayDetector:
    """The cable's ray in a pencil window: the pencil's bands worked out once, and for the gate's blocks."""

    def __init__(self, pencil: Pencil, settings: RaySettings) -> None:
        self.pencil = pencil
        self.settings = settings
        self._bands = _bands(pencil.area, pencil.half_width, pencil.cable_share, settings.background_rays)
        self._blocks: OrderedDict[tuple[int, int], _Bands] = OrderedDict()
        self._block_bytes = 0
        self._reach = int(pencil.half_width.max()) + settings.background_rays + 1

    def find(self, window: PencilWindow, predicted_uv: tuple[float, float] | None,
             gate_px: float | None = None) -> RayDetection | None:
        """The cable in this window, or None; predicted_uv is where the track expects the load (undistorted),
        within gate_px (the settings' gate by default). Tracking, only the rays the gate spans are scored
        (and the ground beside them): a third of the pencil or less."""
        pencil, settings = self.pencil, self.settings
        grid = window.grid()
        if pencil.rays < 2 or not bool(grid.any()):
            return None
        gate = gate_px or settings.gate_px
        first, last = 0, pencil.rays
        bands = self._bands
        if predicted_uv is not None:
            first, last = self._block(predicted_uv, gate)
            bands = self._block_bands(first, last)
        ev = _evidence(pencil.area[first:last], bands, grid[first:last], settings, first,
                       tracking=predicted_uv is not None)
        running = ev.running
        candidates = running
        if predicted_uv is not None:
            d2 = _distance2(pencil, running.shape, predicted_uv, first)
            candidates = np.where(d2 <= gate * gate, running - d2 / (gate / GATE_SIGMAS) ** 2, -np.inf)
        ray, cell = divmod(int(np.argmax(candidates)), running.shape[1])
        score = float(running[ray, cell])
        if not score > 0.0:
            return None
        sigmas = math.nan
        if predicted_uv is None:  # acquiring: the best of all rays must stand out from the rest
            sigmas = _stands_out(running, ray, score, settings.background_rays)
            if sigmas < settings.min_sigmas:
                return None
        return _detection(window, ev, ray, cell, sigmas, settings, acquiring=predicted_uv is None)

    def _block(self, predicted_uv: tuple[float, float], gate_px: float) -> tuple[int, int]:
        """The rays the gate spans, with the ground beside them."""
        pencil = self.pencil
        ray_p, s_p = pencil.coordinates(*predicted_uv)
        spread = gate_px / max(pencil.px_per_ray(s_p), 1e-9)
        centre = (ray_p - pencil.ray_lo) / pencil.step
        lo = max(int(np.floor(centre - spread)) - self._reach, 0)
        hi = min(int(np.ceil(centre + spread)) + self._reach + 1, pencil.rays)
        return lo, max(hi, lo + 1)

    def _block_bands(self, first: int, last: int) -> _Bands:
        key = (first, last)
        bands = self._blocks.get(key)
        if bands is not None:
            self._blocks.move_to_end(key)
            return bands
        pencil = self.pencil
        bands = self._blocks[key] = _bands(pencil.area[first:last], pencil.half_width[first:last],
                                           pencil.cable_share[first:last], self.settings.background_rays)
        self._block_bytes += _nbytes(bands)
        while self._block_bytes > BLOCK_BYTES_KEPT and len(self._blocks) > 1:
            _, gone = self._blocks.popitem(last=False)
            self._block_bytes -= _nbytes(gone)
        return bands

    def events_near(self, window: PencilWindow, uv: tuple[float, float]) -> float:
        """All events in the bins about the ray through uv within the gate of it along the ray: what a
        cable hanging still there would leave (noise alone)."""
        pencil = self.pencil
        ray_p, _ = pencil.coordinates(*uv)
        ray = int(np.clip(np.floor((ray_p - pencil.ray_lo) / pencil.step), 0, pencil.rays - 1))
        lo, hi = max(ray - 1, 0), min(ray + 2, pencil.rays)
        rows = window.grid()[lo:hi]
        return float(rows[_gate(pencil, rows.shape, uv, self.settings.gate_px, lo)].sum())


def _nbytes(bands: _Bands) -> int:
    return sum(int(getattr(bands, name).nbytes) for name in bands.__dataclass_fields__)


def _stands_out(running: FloatArray, ray: int, score: float, k: int) -> float:
    """How many sigmas the chosen score lies above the best scores of the rays away from it that show
    anything at all: ground texture lines up with many rays a little, a cable with one by far. Most
    rays' best is no run at all (0), so the spread is that of the rays that have one, and never under
    one bin's chi-square unit (empty ground: the score itself)."""
    best = running.max(axis=1)
    others = np.concatenate([best[: max(ray - k, 0)], best[ray + k + 1 :]])
    some = others[others > 0.0]
    if some.size < 3:
        return score
    return (score - float(some.mean())) / max(float(some.std()), 1.0)


# The ray's angle and the end's time are read from the cells this near the end (the cable's thin part).
END_CELLS = 10


# A cable darkens each pixel it comes over and lightens it as it leaves (or, still over moving ground, hides
# the texture between two edges of opposite sign): its band holds both polarities about equally. The edge
# of a region brighter or darker than the ground around it makes one. The run's band is taken for such an
# edge when its minority polarity is under this share of its events (halfway between the two), and
# further under half than chance allows. Only a new track is asked: where the ground darkens or
# brightens as a whole (a cloud's shadow, a large patch passing) the events about a cable already
# tracked are the ground's, of its one sign (blob ground, seed 102: 42 updates on the cable itself).
MIN_POLARITY_SHARE = 0.25


def _one_signed(window: PencilWindow, ray: int, cells: npt.NDArray[np.intp]) -> bool:
    """Whether the events in the band of the pencil's ray bin `ray`, over these cells, are mostly of one polarity."""
    pencil = window.pencil
    half = pencil.half_width[ray, cells]
    offsets = np.arange(-int(half.max(initial=0)), int(half.max(initial=0)) + 1)
    rows = np.broadcast_to(ray + offsets[:, None], (offsets.size, cells.size))
    inside = (np.abs(offsets)[:, None] <= half[None, :]) & (rows >= 0) & (rows < pencil.rays)
    rows = np.clip(rows, 0, pencil.rays - 1)
    columns = np.broadcast_to(cells[None, :], rows.shape)
    total = float(window.grid()[rows, columns][inside].sum())
    if total <= 0.0:
        return False
    on = float(window.on_grid()[rows, columns][inside].sum())
    minority = min(on, total - on)
    # and so far under half that a band of both alike would show so few once in a thousand (3 sigma)
    return minority < MIN_POLARITY_SHARE * total and minority < 0.5 * total - 1.5 * math.sqrt(total)


def _detection(window: PencilWindow, ev: _Evidence, ray: int, cell: int, sigmas: float,
               settings: RaySettings, acquiring: bool) -> RayDetection | None:
    """The detection on row `ray` of the rays scored (the pencil's ray bin ev.first + ray), ending at `cell`."""
    pencil, grid, area = window.pencil, ev.grid, ev.area
    lo, hi = max(ray - 1, 0), min(ray + 2, grid.shape[0])
    near_end = slice(max(cell - END_CELLS, 0), cell + 1)
    excess = np.maximum(grid[lo:hi, near_end] - ev.density[lo:hi, near_end] * area[lo:hi, near_end], 0.0)
    weight = excess.sum(axis=1)
    total = float(weight.sum())
    bin_coord = float((np.arange(lo, hi) + 0.5) @ weight) / total if total > 0 else ray + 0.5
    coord = pencil.ray_lo + (ev.first + bin_coord) * pencil.step
    s_end = pencil.s_lo + (cell + 0.5) * pencil.cell_px
    u, v = pencil.point(coord, s_end)
    cam = pencil.camera
    du, dv = cam.distort_pixel(u, v)
    margin = settings.edge_margin_px
    if not (margin <= float(du) <= cam.width - 1 - margin and margin <= float(dv) <= cam.height - 1 - margin):
        return None  # the run reaches the border: a line across the ground, or the load leaving the view
    if area[ray, cell + 1 :].sum() <= 0.0:
        return None  # nothing of the image lies beyond the end along the ray: the end is the border
    last = slice(max(cell - 1, 0), cell + 1)
    n = float(grid[lo:hi, last].sum())
    epoch = window.epoch_us or 0
    times = window.time_grid()[ev.first + lo : ev.first + hi, last]
    t_us = epoch + round(float(times.sum()) / n) if n > 0 else window.newest_us
    supported = ev.above[ray, : cell + 1]
    support = int(supported.sum())
    # The cells from the border to the end where a cable would show itself: all of them acquiring;
    # tracking, as far as even a still cable could be seen there (its near part, thick, over busy ground).
    visible = ev.visible if isinstance(ev.visible, float) else ev.visible[ray, : cell + 1]
    # A cell of the image that cannot be judged (a ray along the image's border) counts as one that did
    # not show the cable: a run there cannot be told from the ground.
    could_show = float(np.sum((area[ray, : cell + 1] > 0) * visible))
    if support * pencil.cell_px < settings.min_length_px or support < settings.min_support * could_show:
        return None  # not a cable hanging into view: too short, or not continuous from the border
    if acquiring and _one_signed(window, ev.first + ray, np.flatnonzero(supported)):
        return None  # the edge of a region brightening or darkening, lined up with the ray
    return RayDetection(pencil.line(coord), (u, v), (float(du), float(dv)), int(t_us), support, sigmas)
