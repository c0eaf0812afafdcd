"""The ground under the outdoor camera, as kinds a user can name: what real ground looks like from above.

Real outdoor ground (grass, gravel, paving) seen from 3-15 m at 2-5 cm a pixel is texture down to the
pixel: its spectrum falls as 1/f (natural images' amplitude spectrum), so every voxel the camera sweeps
over holds events of both polarities. The "blobs" ground the simulator started with (a steep 1/f^2.2
spectrum) is smooth at the pixel and makes far fewer. A kind's finest detail is given in image pixels
at the flight's height (ground sample distance = height / fx), so the texture is as fine in the image
at 3 m as at 12 m.

"grass" and "gravel" are photographs of real ground (scikit-image ships them), at the size they were
taken at (a grass photo half a metre across, a gravel one 0.45 m: pebbles of 1-3 cm), averaged down to
a texel a camera pixel at the flight's height, laid as overlapping tiles turned and flipped at random
and cross-faded (a repeated photograph would be a lattice the eye and the detector could lock onto),
and under patches of brighter and darker ground metres across, as a lawn or a gravel path has.

"lines" adds straight painted lines to the fine ground: one along the vehicle's x axis through the point
below it at the start (its image passes through the attachment point's image, as the cable's does: the
one ground feature shaped like a candidate cable), and one across it.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from cableflight.sim.render import GroundTexture, noise_field

__all__ = ["GROUNDS", "PHOTOS", "GroundKind", "make_ground", "paint_line", "photo_ground"]

FloatArray = npt.NDArray[np.float64]
GroundKind = Literal["blobs", "plain", "fine", "lines", "grass", "gravel"]
GROUNDS: tuple[str, ...] = get_args(GroundKind)

TEXTURE_SIZE = 2048
# Natural ground: amplitude spectrum ~ 1/f, and a log-reflectance spread of about half a decade.
FINE_BETA = 1.0
FINE_LOG_CONTRAST = 0.6
FINE_TEXEL_PX = 1.0
PAINT_WIDTH_M = 0.10
PAINT_REFLECTANCE = 0.85
# Each photograph: its name in skimage.data, the width of ground it shows (m) and that ground's albedo.
PHOTOS: dict[str, tuple[str, float, float]] = {"grass": ("grass", 0.5, 0.22), "gravel": ("gravel", 0.45, 0.3)}
PATCH_LOG_CONTRAST = 0.25  # worn and lush, wet and dry: a quarter of a decade's spread over metres
PATCH_BETA = 2.0


def make_ground(kind: GroundKind, rng: np.random.Generator, height_m: float, fx: float) -> GroundTexture:
    """The ground of this kind for a camera of focal length fx (px) flying height_m above it."""
    if kind == "blobs":
        return GroundTexture.noise(rng, TEXTURE_SIZE, 0.006, beta=2.2, mean=0.3, log_contrast=3.2)
    if kind == "plain":
        return GroundTexture.noise(rng, 64, 0.1, beta=1.0, mean=0.3, log_contrast=0.0)
    if kind in PHOTOS:
        return photo_ground(kind, rng, height_m, fx)
    gsd_m = height_m / fx
    ground = GroundTexture.noise(rng, TEXTURE_SIZE, FINE_TEXEL_PX * gsd_m, beta=FINE_BETA, mean=0.3,
                                 log_contrast=FINE_LOG_CONTRAST)
    if kind == "lines":
        paint_line(ground, (0.0, 0.0), (1.0, 0.0), PAINT_WIDTH_M, PAINT_REFLECTANCE)
        paint_line(ground, (2.0, 0.0), (0.0, 1.0), PAINT_WIDTH_M, PAINT_REFLECTANCE)
    return ground


def photo_ground(kind: str, rng: np.random.Generator, height_m: float, fx: float) -> GroundTexture:
    """Ground from a photograph (PHOTOS), at its own scale, as seen from height_m by a lens of fx px."""
    import skimage.data
    import skimage.transform

    name, width_m, albedo = PHOTOS[kind]
    photo = np.asarray(getattr(skimage.data, name)(), dtype=np.float64) / 255.0
    linear = photo**2.2  # the file's values are gamma-encoded (sRGB), not radiance
    # A texel a camera pixel where the camera looks straight down: what is finer than a pixel is
    # averaged away, as the pixel's area averages it, and sampling bilinearly blurs as a lens of a
    # pixel's spread does.
    texel_goal_m = height_m / fx
    photo_px = 2 ** int(np.clip(np.ceil(np.log2(width_m / texel_goal_m)), 4, np.log2(photo.shape[0])))
    scaled = linear if photo_px >= photo.shape[0] else skimage.transform.resize(  # type: ignore[no-untyped-call]
        linear, (photo_px, photo_px), anti_aliasing=True)
    texture = np.exp(_blended(np.log(np.maximum(scaled, 1e-3)), rng))
    patches = np.exp(PATCH_LOG_CONTRAST * noise_field(rng, TEXTURE_SIZE, PATCH_BETA))
    return GroundTexture(albedo * texture / texture.mean() * patches, width_m / photo_px)


def _blended(photo: FloatArray, rng: np.random.Generator) -> FloatArray:
    """A periodic TEXTURE_SIZE square of tiles half the photograph's size, each cut from it at random and
    turned at random, laid every half tile and cross-faded by sin^2 windows (which sum to one): no seams
    and no repeat for a lattice to show."""
    n, size = photo.shape[0] // 2, TEXTURE_SIZE
    half = n // 2
    window = np.sin(np.pi * (np.arange(n) + 0.5) / n) ** 2
    weight = window[:, None] * window[None, :]
    big = np.zeros((size + half, size + half))
    for i in range(size // half):
        for j in range(size // half):
            r, c = rng.integers(0, photo.shape[0] - n + 1, 2)
            tile = _turned(photo[r : r + n, c : c + n], int(rng.integers(8)))
            big[i * half : i * half + n, j * half : j * half + n] += weight * tile
    out = big[:size, :size].copy()  # what ran past the far edges wraps round to the near ones
    out[:half, :] += big[size:, :size]
    out[:, :half] += big[:size, size:]
    out[:half, :half] += big[size:, size:]
    return out


def _turned(tile: FloatArray, k: int) -> FloatArray:
    """One of the square's eight symmetries: k % 4 quarter turns, flipped when k >= 4."""
    turned = np.rot90(tile, k % 4)
    return np.fliplr(turned) if k >= 4 else turned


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
