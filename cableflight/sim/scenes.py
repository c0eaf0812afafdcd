"""Simulated flights for the event camera: the indoor rig and an outdoor flight, drawn from a seed.

indoor: the pivot and the camera are fixed (W = B), the load is released from an angle, and the floor is
still, so only the cable, the load and sensor noise make events (the paper's Vicon set-up).
outdoor: the pivot rides on a vehicle that manoeuvres and tilts 8 m above textured ground, so the whole
image moves and the ground makes most of the events (the paper's field set-up).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from cableflight.config import CableConfig, CameraConfig, Config, EstimatorConfig, MountConfig
from cableflight.estimation.camera import CameraModel
from cableflight.events.types import EVENT_DTYPE, EventArray
from cableflight.frames import cable_angles, cable_rates, cable_vector, rotation_zyx
from cableflight.sim.dvs import DvsParameters, DvsSensor
from cableflight.sim.grounds import GROUNDS, GroundKind, make_ground
from cableflight.sim.motion import HoverAt, VehicleMotion, WanderingFlight
from cableflight.sim.pendulum import PendulumState, step_pendulum
from cableflight.sim.render import CameraPose, GroundTexture, SceneRenderer
from cableflight.sim.sunlight import Sunlight

__all__ = ["GROUNDS", "MOTIONS", "OUTDOOR_DVS", "SCENES", "OutdoorVariant", "SceneSpec", "SimulatedScene",
           "make_scene", "simulate"]

FloatArray = npt.NDArray[np.float64]
SceneName = Literal["indoor", "outdoor"]
MotionKind = Literal["hover", "cruise", "aggressive"]
MOTIONS: tuple[str, ...] = get_args(MotionKind)
# Speed (m/s) and manoeuvre periods (s) of each kind of flight: a hover holds position within
# centimetres, a transport flight cruises, an aggressive one reverses every few seconds.
_FLIGHT: dict[str, tuple[float, tuple[float, float]]] = {
    "hover": (0.05, (8.0, 16.0)),
    "cruise": (1.2, (8.0, 16.0)),
    "aggressive": (1.5, (4.0, 8.0)),
}


@dataclass(frozen=True, slots=True)
class SceneSpec:
    """Everything a simulated recording is made from."""

    name: str
    config: Config
    motion: VehicleMotion
    ground: GroundTexture
    ground_z_m: float
    initial: PendulumState
    dvs: DvsParameters
    cable_reflectance: float
    load_reflectance: float
    load_radius_m: float
    damping_per_s: float = 0.05
    render_step_us: int = 1000
    substeps: int = 4
    cable_visible: bool = True  # False: the same flight with nothing hanging in view (no-cable scenes)
    sun: Sunlight | None = None  # outdoors: the shadows of the vehicle, the cable and the load
    flicker_depth: float = 0.0  # mains-lit rooms: the light's swing about its mean (0.05 = 5 %)
    flicker_hz: float = 100.0  # twice the mains frequency


@dataclass(slots=True)
class SimulatedScene:
    """A recording: events, and the truth and attitude sampled at every render step."""

    events: EventArray
    t_us: npt.NDArray[np.int64]
    truth: FloatArray  # (k, 4): phi_L, theta_L, phi_L_dot, theta_L_dot in W
    attitude: FloatArray  # (k, 3): roll, pitch, yaw of B in W
    config: Config
    stats: dict[str, float] = field(default_factory=dict)


def _initial_state(rng: np.random.Generator, max_deg: float) -> PendulumState:
    """Released from an angle, with a small sideways push so the swing is elliptical and uses both axes."""
    phi, theta = np.deg2rad(rng.uniform(0.5, 1.0, 2) * max_deg * rng.choice([-1, 1], 2))
    n = cable_vector(phi, theta)
    push = np.cross(n, rng.normal(size=3))
    push *= np.deg2rad(rng.uniform(5, 20)) / np.linalg.norm(push)
    return PendulumState(n, push - n * float(n @ push))


def _indoor(rng: np.random.Generator) -> SceneSpec:
    config = Config(
        camera=CameraConfig(),
        mount=MountConfig(),
        cable=CableConfig(length_m=1.7, diameter_m=0.008, end_offset_m=0.04),
        # Table II's indoor voxels but 5 ms bins, not 10: the end along the cable is sharper in time,
        # which lowered the theta_L error in simulation (0.8-0.96 deg against 0.9-1.06 on seeds 1-3).
        estimator=EstimatorConfig(
            voxel_u_px=5, voxel_v_px=5, voxel_ms=5.0, cluster_tolerance_px=8.0, time_scale_px_per_ms=0.5
        ),
    )
    return SceneSpec(
        name="indoor",
        config=config,
        motion=HoverAt((0.0, 0.0, 3.0)),
        ground=GroundTexture.noise(rng, 1024, 0.01, beta=1.2, mean=0.45, log_contrast=0.25),
        ground_z_m=0.0,
        initial=_initial_state(rng, 16.0),
        dvs=DvsParameters(),
        cable_reflectance=0.06,
        load_reflectance=0.10,
        load_radius_m=0.04,
    )


LOAD_CLEARANCE_M = 1.0  # the load hangs at least this far above the ground
# Outdoors: a sensitive threshold and the FPGA's background-activity filter on (little noise left).
OUTDOOR_DVS = DvsParameters(threshold=0.15, noise_rate_hz=0.1)


@dataclass(frozen=True, slots=True)
class OutdoorVariant:
    """What an outdoor scene may change: the ground under it, the flight's height, the cable in view."""

    ground: GroundKind = "blobs"
    height_m: float = 8.0
    cable_visible: bool = True
    motion: MotionKind = "cruise"
    sun: bool = True


def _outdoor(rng: np.random.Generator, variant: OutdoorVariant = OutdoorVariant()) -> SceneSpec:
    config = Config(
        camera=CameraConfig(),
        mount=MountConfig(),
        # The field set-up's 3.8 m line, shortened where the vehicle flies too low for it to hang clear.
        cable=CableConfig(length_m=min(3.8, variant.height_m - LOAD_CLEARANCE_M), diameter_m=0.012,
                          end_offset_m=0.08),
        estimator=EstimatorConfig(load_tip_radius_m=0.08),  # Table II's outdoor voxels are the default
    )
    motion = WanderingFlight.random(rng, variant.height_m, *_FLIGHT[variant.motion])
    ground = make_ground(variant.ground, rng, variant.height_m, config.camera.fx)
    initial = _initial_state(rng, 8.0)
    # Drawn last, so that the seeds scored before the sun shone draw the same flight, ground and swing.
    sun = Sunlight.random(rng) if variant.sun else None
    return SceneSpec(
        name="outdoor",
        config=config,
        motion=motion,
        ground=ground,
        ground_z_m=0.0,
        initial=initial,
        dvs=OUTDOOR_DVS,
        cable_reflectance=0.05,
        load_reflectance=0.08,
        load_radius_m=0.08,
        # Air drag on a 0.5 kg bag at these speeds; without it the wandering flight pumps swings of 30+ deg.
        damping_per_s=0.2,
        cable_visible=variant.cable_visible,
        sun=sun,
    )


SCENES: dict[str, Callable[[np.random.Generator], SceneSpec]] = {"indoor": _indoor, "outdoor": _outdoor}


def make_scene(name: str, seed: int, variant: OutdoorVariant | None = None) -> SceneSpec:
    """The named scene drawn from a seed; an outdoor scene as the variant asks (today's by default)."""
    rng = np.random.default_rng(seed)
    if variant is not None:
        if name != "outdoor":
            raise ValueError(f"only the outdoor scene has variants (ground, height, cable), not {name!r}")
        return _outdoor(rng, variant)
    return SCENES[name](rng)


def _pose(spec: SceneSpec, t_s: float) -> tuple[CameraPose, FloatArray, FloatArray]:
    """Camera pose, pivot position and R_WB at t_s."""
    R_WB = rotation_zyx(*spec.motion.attitude(t_s))
    x = spec.motion.position(t_s)
    mount = spec.config.mount
    centre = x + R_WB @ np.asarray(mount.t_BC)
    pivot = x + R_WB @ np.asarray(spec.config.cable.attach_B)
    return CameraPose(centre, R_WB @ np.asarray(mount.R_BC)), pivot, R_WB


def _pivot_accel(spec: SceneSpec) -> Callable[[float], FloatArray]:
    """Pivot acceleration; an attachment off the CoM adds the rotational terms by differencing."""
    attach = np.asarray(spec.config.cable.attach_B)
    if not attach.any():
        return spec.motion.acceleration
    h = 1e-3

    def accel(t: float) -> FloatArray:
        p = [_pose(spec, t + k * h)[1] for k in (-1, 0, 1)]
        return np.asarray((p[0] - 2 * p[1] + p[2]) / h**2)

    return accel


def simulate(spec: SceneSpec, duration_s: float, seed: int,
             progress: Callable[[float], None] | None = None) -> SimulatedScene:
    """Render, integrate and sense for duration_s; events are time-ordered integer microseconds."""
    cam_cfg = spec.config.camera
    camera = CameraModel(cam_cfg.fx, cam_cfg.fy, cam_cfg.cx, cam_cfg.cy, cam_cfg.width, cam_cfg.height,
                         cam_cfg.distortion)
    renderer = SceneRenderer(camera, spec.ground, spec.ground_z_m, spec.cable_reflectance, spec.load_reflectance,
                             spec.sun)
    sensor = DvsSensor(cam_cfg.width, cam_cfg.height, spec.dvs, np.random.default_rng(seed + 7919))
    cable = spec.config.cable
    accel = _pivot_accel(spec)
    steps = round(duration_s * 1e6 / spec.render_step_us)
    dt_sub = spec.render_step_us / 1e6 / spec.substeps
    state = spec.initial
    t_us = np.arange(steps + 1, dtype=np.int64) * spec.render_step_us
    n_W, n_dot_W, attitude = np.empty((steps + 1, 3)), np.empty((steps + 1, 3)), np.empty((steps + 1, 3))
    chunks: list[EventArray] = []
    for k in range(steps + 1):
        t_s = t_us[k] / 1e6
        if k:
            for j in range(spec.substeps):
                state = step_pendulum(state, dt_sub, cable.length_m + spec.load_radius_m, accel,
                                      t_s - (spec.substeps - j) * dt_sub, spec.damping_per_s)
        pose, pivot, _ = _pose(spec, t_s)
        image = renderer.render(pose, pivot, state.n, cable.length_m, cable.diameter_m, spec.load_radius_m,
                                with_cable=spec.cable_visible)
        if spec.flicker_depth:
            # The lamp lights everything in view alike: its swing adds the same log change to every pixel.
            image = image + math.log1p(spec.flicker_depth * math.sin(2 * math.pi * spec.flicker_hz * t_s))
        if k == 0:
            sensor.reset(image, int(t_us[0]))
        else:
            chunks.append(sensor.step(image, int(t_us[k])))
        n_W[k], n_dot_W[k] = state.n, state.n_dot
        attitude[k] = spec.motion.attitude(t_s)
        if progress is not None and k % 100 == 0:
            progress(k / steps)
    events = np.concatenate(chunks) if chunks else np.empty(0, dtype=EVENT_DTYPE)
    phi, theta = cable_angles(n_W)
    phi_dot, theta_dot = cable_rates(n_W, n_dot_W)
    truth = np.column_stack([phi, theta, phi_dot, theta_dot])
    rate = events.shape[0] / duration_s if duration_s > 0 else 0.0
    stats = {"events": float(events.shape[0]), "events_per_s": rate}
    return SimulatedScene(events, t_us, truth, attitude, spec.config, stats)
