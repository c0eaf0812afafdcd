"""One detection of the cable's end, as either detector hands it to the estimator."""

from __future__ import annotations

from dataclasses import dataclass

from cableflight.estimation.line import CableLine

__all__ = ["CableMeasurement"]


@dataclass(frozen=True, slots=True)
class CableMeasurement:
    """One detection: the lower end's pixel (undistorted), when it was seen, and the cluster behind it."""

    t_us: int
    u: float
    v: float
    cluster_size: int
    line: CableLine
