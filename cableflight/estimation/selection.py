"""Section IV-B's choice among one window's detections (detection.py grows each from a seed cluster): the
largest line near the prediction, unless a far larger line elsewhere takes over (voted for in updates in a
row), a larger line carries it on past its end (the cable's lower part), or a cluster just beyond a short
end carries its end on; without a prediction, a line that dominates the window."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from cableflight.config import EstimatorConfig
from cableflight.estimation.detection import (
    CableDetection,
    HeldEnd,
    TakeOverVotes,
    Window,
    detect_from_seed,
    held_on,
    near_prediction,
)
from cableflight.estimation.voxels import VoxelCloud

__all__ = ["select_cable"]

FloatArray = npt.NDArray[np.float64]
# A line this many times larger than every other cluster may re-acquire the cable away from its prediction.
DOMINANT_RATIO = 3
# A smaller cluster may carry on a line whose end fell short of where the track expects it: if its
# centroid lies within FURTHER_BAND_RATIO x line_support_px of the line, and its end is nearer the expected
# end by FURTHER_GAIN_RATIO x line_support_px.
FURTHER_BAND_RATIO = 3.0
FURTHER_GAIN_RATIO = 2.5
# A line this many times larger than the one near the prediction, carrying it on past its end, is the
# cable's lower part (the one near the prediction its near part).
CARRY_ON_RATIO = 1.5


def _inside(end: FloatArray, width: int, height: int, margin: float) -> bool:
    """The load end lies in the frame, clear of the border (else the cable leaves the view there)."""
    return bool(margin <= end[0] <= width - 1 - margin and margin <= end[1] <= height - 1 - margin)


def select_cable(
    cloud: VoxelCloud,
    labels: npt.NDArray[np.int64],
    settings: EstimatorConfig,
    attach_h: FloatArray,
    predicted_uv: tuple[float, float] | None,
    width: int,
    height: int,
    held: HeldEnd | None = None,
    votes: TakeOverVotes | None = None,
) -> CableDetection | None:
    """The cable: grown from the largest cluster that lies on a line through the attachment point and
    whose lower end lies within the gate of the prediction.

    Without a prediction (start, or the cable lost for long), the gate is open. This is the paper's
    "checks between consecutive clusters": a similar-looking object on the ground may be larger for a
    moment, but it is not where the cable was a few milliseconds ago. Given `held` (where an established
    track last saw the end), a line whose load end has gone quiet keeps its end there. `votes` is the
    previous update's `contested` (see TakeOverVotes): a far larger line elsewhere takes over from a
    detection near the prediction once seen there for confirm_updates updates in a row.
    """
    if labels.size == 0:
        return None
    sizes = np.bincount(labels)
    big = np.flatnonzero(sizes >= settings.min_cluster_size)
    # A lone centroid is never a piece of the cable: it needs more than the whole cloud in the band.
    piece_size = np.where(sizes >= 2, sizes, 2 * labels.size + 1)
    w = Window(cloud, labels, sizes, piece_size, settings, attach_h, predicted_uv, held, (width, height))
    largest: CableDetection | None = None
    for label in big[np.argsort(-sizes[big], kind="stable")]:
        found = detect_from_seed(w, np.flatnonzero(labels == label))
        if found is None or not _inside(found.end, width, height, settings.edge_margin_px):
            continue
        if largest is None:
            largest = found
        if near_prediction(found.end, predicted_uv, settings.gate_px):
            chosen, contested = found, None
            if largest.members.size > DOMINANT_RATIO * found.members.size and not _on_line(found, largest, settings):
                contested = TakeOverVotes.after(votes, largest.end, settings.gate_px)
                if contested.count >= settings.confirm_updates:
                    return replace(_taking_over(largest, held), contested=contested)
            if largest is not found and _carries_on(found, largest, settings):
                chosen = largest
            elif (further := _further_along(w, found)) is not None:
                chosen = further
            return chosen if contested is None else replace(chosen, contested=contested)
    if largest is not None and _dominant(w, largest):
        return _taking_over(largest, held)
    return None


def _carries_on(found: CableDetection, larger: CableDetection, settings: EstimatorConfig) -> bool:
    """A line CARRY_ON_RATIO times larger than found's passes through found's end and carries on
    beyond it: found is the part of the cable near the camera, the larger line the lower part, where
    the load is.

    The 3.8 m outdoor cable seen from above shows two parts when its middle is quiet: the near part,
    long in the image, and the foreshortened lower part with the load, a dense knot. A track that took
    the near part (its end 100 px short of the load: outdoor seed 55 from 0.33 s, when the near part
    was the only large line) kept it, the gate keeping the knot out while it grew to 80-130 centroids
    (1.1-2.6 times the near part) in line with it (theta_L 28 deg off for 200 ms). Found's end may lie
    as far off the larger line as _further_along allows a piece ahead. At 1.5 times, seeds 1-60 gained
    (seed 55 8.63 -> 5.17, 45 8.53 -> 6.21, 44 2.26 -> 1.97 deg) and none lost more than 0.05 deg; at
    1 time texture lined up with the cable past the load, larger than a held end's line, took it 110 px
    out (seed 60).
    """
    if larger.members.size <= CARRY_ON_RATIO * found.members.size:
        return False
    u, v = float(found.end[0]), float(found.end[1])
    if abs(larger.line.across_at(u, v)) > FURTHER_BAND_RATIO * settings.line_support_px:
        return False
    return larger.end_along - larger.line.along_at(u, v) > settings.line_short_gap_px


def _further_along(w: Window, found: CableDetection) -> CableDetection | None:
    """A smaller cluster further along found's line whose end lies clearly nearer where the track
    expects the end (the prediction, or the end last seen): the load's end, which found's walk missed.

    The load's silhouette and the foreshortened lower cable make a compact cluster of their own, and
    when found's line misses it by more than the band (the line fitted to the cable's upper part), or
    the load's outline straddles the line with its two edges 8-9 px apart, only part of it counts as a
    piece. found's end then falls 20-45 px short, still inside the gate, and the prediction follows it
    off (outdoor seed 7, 1.155-1.29 s: theta_L 10-17 deg off). The end last seen counts as well as the
    prediction: the Bezier's prediction can already lag 10-18 px towards the short end (seed 7 at
    0.73 s). Only clusters beyond found's end, near its line and inside the gate are looked at, largest
    first; one that is no line of its own (a blob too wide, away from the prediction) extends found's.
    """
    if w.predicted_uv is None:
        return None
    expected = [w.predicted_uv] if w.held is None else [w.predicted_uv, w.held.uv]

    def miss(end: FloatArray) -> float:
        eu, ev = float(end[0]), float(end[1])
        return min(math.hypot(eu - u, ev - v) for u, v in expected)

    found_miss = miss(found.end)
    gain = FURTHER_GAIN_RATIO * w.settings.line_support_px
    if found_miss <= gain:
        return None
    for seed in _clusters_ahead(w, found, w.predicted_uv):
        other = detect_from_seed(w, seed)
        if other is None:
            other = _extended(found, seed, w.settings)
        if other is None or not _inside(other.end, *w.frame, w.settings.edge_margin_px):
            continue
        if miss(other.end) < found_miss - gain and found.line.along_at(*other.end) > found.end_along:
            return other
    return None


def _extended(found: CableDetection, seed: npt.NDArray[np.intp], settings: EstimatorConfig) -> CableDetection | None:
    """found's line carried on over the cluster `seed` to its far end, if it starts within the long gap."""
    cloud, line = found.cloud, found.line
    along = line.along(cloud.u[seed], cloud.v[seed])
    if float(along.min()) - found.end_along > settings.line_long_gap_px:
        return None
    s_end = float(along.max())
    members = np.concatenate([found.members, seed])
    members_along = np.concatenate([found.members_along, along])
    return CableDetection(cloud, members, line, line.origin + s_end * line.direction, members_along, s_end)


def _clusters_ahead(
    w: Window, found: CableDetection, predicted_uv: tuple[float, float]
) -> list[npt.NDArray[np.intp]]:
    """The centroids of each cluster other than found's whose centroid lies beyond its end, near its
    line and inside the gate, largest first. Points are filtered first (a few vector operations), then
    their clusters."""
    labels, sizes, gate = w.labels, w.sizes, w.settings.gate_px
    band = FURTHER_BAND_RATIO * w.settings.line_support_px
    (pu, pv), line = predicted_uv, found.line
    u, v = w.cloud.u, w.cloud.v
    ahead = np.flatnonzero((line.along(u, v) > found.end_along) & (np.abs(line.across(u, v)) <= band))
    ahead = ahead[np.hypot(u[ahead] - pu, v[ahead] - pv) <= gate]
    wanted = np.zeros(sizes.size, dtype=bool)
    wanted[labels[ahead]] = True
    wanted[labels[found.members]] = False
    others = np.flatnonzero(wanted & (sizes >= w.settings.min_cluster_size))
    out = []
    for label in others[np.argsort(-sizes[others], kind="stable")]:
        mine = np.flatnonzero(labels == label)
        mu, mv = float(u[mine].mean()), float(v[mine].mean())
        beyond = line.along_at(mu, mv) > found.end_along
        if beyond and abs(line.across_at(mu, mv)) <= band and math.hypot(mu - pu, mv - pv) <= gate:
            out.append(mine)
    return out


def _taking_over(found: CableDetection, held: HeldEnd | None) -> CableDetection:
    """A far larger line takes over from the prediction; if the end last seen lies on it, further out
    than the end can have moved since, it is the same cable with its load end gone quiet: held there.

    At a turning point the part of the cable near the camera can outweigh everything near the
    prediction, and its walk end 80-90 px short of the load (outdoor seed 11, 1.14-1.28 s: theta_L
    15-23 deg off). How far the last seen end may lie off the new line is the same allowance: the line
    turns about the attachment point, so 1 deg moves a point 300 px out by 5 px.
    """
    if held is None:
        return found
    u, v = held.uv
    off_line = abs(found.line.across_at(u, v))
    s_held = found.line.along_at(u, v)
    if off_line > held.allowance_px or s_held - found.end_along <= held.allowance_px:
        return found
    return held_on(found.cloud, found.members, found.line, found.members_along, s_held)


def _on_line(found: CableDetection, other: CableDetection, settings: EstimatorConfig) -> bool:
    """found's end lies within FURTHER_BAND_RATIO x line_support_px of other's line, beyond other's end
    (towards the load).

    At a turning point the part of the cable near the camera can still make many mixed-polarity voxels
    while the load's end, the slowest part of it in the image, makes few, and a quiet stretch no walk
    bridges (120 px in outdoor seed 1's last 50 ms) splits them: the near part then outweighs the
    load's end by far without being a different line. Each of the two lines is fitted to its own part,
    so at the load's end they can lie a line's width or two apart: outdoor seed 404 at 1.685 s, the
    near part's line 4 px to one side of the true end and the load's detection 4 px to the other, 8 px
    apart; within the band (4 px) that counted as another line, it took over for 100 ms and dragged
    the pendulum 6.5 deg off (2.11 deg theta_L), seed 245 likewise in its first 0.5 s (6.64). With
    the band _further_along uses for a piece of the same line (12 px): 404 1.27, 245 0.36 deg, 125
    3.37 -> 2.44, 45, 154, 304 and 378 0.1-0.3 deg better, 7 and 345 (failing either way) 4.33 ->
    4.77 and 4.20 -> 4.35, the other 92 of 101 cached outdoor scenes identical; 8 px mended neither.
    """
    u, v = float(found.end[0]), float(found.end[1])
    band = FURTHER_BAND_RATIO * settings.line_support_px
    return abs(other.line.across_at(u, v)) <= band and other.line.along_at(u, v) > other.end_along


def _dominant(w: Window, found: CableDetection) -> bool:
    """The detection is large and far larger than any cluster outside it: nothing else looks like the cable."""
    if found.members.size < 2 * w.settings.min_cluster_size:
        return False
    others = np.delete(w.sizes, np.unique(w.labels[found.members]))
    return bool(others.size == 0 or found.members.size > DOMINANT_RATIO * int(others.max()))
