"""Section IV-B, the decision: which cluster is the cable, where its lower end is, and when it is lost.
This module grows a detection from a seed cluster and follows the cable at the turning points;
selection.py chooses among the window's detections.

A cluster is the cable when it lies on a line through the projected attachment point (line.py) and its
lower end is within the gate of where the cable was predicted; a line far larger than anything else may
re-acquire it elsewhere, unless the end near the prediction lies on it (and, while something is still
found near the prediction, only once seen there for confirm_updates updates in a row). At the swing's
turning points, when the polarity filter leaves too little, track_cable follows the cable through all
voxels near its last line, and when only the load's end has gone quiet (a walk, or a larger line taking
over, ending short of it), the end is held where it was last seen (a HeldEnd from the caller).
Outdoors the long cable, seen from above, foreshortens into a dense knot at the load: a sparse tail
past that knot is ground and is cut off; a compact cluster just beyond a short end, nearer where the
end is expected, carries the end on, and so does a larger line that carries the line on past its end
(the lower part, when the track is on the near part). Pure functions of the voxel cloud and what the
caller keeps between updates (the end last seen, the votes for a take-over).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.config import EstimatorConfig
from cableflight.estimation.line import CableLine, fit_line_through, lower_end, lower_ends
from cableflight.estimation.voxels import VoxelCloud

__all__ = ["CableDetection", "HeldEnd", "TakeOverVotes", "Window", "detect_from_seed", "held_on", "near_prediction",
           "track_cable"]

FloatArray = npt.NDArray[np.float64]
# A seed cluster around the predicted end may be the load's silhouette, a disc rather than a line: its
# centroids may lie this many times line_support_px off the line through the attachment point (rms).
LOAD_BLOB_RMS_RATIO = 1.25
# Voxels holding less than this share of the line's 90th-percentile event count are sparse (ground texture
# lined up with the cable past the load, not the cable's foreshortened lower part).
SPARSE_COUNT_RATIO = 0.25
# The fallback through all voxels compares the band with the bands beside it within this share of the gate
# of the predicted end, and takes it when it holds at least TRACK_STANDS_OUT_RATIO times their mean.
TRACK_NEAR_GATE_RATIO = 0.75
TRACK_STANDS_OUT_RATIO = 1.5


@dataclass(frozen=True, slots=True)
class CableDetection:
    """The cable found in one window: its supporting centroids, its line and its lower end (pixels)."""

    cloud: VoxelCloud  # the centroids `members` indexes
    members: npt.NDArray[np.intp]
    line: CableLine
    end: FloatArray
    members_along: FloatArray  # the members' coordinates along the line
    end_along: float  # the end's
    held: bool = False  # the end was not seen but held where the cable's load end went quiet
    contested: TakeOverVotes | None = None  # a far larger line elsewhere, not (yet) taken over


@dataclass(frozen=True, slots=True)
class TakeOverVotes:
    """A far larger line away from the prediction, while something is still found near it: where the
    line's end was, and in how many updates in a row it has been seen there (the caller keeps it).

    Such a line may mean the prediction itself has gone astray (unless the end near the prediction lies
    on it: the same cable, its load end cut off by a quiet stretch). It took over at once; now only once
    seen in the same place for confirm_updates updates in a row, as a new track is confirmed. Compared
    with the truth over outdoor seeds 1-100, such take-overs were mostly wrong: of 291 updates where
    one moved the end beyond the gate, 68 came nearer the true end; of those that were the first of
    their run, 33 of 191 (the cable's near part, or ground texture, outweighing a quiet load end for an
    update or two), of the third and later ones 20 of 44. When nothing is found near the prediction the
    take-over stays immediate: 69 of 84 of those came nearer. Seeds 1-132: both bounds 115 -> 117
    (84: 4.77 -> 1.55, 72: 3.15 -> 1.75, 55's theta_L 5.17 -> 1.33; 7: 2.26 -> 5.05, 98: 1.40 -> 1.99);
    2 updates gave 117, 4 gave 115. Held-out seeds 133-156: 16 -> 17 of 24 (133: 6.17 -> 2.69; 154:
    2.15 -> 4.76).
    Once confirmed the votes count on while the line lasts: the prediction lags the first take-over by
    several updates, and votes started again after it gave the line near the old prediction back for
    two more (seeds 1-156: 132 of 156 on both bounds, against 134).
    """

    uv: tuple[float, float]
    count: int

    @staticmethod
    def after(previous: TakeOverVotes | None, end: FloatArray, gate_px: float) -> TakeOverVotes:
        """The votes once the line is seen with this end: one more if within the gate of where it was."""
        uv = (float(end[0]), float(end[1]))
        if previous is not None and near_prediction(end, previous.uv, gate_px):
            return TakeOverVotes(uv, previous.count + 1)
        return TakeOverVotes(uv, 1)


@dataclass(frozen=True, slots=True)
class HeldEnd:
    """Where the track last saw the load end, and how far short of it a seen end may fall before the
    end counts as gone quiet (what the end can have moved since, plus the short gap)."""

    uv: tuple[float, float]
    allowance_px: float


@dataclass(frozen=True, slots=True)
class Window:
    """One window's clusters and what the track knows, as every rule below reads them."""

    cloud: VoxelCloud
    labels: npt.NDArray[np.int64]
    sizes: npt.NDArray[np.int64]  # cluster sizes by label
    # A cluster's size, or more than any band holds for clusters too small to be pieces of the cable.
    piece_size: npt.NDArray[np.int64]
    settings: EstimatorConfig
    attach_h: FloatArray
    predicted_uv: tuple[float, float] | None
    held: HeldEnd | None
    frame: tuple[int, int]  # width, height


def detect_from_seed(w: Window, seed: npt.NDArray[np.intp]) -> CableDetection | None:
    """Line through a from the seed cluster, support from clusters lying along it, then the lower end."""
    cloud, settings, held = w.cloud, w.settings, w.held
    line = fit_line_through(w.attach_h, cloud.u[seed], cloud.v[seed], cloud.count[seed])
    if line.rms_px > settings.line_support_px and not _load_blob(w, seed, line):
        return None  # not a line through the attachment point: something on the ground
    near = _along_line(w, line)
    if near.size < settings.min_cluster_size:
        return None
    line = fit_line_through(w.attach_h, cloud.u[near], cloud.v[near], cloud.count[near])
    near = _along_line(w, line)
    if near.size < settings.min_cluster_size:
        return None
    seed_end = float(line.along(cloud.u[seed], cloud.v[seed]).max())
    near_along = line.along(cloud.u[near], cloud.v[near])
    s_end = _lower_end(line, near_along, seed_end, settings, w.predicted_uv)
    if held is not None and _gone_quiet(line, near_along, s_end, held):
        return held_on(cloud, near, line, near_along, line.along_at(*held.uv))
    s_end = _dense_end(cloud.count[near], near_along, s_end, settings)
    within = near_along <= s_end + 1e-9
    members = near[within]
    if members.size < settings.min_cluster_size:
        return None  # the refitted line's support lies beyond a gap from the seed: not one cable
    end = line.origin + s_end * line.direction
    return CableDetection(cloud, members, line, end, near_along[within], s_end)


def _dense_end(count: FloatArray, along: FloatArray, s_end: float, settings: EstimatorConfig) -> float:
    """The walk's end, or where its dense part stops when only a sparse tail of ground lies beyond it.

    Seen from above, a long cable foreshortens towards its vanishing point just beyond the load: the
    lower 80 % of a 3.8 m cable and the load's silhouette fall within 50 px, and their voxels hold the
    most events on the line (50-110, against 9-40 further up and 2-8 in the texture lined up with the
    cable past the load; outdoor seed 14 at 1.315 s, the walk 35 px past the load for 400 ms). So when
    the voxels that are not sparse stop line_short_gap_px or more before the walk's end, and the line's
    densest voxel lies within line_max_gap_px before where they stop, the end is there. At a turning
    point the load's end is the sparse one and the dense part lies far up the line (seed 3 at 2.30 s,
    27 px): then nothing is cut.
    """
    # Decided cheaply in the common case: a voxel in the walk's last short gap holding a quarter of the
    # line's largest count is dense whatever the percentile, so no tail that long is sparse.
    last = (along > s_end - settings.line_short_gap_px) & (along <= s_end + 1e-9)
    if bool((count[last] >= SPARSE_COUNT_RATIO * float(count.max())).any()):
        return s_end
    upto = along <= s_end + 1e-9
    along, count = along[upto], count[upto]
    if along.size < 2 * settings.min_cluster_size:
        return s_end
    densest = float(along[int(np.argmax(count))])
    if s_end - densest < settings.line_short_gap_px:
        return s_end
    k = (9 * (count.size - 1)) // 10  # the 90th percentile by partition: np.percentile costs 0.1 ms here
    dense = count >= SPARSE_COUNT_RATIO * float(np.partition(count, k)[k])
    s_dense = float(along[dense].max())
    if s_end - s_dense < settings.line_short_gap_px or s_dense - densest > settings.line_max_gap_px:
        return s_end
    return s_dense


def _load_blob(w: Window, seed: npt.NDArray[np.intp], line: CableLine) -> bool:
    """A seed too wide for the cable's line may still be the load's silhouette, near the prediction.

    At a turning point the cable above the load can go quiet while the load's silhouette, 20-25 px
    across, still makes a cluster: 12-14 px wide across a near-vertical line, rms 4.1-4.3 px against
    the 4 px a thin cable keeps (outdoor seed 13, 3.025-3.06 s: eight updates lost in a row). Within
    half the gate of the prediction, where the load is, such a blob is allowed; on the ground it is not.
    """
    if w.predicted_uv is None or line.rms_px > LOAD_BLOB_RMS_RATIO * w.settings.line_support_px:
        return False
    du = float(w.cloud.u[seed].mean()) - w.predicted_uv[0]
    dv = float(w.cloud.v[seed].mean()) - w.predicted_uv[1]
    return du * du + dv * dv <= (0.5 * w.settings.gate_px) ** 2


def _gone_quiet(line: CableLine, along: FloatArray, s_end: float, held: HeldEnd) -> bool:
    """The walk ended short of the held end by more than the end can have moved, with nothing at all
    beyond it: the line is the cable's, its load end has gone quiet.

    At a turning point the load's end of the cable is the slowest part of it in the image and its
    mixed-polarity voxels die out first, while the part near the camera still shows the line: the seen
    end jumps 34-45 px short in one update and stays there for 70-140 ms (outdoor seeds 7 and 9, theta_L
    10-15 deg off). Ground texture past the load, the other way an end goes wrong along the line, leaves
    support beyond the end; this leaves none. An end moving away at up to Eq. 8's speed is not held
    (indoors, with nothing ever beyond the end, a hold without that bound kept a moving end 45 px back).

    The line's angle about a is still measured; what is held is the end's place along it (the held end
    projected onto the line). Requiring the held end to lie within the line's band as well made outdoor
    seeds 13 and 14 worse (2.68 -> 3.73, 4.45 -> 7.27 deg): there the near part's line is a degree or
    two off the end's, and the end's place along it is what the track needs kept.
    """
    return line.along_at(*held.uv) - s_end > held.allowance_px and not bool((along > s_end).any())


def _lower_end(
    line: CableLine, along: FloatArray, start: float, settings: EstimatorConfig,
    predicted_uv: tuple[float, float] | None,
) -> float:
    """Where the walk along the line from `start` ends: over gaps up to line_max_gap_px, or, given a
    prediction, over gaps up to whichever of the short, the usual and the long gap ends nearest it.

    Which end of the supported points is the load's is ambiguous along the line. Compared with the
    truth, the outdoor failures were runs of ends wrong along it both ways: with the cable near vertical
    the walk carried on over ground texture past the load (30-77 px, seed 2); at a turning point the
    load's end of the cable, the slowest part of it in the image, went quiet first and the walk stopped
    25-50 px short of it (seed 3). A single gap trades one for the other; the track decides between them.
    """
    if predicted_uv is None:
        return lower_end(along, start, settings.line_max_gap_px)
    gaps = (settings.line_max_gap_px, settings.line_short_gap_px, settings.line_long_gap_px)
    ends = lower_ends(along, start, np.array(gaps)).tolist()
    s_pred = line.along_at(*predicted_uv)
    return float(min(ends, key=lambda s: abs(s - s_pred)))  # ties keep the usual gap (first)


def _along_line(w: Window, line: CableLine) -> npt.NDArray[np.intp]:
    """Centroids within line_support_px of the line whose cluster lies mostly in that band: pieces of
    the cable.

    A lone centroid or a cluster that only crosses the band (texture on the ground) does not count;
    outdoors the ground leaves isolated mixed voxels everywhere, some of them on the line's extension.
    """
    in_band = np.flatnonzero(np.abs(line.across(w.cloud.u, w.cloud.v)) <= w.settings.line_support_px)
    label = w.labels[in_band]  # only the band's points from here: a tenth of the cloud or less
    inside = np.bincount(label, minlength=w.piece_size.size)
    return in_band[2 * inside[label] >= w.piece_size[label]]


def track_cable(
    cloud: VoxelCloud,
    previous: CableLine,
    predicted_uv: tuple[float, float],
    settings: EstimatorConfig,
    attach_h: FloatArray,
) -> CableDetection | None:
    """Fallback when no mixed-polarity cluster is found: follow the cable in all voxels near its last line.

    At the turning points of a swing the cable nearly stops and its leading (OFF) and trailing (ON)
    edges no longer share voxels, so the polarity filter leaves almost nothing; the cable's events are
    still there. Inside a band around the last line, voxels with at least two events are taken as the
    cable, but only if the band stands out from its surroundings where the load is expected: within
    TRACK_NEAR_GATE_RATIO x gate_px of the predicted end it holds at least TRACK_STANDS_OUT_RATIO times
    the mean of the two parallel bands beside it, so a busy textured ground never passes for the cable.

    The test was over the whole line, against half as many beside it: outdoors the cable's part near
    the camera crosses ground as busy as itself, and the fallback refused the band in most quiet
    windows (the outdoor detection failures, seeds 17, 24, 30, 36, 54, 62 and 84 at 94.0-96.9 %: the
    band 20-300 voxels, beside it 0.6-2.5 times as many). Near the load the band still stands out.
    Twice the bands' mean (as many as both together) still refused most quiet windows where the
    detection rate fell short (outdoor seeds 97, 111, 115 and 132; seed 115 at 0.15-0.20 s: near the
    end 12-58 busy voxels in the band against 8-37 in each band beside it); with 1.5 times, seeds 1-132
    gain 97, 111 and 132 on detection (95.8 -> 97.4, 96.5 -> 97.1, 96.9 -> 97.2 %), theta_L within
    0.06 deg but seed 17 (2.45 -> 2.61). 1.25 times cost seed 97 0.6 deg (1.71 -> 2.29). Busy ground
    (the band 1.2 times its neighbours' mean, or less) is still refused.
    """
    band = settings.line_support_px
    busy = cloud.count >= 2
    across = previous.across(cloud.u, cloud.v)
    inside = busy & (np.abs(across) <= band)
    if int(inside.sum()) < settings.min_cluster_size:
        return None
    beside = busy & (np.abs(np.abs(across) - 4 * band) <= band)
    distance = np.hypot(cloud.u - predicted_uv[0], cloud.v - predicted_uv[1])
    near = distance <= TRACK_NEAR_GATE_RATIO * settings.gate_px
    if TRACK_STANDS_OUT_RATIO * 0.5 * int((beside & near).sum()) > int((inside & near).sum()):
        return None
    idx = np.flatnonzero(inside)
    if not (distance[idx] <= settings.gate_px).any():
        return None
    u, v = cloud.u[idx], cloud.v[idx]
    line = fit_line_through(attach_h, u, v, cloud.count[idx])
    # Without the polarity filter the load's own silhouette is in the band too, so the end along the line
    # is not measured here: the line is, and the end is the prediction moved onto it.
    s_end = line.along_at(*predicted_uv)
    # Every voxel in the band supports the line (the load's own voxels beyond the end included).
    return CableDetection(cloud, idx, line, line.origin + s_end * line.direction, line.along(u, v), s_end)


def near_prediction(end: FloatArray, predicted_uv: tuple[float, float] | None, gate_px: float) -> bool:
    """The end lies within the gate of the prediction (always, without a prediction)."""
    if predicted_uv is None:
        return True
    return bool(np.hypot(end[0] - predicted_uv[0], end[1] - predicted_uv[1]) <= gate_px)


def held_on(
    cloud: VoxelCloud, members: npt.NDArray[np.intp], line: CableLine, members_along: FloatArray, s_held: float
) -> CableDetection:
    """The line as seen, its end at s_held along it: the held end moved onto the line."""
    return CableDetection(cloud, members, line, line.origin + s_held * line.direction, members_along, s_held, True)
