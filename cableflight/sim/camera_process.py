"""The simulated event camera as a device: its own process, pose samples in, events out by shared memory.

Rendering a 346 x 260 frame costs milliseconds of numpy, so in the daemon's process it would starve the
event loop and in a thread it would hold the GIL the control loop needs: it runs in a spawned process, as
the DAVIS runs on its own silicon. The daemon sends the vehicle's pose and the cable's direction as they
arrive from the (simulated) autopilot; the camera renders every `render_step_us` of that clock, interpolating
between the two samples around each frame, and writes the events into an `EventRing` the daemon reads, as
it reads the DAVIS's transfers. If rendering falls behind the samples by more than `max_lag_us` the camera
skips ahead (the sensor integrates the whole change into one frame) and counts the skip, so a slow machine
gives coarser events, never ever-older ones.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import queue
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from cableflight.config import Config
from cableflight.events.ring import EventRing, RingHandle
from cableflight.events.types import EventArray
from cableflight.parent_watch import parent_alive
from cableflight.sim.grounds import make_ground
from cableflight.sim.live_camera import LiveCamera
from cableflight.sim.render import GroundTexture
from cableflight.sim.scenes import OUTDOOR_DVS, make_scene

__all__ = ["PoseSample", "SimCameraProcess"]

POSE_QUEUE = 256
MAX_LAG_US = 100_000
# A plain surface (concrete, snow, a mown field from a few metres: texture under the pixels' 0.25 contrast
# threshold gives no events anyway, so it is not rendered; the pixels' noise and hot pixels remain). The
# textured outdoor ground is the estimator benchmark's hard case; rendering it live needs more than a core.
GROUND_LOG_CONTRAST = 0.0
_FRAMES, _SKIPS, _HEARTBEAT_NS = 0, 1, 2


@dataclass(frozen=True, slots=True)
class PoseSample:
    """The vehicle (position W, attitude B in W) and the cable direction n (W, pivot to load) at t_us."""

    t_us: int
    position_m: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]
    n: tuple[float, float, float]

    def lerp(self, later: PoseSample, t_us: int) -> PoseSample:
        w = (t_us - self.t_us) / max(later.t_us - self.t_us, 1)
        def mix(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
            return (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]), a[2] + w * (b[2] - a[2]))

        return PoseSample(t_us, mix(self.position_m, later.position_m), mix(self.attitude_rad, later.attitude_rad),
                          mix(self.n, later.n))


def camera_for(config: Config, seed: int) -> LiveCamera:
    """The daemon's camera, mount and cable over the ground [daemon] sim_ground names (plain by default),
    with the indoor scene's pixels (the load a disc of the cable's end offset, as the estimator expects).
    The latency benchmark covers outdoor event rates by replaying the outdoor scene's recordings."""
    spec = make_scene("indoor", seed)
    rng = np.random.default_rng(seed)
    d = config.daemon
    if d.sim_ground == "plain":
        ground = GroundTexture.noise(rng, 1024, 0.02, beta=1.2, mean=0.45, log_contrast=GROUND_LOG_CONTRAST)
    else:  # textured ground is what the outdoor scenes' pixels are set for
        ground = make_ground(d.sim_ground, rng, d.sim_ground_height_m, config.camera.fx)
        spec = replace(spec, dvs=OUTDOOR_DVS)
    load_radius = max(config.cable.end_offset_m, config.estimator.load_tip_radius_m)
    return LiveCamera(replace(spec, config=config, ground=ground, load_radius_m=load_radius), seed)


def _run(config: Config, seed: int, step_us: int, ring_handle: RingHandle, poses: Any, stop: Any,
         counters: Any) -> None:
    ring = EventRing.attach(ring_handle)
    camera = camera_for(config, seed)
    samples: deque[PoseSample] = deque(maxlen=64)
    next_t: int | None = None
    alive = parent_alive()
    try:
        while alive() and not stop.is_set():
            counters[_HEARTBEAT_NS] = time.monotonic_ns()
            with contextlib.suppress(queue.Empty):
                samples.append(poses.get(timeout=0.05))
                while True:
                    samples.append(poses.get_nowait())
            if len(samples) < 2:
                continue
            newest = samples[-1].t_us
            if next_t is None or newest - next_t > MAX_LAG_US:
                if next_t is not None:
                    counters[_SKIPS] += 1
                next_t = newest - newest % step_us
            while next_t <= newest:
                pose = _pose_at(samples, next_t)
                if pose is not None:
                    events = camera.step(next_t, pose.position_m, pose.attitude_rad, pose.n)
                    ring.write(events, complete_through_us=next_t)  # the frame is in, events or none
                    counters[_FRAMES] += 1
                next_t += step_us
    finally:
        ring.close()


def _pose_at(samples: deque[PoseSample], t_us: int) -> PoseSample | None:
    later = next((s for s in samples if s.t_us >= t_us), None)
    earlier = next((s for s in reversed(samples) if s.t_us <= t_us), None)
    if later is None or earlier is None:
        return None
    return earlier.lerp(later, t_us) if later.t_us > earlier.t_us else earlier


class SimCameraProcess:
    """Parent side: start, feed poses, read events, watch; `stop` is what an unplugged camera looks like."""

    def __init__(self, config: Config, render_step_us: int = 5000, seed: int = 0,
                 ring_capacity: int = 1 << 21) -> None:
        self.config, self.render_step_us, self.seed = config, render_step_us, seed
        self._ctx = mp.get_context("spawn")
        self.ring = EventRing.create(ring_capacity)
        self._process: Any = None
        self._poses: Any = None
        self._stop: Any = None
        self._counters: Any = None
        self.poses_dropped = 0
        self._last_t: int | None = None

    def start(self) -> None:
        self.stop()
        self._poses, self._stop = self._ctx.Queue(POSE_QUEUE), self._ctx.Event()
        self._counters = self._ctx.Array("q", 3, lock=False)
        self._counters[_HEARTBEAT_NS] = time.monotonic_ns()
        self._process = self._ctx.Process(
            target=_run, name="sim-camera", daemon=True,
            args=(self.config, self.seed, self.render_step_us, self.ring.handle, self._poses, self._stop,
                  self._counters))
        self._process.start()

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    @property
    def frames(self) -> int:
        return 0 if self._counters is None else int(self._counters[_FRAMES])

    @property
    def skips(self) -> int:
        return 0 if self._counters is None else int(self._counters[_SKIPS])

    def send_pose(self, sample: PoseSample) -> None:
        """Non-blocking; samples must move forward in time (older or repeated ones are ignored)."""
        if self._poses is None or (self._last_t is not None and sample.t_us <= self._last_t):
            return
        self._last_t = sample.t_us
        try:
            self._poses.put_nowait(sample)
        except queue.Full:
            self.poses_dropped += 1

    def read(self) -> tuple[EventArray, int | None]:
        """The events rendered since the last read, and the time the camera has rendered through."""
        complete = self.ring.complete_through()  # first: what it promises has been written
        return self.ring.read(), complete

    def stop(self, timeout_s: float = 2.0) -> None:
        if self._process is None:
            return
        self._stop.set()
        self._process.join(timeout_s)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout_s)
        poses, self._poses = self._poses, None  # senders see a stopped camera, not a closed queue
        with contextlib.suppress(OSError, ValueError):
            poses.cancel_join_thread()
            poses.close()
        self._process = None
        self._last_t = None

    def close(self) -> None:
        self.stop()
        self.ring.close()
