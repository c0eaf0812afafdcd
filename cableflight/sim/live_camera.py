"""The simulated event camera driven live: from the vehicle's pose and the cable's direction at each step.

The scenes of sim/scenes.py integrate their own pendulum; the daemon's dry run instead gets the vehicle and
cable from the simulated ArduCopter (or a plant), so this renders whatever it is told, step by step: the
ground, the load and the cable as the camera on the vehicle sees them, through the same DVS pixel model.
Over plain ground (the dry run's) only the pixels where the cable and the load are or were, and those
still catching up, are rendered and stepped: the same events as whole frames, at a fraction of the cost.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from cableflight.estimation.camera import CameraModel
from cableflight.events.types import EVENT_DTYPE, EventArray
from cableflight.frames import rotation_zyx
from cableflight.sim.dvs import DvsSensor
from cableflight.sim.render import LOG_EPS, CameraPose, SceneRenderer
from cableflight.sim.scenes import SceneSpec

__all__ = ["LiveCamera"]

FloatArray = npt.NDArray[np.float64]


class LiveCamera:
    """`step(t_us, position, attitude, n)` renders one frame and returns the events since the last one."""

    def __init__(self, spec: SceneSpec, seed: int = 0) -> None:
        cam = spec.config.camera
        self.spec = spec
        self.camera = CameraModel(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, cam.distortion)
        self.renderer = SceneRenderer(self.camera, spec.ground, spec.ground_z_m, spec.cable_reflectance,
                                      spec.load_reflectance)
        self.sensor = DvsSensor(cam.width, cam.height, spec.dvs, np.random.default_rng(seed + 7919))
        self._R_BC = np.asarray(spec.config.mount.R_BC)
        self._t_BC = np.asarray(spec.config.mount.t_BC)
        self._attach_B = np.asarray(spec.config.cable.attach_B)
        self._started = False
        self._last_t: int | None = None
        # Where the last frame differed from the plain ground (None: not a still frame, or none yet).
        self._last_drawn: list[tuple[slice, slice]] | None = None
        self._stepped = np.zeros((cam.height, cam.width), dtype=bool)

    def step(self, t_us: int, position_W: npt.ArrayLike, attitude_rad: npt.ArrayLike, n_W: npt.ArrayLike
             ) -> EventArray:
        """Events between the previous step and t_us (the first step only sets the sensor's reference)."""
        if self._last_t is not None and t_us <= self._last_t:
            raise ValueError(f"camera steps must move forward in time ({t_us} after {self._last_t} us)")
        R_WB = rotation_zyx(*np.asarray(attitude_rad, dtype=float))
        x = np.asarray(position_W, dtype=float)
        pose = CameraPose(x + R_WB @ self._t_BC, R_WB @ self._R_BC)
        cable = self.spec.config.cable
        n = np.asarray(n_W, dtype=float)
        pivot, n = x + R_WB @ self._attach_B, n / np.linalg.norm(n)
        self._last_t = t_us
        still = self.renderer.is_still(pose)
        if still and self._started and self._last_drawn is not None:
            return self._step_changed(t_us, pose, pivot, n, self._last_drawn)
        image = self.renderer.render(pose, pivot, n, cable.length_m, cable.diameter_m, self.spec.load_radius_m)
        # The next frame, if still, steps every pixel once more: this one may differ from the ground anywhere.
        self._last_drawn = [(slice(None), slice(None))] if still else None
        if not self._started:
            self.sensor.reset(image, t_us)
            self._started = True
            return np.empty(0, dtype=EVENT_DTYPE)
        return self.sensor.step(image, t_us)

    def _step_changed(self, t_us: int, pose: CameraPose, pivot_W: npt.NDArray[np.float64],
                      n_W: npt.NDArray[np.float64], last_drawn: list[tuple[slice, slice]]) -> EventArray:
        """A still frame: only where the load and cable are, were, or where pixels still catch up."""
        cable = self.spec.config.cable
        image, boxes = self.renderer.render_still(pose, pivot_W, n_W, cable.length_m, cable.diameter_m,
                                                  self.spec.load_radius_m)
        stepped = self._stepped
        stepped[:] = False
        for box in (*boxes, *last_drawn):
            stepped[box] = True
        stepped.ravel()[self.sensor.lagging] = True
        self._last_drawn = list(boxes)
        pixels = np.flatnonzero(stepped)  # unique and ordered (np.unique of the boxes' indices: 2 ms a frame)
        return self.sensor.step_pixels(np.log(image.ravel()[pixels] + LOG_EPS), pixels, t_us)
