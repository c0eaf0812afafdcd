"""The ground kinds under the outdoor camera: what each one is, at the scale the height gives."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cableflight.sim.grounds import PAINT_REFLECTANCE, PHOTOS, make_ground
from cableflight.sim.scenes import LOAD_CLEARANCE_M, OutdoorVariant, make_scene, simulate
from cableflight.sim.sunlight import Casters, Sunlight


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


def test_photographed_ground_is_at_its_own_scale_and_shows_no_lattice() -> None:
    """A texel is at most a camera pixel at the flight's height, the photograph keeps its size in metres,
    and the tiles cut from it at random do not repeat: the texture shifted by a tile is unlike itself."""
    for kind in ("grass", "gravel"):
        for height in (3.0, 12.0):
            ground = make_ground(kind, np.random.default_rng(4), height, 250.0)  # type: ignore[arg-type]
            _, width_m, albedo = PHOTOS[kind]
            assert 0.5 * height / 250.0 < ground.texel_m <= height / 250.0
            assert abs(ground.mean - albedo) < 0.05 * albedo
            log = np.log(ground.reflectance)
            # The detail (less its four neighbours' mean): a photograph laid as repeated tiles would
            # correlate with itself one tile on as well as in place.
            detail = log - 0.25 * sum(np.roll(log, k, axis) for k in (-1, 1) for axis in (0, 1))
            tile = round(0.5 * width_m / ground.texel_m)  # the tiles are half the photograph
            for shift in (tile, 2 * tile):
                moved = np.roll(detail, shift, axis=1)
                assert abs(np.corrcoef(detail.ravel(), moved.ravel())[0, 1]) < 0.1, (kind, height, shift)


def test_the_sun_casts_the_vehicle_cable_and_load_shadows() -> None:
    """Straight down the sun's ray from a caster the ground keeps the sky's share; a cable thinner than its
    penumbra only dims its shadow; away from the casters the ground is in full sun."""
    sun = Sunlight.at(60.0, 30.0, ambient=0.3)
    s = sun.towards_sun_W
    vehicle = np.array([0.0, 0.0, 6.0])
    top, end = vehicle, vehicle + np.array([0.0, 0.0, -3.8])
    load = end + np.array([0.0, 0.0, -0.08])

    def below(point: np.ndarray) -> np.ndarray:
        return point - point[2] / s[2] * s  # where its shadow falls on z = 0

    mid_cable = 0.5 * (top + end)
    points = np.stack([below(vehicle), below(load), below(mid_cable), np.array([20.0, -20.0, 0.0])])
    casters = Casters(spheres=((vehicle, 0.3), (load, 0.08)), segments=((top, end, 0.012),))
    light = sun.irradiance(points[:, 0], points[:, 1], 0.0, casters)
    assert np.allclose(light[:2], 0.3, atol=0.02)
    # 4 m up the ray from the ground the sun's disc is 3.7 cm across: a 12 mm cable hides about a third.
    assert 0.6 < light[2] < 0.9
    assert light[3] == 1.0


def test_outdoor_scenes_have_a_sun_unless_overcast_and_low_flights_a_shorter_line() -> None:
    sunny = make_scene("outdoor", 6, OutdoorVariant(ground="grass", height_m=3.0))
    overcast = make_scene("outdoor", 6, OutdoorVariant(ground="grass", height_m=3.0, sun=False))
    assert sunny.sun is not None and overcast.sun is None
    assert sunny.config.cable.length_m <= 3.0 - LOAD_CLEARANCE_M
    assert make_scene("outdoor", 6).config.cable.length_m == 3.8
    shaded, plain = simulate(sunny, 0.02, 6), simulate(overcast, 0.02, 6)
    assert np.array_equal(shaded.truth, plain.truth) and shaded.events.shape[0] != plain.events.shape[0]


def test_a_flickering_lamp_makes_the_still_floor_fire() -> None:
    """Under a lamp swinging 20 % at 100 Hz every pixel's log intensity swings by 0.4, past the sensor's
    threshold (0.25): a still floor fires twice a cycle, far more than under steady light."""
    steady = make_scene("indoor", 2)
    lamp = replace(steady, flicker_depth=0.20)
    quiet, flicker = simulate(steady, 0.05, 2), simulate(lamp, 0.05, 2)
    assert flicker.events.shape[0] > 5 * quiet.events.shape[0]
