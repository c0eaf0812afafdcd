"""The ground kinds under the outdoor camera: what each one is, at the scale the height gives."""

from __future__ import annotations

import numpy as np

from cableflight.sim.grounds import PAINT_REFLECTANCE, make_ground
from cableflight.sim.scenes import OutdoorVariant, make_scene, simulate


def test_fine_ground_has_its_detail_at_the_pixel_whatever_the_height() -> None:
    """The finest texel is one pixel at the flight's height: 3 m and 12 m give textures 4x apart in metres."""
    low = make_ground("fine", np.random.default_rng(1), 3.0, 250.0)
    high = make_ground("fine", np.random.default_rng(1), 12.0, 250.0)
    assert np.isclose(low.texel_m, 3.0 / 250.0) and np.isclose(high.texel_m, 12.0 / 250.0)
    # A 1/f spectrum keeps contrast at the finest scale: neighbouring texels differ as much as the blobs' do
    # over many texels.
    blobs = make_ground("blobs", np.random.default_rng(1), 8.0, 250.0)
    def fine_contrast(r: np.ndarray) -> float:
        log = np.log(r)
        return float(np.abs(np.diff(log, axis=1)).mean() / log.std())
    assert fine_contrast(low.reflectance) > 5 * fine_contrast(blobs.reflectance)


def test_lines_are_painted_through_the_start_and_across() -> None:
    ground = make_ground("lines", np.random.default_rng(2), 8.0, 250.0)
    x = np.linspace(-5.0, 5.0, 41)
    on_x_axis = ground.sample(x, np.zeros_like(x))
    assert np.all(on_x_axis > 0.8 * PAINT_REFLECTANCE)
    off = ground.sample(x, np.full_like(x, 1.0))
    assert np.median(off) < 0.5 * PAINT_REFLECTANCE


def test_a_scene_without_cable_renders_the_ground_alone() -> None:
    """The same flight over the same ground, nothing hanging: the renderer draws the ground only."""
    spec = make_scene("outdoor", 3, OutdoorVariant(ground="fine", cable_visible=False))
    with_cable = make_scene("outdoor", 3, OutdoorVariant(ground="fine"))
    assert not spec.cable_visible and with_cable.cable_visible
    assert np.array_equal(spec.ground.reflectance, with_cable.ground.reflectance)
    scene, seen = simulate(spec, 0.02, 3), simulate(with_cable, 0.02, 3)
    assert 0 < scene.events.shape[0] < seen.events.shape[0]  # the ground moves; the cable adds its own
    assert np.array_equal(scene.truth, seen.truth)  # the load still swings, out of view


def test_the_default_outdoor_scene_is_unchanged_by_the_variants() -> None:
    """Seeds scored before the ground kinds existed draw the same scene."""
    default, blobs = make_scene("outdoor", 5), make_scene("outdoor", 5, OutdoorVariant())
    assert np.array_equal(default.ground.reflectance, blobs.ground.reflectance)
    assert np.array_equal(default.initial.n, blobs.initial.n)
    assert np.array_equal(default.motion.position(1.0), blobs.motion.position(1.0))
