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

    def irradiance(self, ground_W: FloatArray, casters: Casters) -> FloatArray:
        """The light on each ground point (N, 3) as a share of full sun: 1 in the sun, ambient in full shadow."""
        s = self.towards_sun_W
        e1 = np.cross(s, [0.0, 0.0, 1.0]) if abs(s[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
        e1 = e1 / np.linalg.norm(e1)
        e2 = np.cross(s, e1)
        # Along the sun's rays everything projects to a plane across them: a ground point is shadowed by
        # what its point in that plane falls inside, and blurred by its distance up the ray.
        basis = np.stack([e1, e2], axis=1)
        p = ground_W @ basis
        cover = np.zeros(ground_W.shape[0])
        for centre, radius in casters.spheres:
            lam = (centre - ground_W) @ s
            d = np.linalg.norm(p - centre @ basis, axis=1)
            blur = np.maximum(lam * SUN_DIAMETER_RAD, 1e-4)
            cover = np.maximum(cover, np.where(lam > 0, np.clip((radius - d) / blur + 0.5, 0.0, 1.0), 0.0))
        for a, b, diameter in casters.segments:
            a2, b2 = a @ basis, b @ basis
            ab = b2 - a2
            t = np.clip(((p - a2) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            d = np.linalg.norm(p - (a2 + t[:, None] * ab), axis=1)
            lam = (a + t[:, None] * (b - a) - ground_W) @ s
            blur = np.maximum(lam * SUN_DIAMETER_RAD, 1e-4)
            # A caster thinner than the penumbra hides only part of the sun's disc anywhere in its shadow.
            spread = np.maximum(blur, diameter)
            strength = diameter / spread
            shade = strength * np.clip((0.5 * spread - d) / blur + 0.5, 0.0, 1.0)
            cover = np.maximum(cover, np.where(lam > 0, shade, 0.0))
        out: FloatArray = 1.0 - (1.0 - self.ambient) * cover
        return out
