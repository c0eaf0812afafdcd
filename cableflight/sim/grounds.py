"""The ground under the outdoor camera, as kinds a user can name: what real ground looks like from above.

Real outdoor ground (grass, gravel, paving) seen from 3-15 m at 2-5 cm a pixel is texture down to the
pixel: its spectrum falls as 1/f (natural images' amplitude spectrum), so every voxel the camera sweeps
over holds events of both polarities. The "blobs" ground the simulator started with (a steep 1/f^2.2
spectrum) is smooth at the pixel and makes far fewer. A kind's finest detail is given in image pixels
at the flight's height (ground sample distance = height / fx), so the texture is as fine in the image
at 3 m as at 12 m.

"lines" adds straight painted lines to the fine ground: one along the vehicle's x axis through the point
below it at the start (its image passes through the attachment point's image, as the cable's does: the
one ground feature shaped like a candidate cable), and one across it.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from cableflight.sim.render import GroundTexture

__all__ = ["GROUNDS", "GroundKind", "make_ground", "paint_line"]

FloatArray = npt.NDArray[np.float64]
GroundKind = Literal["blobs", "plain", "fine", "lines"]
GROUNDS: tuple[str, ...] = get_args(GroundKind)

TEXTURE_SIZE = 2048
# Natural ground: amplitude spectrum ~ 1/f, and a log-reflectance spread of about half a decade.
FINE_BETA = 1.0
FINE_LOG_CONTRAST = 0.6
FINE_TEXEL_PX = 1.0
PAINT_WIDTH_M = 0.10
PAINT_REFLECTANCE = 0.85


def make_ground(kind: GroundKind, rng: np.random.Generator, height_m: float, fx: float) -> GroundTexture:
    """The ground of this kind for a camera of focal length fx (px) flying height_m above it."""
    if kind == "blobs":
        return GroundTexture(rng, TEXTURE_SIZE, 0.006, beta=2.2, mean=0.3, log_contrast=3.2)
    if kind == "plain":
        return GroundTexture(rng, 64, 0.1, beta=1.0, mean=0.3, log_contrast=0.0)
    gsd_m = height_m / fx
    ground = GroundTexture(rng, TEXTURE_SIZE, FINE_TEXEL_PX * gsd_m, beta=FINE_BETA, mean=0.3,
                           log_contrast=FINE_LOG_CONTRAST)
    if kind == "lines":
        paint_line(ground, (0.0, 0.0), (1.0, 0.0), PAINT_WIDTH_M, PAINT_REFLECTANCE)
        paint_line(ground, (2.0, 0.0), (0.0, 1.0), PAINT_WIDTH_M, PAINT_REFLECTANCE)
    return ground


def paint_line(ground: GroundTexture, point_m: tuple[float, float], direction: tuple[float, float],
               width_m: float, reflectance: float) -> None:
    """Paint a straight line of width_m through point_m (W, x east y north) onto the periodic texture."""
    n, texel = ground.size_px, ground.texel_m
    period = n * texel
    centres = (np.arange(n) + 0.5) * texel
    dx = (centres[None, :] - point_m[0] + period / 2) % period - period / 2
    dy = (centres[:, None] - point_m[1] + period / 2) % period - period / 2
    d = np.asarray(direction, dtype=float) / np.hypot(*direction)
    across = np.abs(-dx * d[1] + dy * d[0])
    cover = np.clip((width_m / 2 - across) / texel + 0.5, 0.0, 1.0)
    ground.reflectance *= 1.0 - cover
    ground.reflectance += reflectance * cover
