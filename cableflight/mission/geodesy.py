"""WGS-84 geodetic coordinates <-> a local ENU frame at home (exact, through ECEF; no flat-earth error)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["enu_from_geodetic", "geodetic_from_enu"]

FloatArray = npt.NDArray[np.float64]
_A = 6378137.0  # semi-major axis, m
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


def _ecef(lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_m: npt.ArrayLike) -> FloatArray:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    h = np.asarray(alt_m, dtype=float)
    return np.stack([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - _E2) + h) * np.sin(lat)], axis=-1)


def _enu_basis(lat_deg: float, lon_deg: float) -> FloatArray:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    return np.array([
        [-np.sin(lon), np.cos(lon), 0.0],
        [-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), np.cos(lat)],
        [np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)],
    ])


def enu_from_geodetic(lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_m: npt.ArrayLike,
                      home: tuple[float, float, float]) -> FloatArray:
    """Points (deg, deg, m above the ellipsoid or any datum shared with home) in ENU metres from home."""
    d = _ecef(lat_deg, lon_deg, alt_m) - _ecef(*home)
    return np.asarray(d @ _enu_basis(home[0], home[1]).T)


def geodetic_from_enu(enu_m: npt.ArrayLike, home: tuple[float, float, float]) -> FloatArray:
    """The inverse: (lat_deg, lon_deg, alt_m) of ENU points, by Bowring's iteration (sub-mm in 3 steps)."""
    p = np.asarray(enu_m, dtype=float) @ _enu_basis(home[0], home[1]) + _ecef(*home)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    lon = np.arctan2(y, x)
    r = np.hypot(x, y)
    lat = np.arctan2(z, r * (1.0 - _E2))
    for _ in range(5):
        n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
        alt = r / np.cos(lat) - n
        lat = np.arctan2(z, r * (1.0 - _E2 * n / (n + alt)))
    n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    alt = r / np.cos(lat) - n
    return np.stack([np.degrees(lat), np.degrees(lon), alt], axis=-1)
