"""The sun on outdoor ground, and the shadows the vehicle, the cable and the load cast on it.

A shadow is what the ground keeps of its light where the sun's disc is hidden: the sky's share
(ambient) under a body wider than the penumbra, less under a thin caster. The sun is 0.53 deg across,
so a caster lambda metres above the ground along the sun's ray blurs its shadow's edge over
lambda x 0.0093 m: at 4-8 m that is 4-7 cm, wider than a 12 mm cable, whose shadow is then a faint
smear rather than a line. Seen from the vehicle, its own shadow is nearly still in the image while the
ground runs through it, and the cable's shadow is a line that swings with the cable but does not pass
through the attachment point's image: both are what the detector must not take for the cable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["Casters", "Sunlight"]

FloatArray = npt.NDArray[np.float64]
SUN_DIAMETER_RAD = math.radians(0.53)


@dataclass(frozen=True, slots=True)
class Casters:
    """What stands between the sun and the ground: spheres (centre W, radius m) and segments (a, b, diameter)."""

    spheres: tuple[tuple[FloatArray, float], ...] = ()
    segments: tuple[tuple[FloatArray, FloatArray, float], ...] = ()


@dataclass(frozen=True, slots=True)
class Sunlight:
    """The sun's direction (unit, W, towards the sun) and the sky's share of the ground's light."""

    towards_sun_W: FloatArray
    ambient: float

    @classmethod
    def at(cls, elevation_deg: float, azimuth_deg: float, ambient: float) -> Sunlight:
        """The sun elevation_deg above the horizon, azimuth_deg from east towards north (W is x east, y north)."""
        if not 0.0 < elevation_deg <= 90.0:
            raise ValueError(f"the sun's elevation must be in (0, 90] deg, got {elevation_deg}")
        el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
        return cls(np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]), ambient)

    @classmethod
    def random(cls, rng: np.random.Generator) -> Sunlight:
        """A clear day between mid-morning and noon at mid latitudes; the sky's share of a clear sky's light."""
        return cls.at(float(rng.uniform(35.0, 70.0)), float(rng.uniform(0.0, 360.0)), float(rng.uniform(0.25, 0.4)))

    def irradiance(self, x_m: FloatArray, y_m: FloatArray, ground_z_m: float, casters: Casters) -> FloatArray:
        """The light on the ground points (x_m, y_m) of the plane z = ground_z_m as a share of full sun: 1 in
        the sun, ambient in full shadow."""
        s = self.towards_sun_W
        e1 = np.cross(s, [0.0, 0.0, 1.0]) if abs(s[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
        e1 = e1 / np.linalg.norm(e1)
        e2 = np.cross(s, e1)
        # Along the sun's rays everything projects to a plane across them: a ground point is shadowed by
        # what its point in that plane falls inside, and blurred by its distance up the ray. Only the
        # points near a caster's outline in that plane are worked out (a shadow covers little of a frame).
        p1, p2, up = (x_m * e[0] + y_m * e[1] + ground_z_m * e[2] for e in (e1, e2, s))
        cover = np.zeros(x_m.shape[0])
        for centre, radius in casters.spheres:
            c1, c2, cs = float(centre @ e1), float(centre @ e2), float(centre @ s)
            near = _near(p1, p2, (c1, c1), (c2, c2), radius + MAX_BLUR_M)
            d = np.hypot(p1[near] - c1, p2[near] - c2)
            lam = cs - up[near]
            blur = np.maximum(lam * SUN_DIAMETER_RAD, 1e-4)
            shade = np.where(lam > 0, np.clip((radius - d) / blur + 0.5, 0.0, 1.0), 0.0)
            cover[near] = np.maximum(cover[near], shade)
        for a, b, diameter in casters.segments:
            a1, a2, b1, b2 = float(a @ e1), float(a @ e2), float(b @ e1), float(b @ e2)
            near = _near(p1, p2, (a1, b1), (a2, b2), 0.5 * diameter + MAX_BLUR_M)
            d1, d2 = b1 - a1, b2 - a2
            t = np.clip(((p1[near] - a1) * d1 + (p2[near] - a2) * d2) / max(d1 * d1 + d2 * d2, 1e-12), 0.0, 1.0)
            d = np.hypot(p1[near] - (a1 + t * d1), p2[near] - (a2 + t * d2))
            lam = float(a @ s) + t * float((b - a) @ s) - up[near]
            blur = np.maximum(lam * SUN_DIAMETER_RAD, 1e-4)
            # A caster thinner than the penumbra hides only part of the sun's disc anywhere in its shadow.
            spread = np.maximum(blur, diameter)
            shade = (diameter / spread) * np.clip((0.5 * spread - d) / blur + 0.5, 0.0, 1.0)
            cover[near] = np.maximum(cover[near], np.where(lam > 0, shade, 0.0))
        out: FloatArray = 1.0 - (1.0 - self.ambient) * cover
        return out


# The widest penumbra worked out: a caster 20 m up the sun's ray from the ground.
MAX_BLUR_M = 20.0 * SUN_DIAMETER_RAD


def _near(p1: FloatArray, p2: FloatArray, span1: tuple[float, float], span2: tuple[float, float],
          margin: float) -> npt.NDArray[np.intp]:
    """Indices of the points within margin of the box spanning span1 x span2 (in the plane across the sun)."""
    inside = ((p1 > min(span1) - margin) & (p1 < max(span1) + margin) & (p2 > min(span2) - margin)
              & (p2 < max(span2) + margin))
    return np.flatnonzero(inside)
