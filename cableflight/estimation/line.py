"""Section IV-B, last step: the line of the cable in the image and the cable's lower end on it.

The image of the cable is the projection of a 3D line through the attachment point A, so it must pass
through A's projection a (a known point, usually far outside the frame because A sits above the lens).
Fitting the line through a, rather than freely, leaves one parameter (its angle about a), which a short or
broken cluster still fixes well. All mixed-polarity centroids close to that line then support it, from
any cluster: at the swing's turning points the cable makes few events and falls apart into pieces, and
the piece nearest the load is the one that matters.

Which end is "lower" follows from projective geometry rather than from a fixed image axis. Along the
image line the visible cable runs from the image border towards the vanishing point of the cable's
direction, and the load is the last visible point. a lies beyond the load when A is behind the camera
(z < 0, the usual downward mount) and before the visible part when A is in front of it. So the lower end
is the supported point nearest a when A is behind the camera, and the farthest from a otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["CableLine", "fit_line_through", "lower_end", "lower_ends"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CableLine:
    """A 2D line: a point on it and its unit direction, pointing from the visible cable towards the load."""

    origin: FloatArray
    direction: FloatArray
    rms_px: float = 0.0  # weighted RMS distance of the fitted points from the line

    def along(self, u: FloatArray, v: FloatArray) -> FloatArray:
        """Signed coordinate of points along the line from origin (towards the load is positive)."""
        out: FloatArray = (u - self.origin[0]) * self.direction[0] + (v - self.origin[1]) * self.direction[1]
        return out

    def along_at(self, u: float, v: float) -> float:
        """along() of one point, in scalar arithmetic."""
        return float((u - self.origin[0]) * self.direction[0] + (v - self.origin[1]) * self.direction[1])

    def across_at(self, u: float, v: float) -> float:
        """across() of one point, in scalar arithmetic."""
        return float(-(u - self.origin[0]) * self.direction[1] + (v - self.origin[1]) * self.direction[0])

    def across(self, u: FloatArray, v: FloatArray) -> FloatArray:
        """Signed distance of points from the line, in pixels."""
        out: FloatArray = -(u - self.origin[0]) * self.direction[1] + (v - self.origin[1]) * self.direction[0]
        return out


def fit_line_through(attach_h: FloatArray, u: FloatArray, v: FloatArray, weight: FloatArray) -> CableLine:
    """Least-squares line through the projected attachment point (homogeneous), oriented towards the load.

    For a finite a this is the principal axis of the second moments about a; for a at infinity (A in the
    camera's plane) every line has the direction a's, and only the offset is fitted.
    """
    total = float(weight.sum())
    if abs(attach_h[2]) < 1e-9 * max(1.0, math.hypot(float(attach_h[0]), float(attach_h[1]))):
        d = attach_h[:2] / np.hypot(attach_h[0], attach_h[1])
        centre = np.array([float(weight @ u) / total, float(weight @ v) / total])
        across = -(u - centre[0]) * d[1] + (v - centre[1]) * d[0]
        # The load lies towards a's direction (the limit of the behind-the-camera case).
        return CableLine(centre, d, math.sqrt(float(weight @ (across * across)) / total))
    a0, a1 = float(attach_h[0] / attach_h[2]), float(attach_h[1] / attach_h[2])
    du, dv = u - a0, v - a1
    wdu, wdv = weight * du, weight * dv
    suu, svv, suv = float(wdu @ du), float(wdv @ dv), float(wdu @ dv)
    angle = 0.5 * math.atan2(2.0 * suv, suu - svv)
    c, s = math.cos(angle), math.sin(angle)
    # The smaller eigenvalue of the second-moment matrix is the weighted sum of squared distances.
    smallest = 0.5 * (suu + svv) - math.hypot(0.5 * (suu - svv), suv)
    rms = math.sqrt(max(smallest, 0.0) / total)
    # Orient d from a towards the points; then towards the load means back towards a when A is behind.
    if (c * float(wdu.sum()) + s * float(wdv.sum()) < 0) != (attach_h[2] < 0):
        c, s = -c, -s
    return CableLine(np.array([a0, a1]), np.array([c, s]), rms)


def lower_end(along: FloatArray, start: float, max_gap_px: float) -> float:
    """The along-line coordinate of the lower end: from `start`, step towards the load over supported
    points (their coordinates along the line) as long as no gap between consecutive ones exceeds
    max_gap_px."""
    return float(lower_ends(along, start, np.array([max_gap_px]))[0])


def lower_ends(along: FloatArray, start: float, max_gaps_px: FloatArray) -> FloatArray:
    """lower_end for several largest gaps at once (one sort of the points beyond start)."""
    out = np.full(max_gaps_px.shape, start)
    ahead = along[along > start]
    if ahead.size == 0:
        return out  # four walks in five from a seed's own end: nothing to sort
    ahead.sort()
    gaps = np.diff(np.concatenate([[start], ahead]))
    # For each largest gap, the first step that exceeds it (ahead.size when none does).
    over = gaps[None, :] > max_gaps_px[:, None]
    first = np.where(over.any(axis=1), over.argmax(axis=1), ahead.size)
    reached = first > 0
    out[reached] = ahead[first[reached] - 1]
    return out
