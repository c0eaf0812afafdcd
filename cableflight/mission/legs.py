"""The point the NMPC is asked to reach on the way along a leg: at most a lead distance ahead of the vehicle.

A waypoint 25 m away handed to the NMPC as its target is a 25 m step: every solve saturates the tilt, the
vehicle reaches whatever speed that gives, and the swing at the far end is the price. Steering at a point
that runs ahead along the leg keeps the position error (and so the cruise speed) what the weights were tuned
for, and keeps the vehicle on the straight line the mission file drew (the fence was drawn around it).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["lead_point"]

FloatArray = npt.NDArray[np.float64]


def lead_point(start: FloatArray, goal: FloatArray, position: FloatArray, lead_m: float) -> FloatArray:
    """The point lead_m along the leg start -> goal beyond the vehicle's projection on it, never past goal."""
    leg = goal - start
    length = float(np.linalg.norm(leg))
    if length < 1e-6:
        return goal.copy()
    along = leg / length
    reached = min(max(float((position - start) @ along), 0.0), length)
    return start + along * min(reached + lead_m, length)
