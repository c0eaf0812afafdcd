"""The end of the cable on the best ray of the pencil (ray_detection.py), taken into the track: gated
around the track's prediction while it lives, confirmed when it starts, a quiet gate taken as a still
cable where it was, and the track dropped, with all it measured, once it has found its cable in under
half of its updates (CableTrack.tally): ground texture lines up with a ray near the last one now and
then, a cable in view is found in nearly every update. On the development scenes with no cable in view
such tracks lived 230-775 ms, found in 20-30 % of their updates, long enough for a valid estimate of a
swing of 20-30 deg."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from cableflight.config import Config
from cableflight.estimation.measurement import CableMeasurement
from cableflight.estimation.pencil import Pencil, PencilWindow
from cableflight.estimation.ray_detection import GATE_SIGMAS, RayDetector, RaySettings
from cableflight.estimation.track import CableTrack

__all__ = ["RayMeasurement"]

FloatArray = npt.NDArray[np.float64]


class RayMeasurement:
    def __init__(self, config: Config, pencil: Pencil, window_us: int) -> None:
        est = config.estimator
        self.est, self.end_offset_m = est, config.cable.end_offset_m
        self.rays = PencilWindow(pencil, window_us)
        self.detector = RayDetector(pencil, RaySettings(
            est.ray_background_bins, est.ray_noise_sigmas, est.ray_min_sigmas, est.gate_px, est.edge_margin_px,
            est.ray_min_length_px, est.ray_min_support,
        ))
        self.rejected = False  # this update found the track was not on a cable: the estimator drops it

    def measure(self, track: CableTrack, t_now_us: int, R_WB: FloatArray,
                streaming: bool) -> tuple[CableMeasurement | None, tuple[float, float] | None]:
        """The cable's end on the best ray, or None, and where it was expected."""
        self.rejected = False
        camera = track.geometry.camera
        predicted, gate_px = track.ray_prediction(t_now_us, R_WB)
        gate: tuple[float, float] | None = None
        if predicted is not None:
            gu, gv = camera.undistort(*predicted)
            gate = (float(gu), float(gv))
        found = self.detector.find(self.rays, gate, gate_px)
        if found is None:
            if (gate is not None and streaming and track.pendulum_settled()
                    and self.detector.events_near(self.rays, gate) <= self.est.quiet_max_events):
                track.stay_still(t_now_us, R_WB)
                track.tally(found=True)
                return None, predicted  # a still cable makes no events: it is where it was
            track.misses += 1
            if gate is not None and streaming and not track.tally(found=False):  # no events: no evidence
                self.rejected = True
            return None, predicted
        end = np.array(found.end_px)
        if predicted is None:
            if not track.confirmed(end):
                return None, predicted
            track.restart(t_now_us)
        # Tracking, found where the track expected it: its ray within one sigma of the gate's prior
        # (GATE_SIGMAS) across the predicted one. A track on ground texture is led from one chance
        # alignment to the next anywhere in the gate (18-21 px RMS across on the no-cable development
        # scenes, 0.6-4 px on the cable's); over blob ground one such track was found in over half its
        # updates for a second (no-cable seed 7004: 78 % of updates a valid estimate, 18 % so).
        elif gate is not None and not track.tally(
                found=abs(self._across_px(found.end_uv, gate)) <= gate_px / GATE_SIGMAS):
            self.rejected = True
            return None, predicted
        track.last_seen, track.last_seen_us = track.seen(end, found.line, fresh=predicted is None), t_now_us
        # The run ends at the far side of the load's outline: its centre lies a load radius back, and
        # h(u, v) puts it end_offset_m past the cable's end (a ball hung at its top: its radius).
        u, v = track.stepped_back(*found.end_uv, found.line, self.end_offset_m)
        return CableMeasurement(min(found.t_us, t_now_us), u, v, found.support, found.line), predicted

    def _across_px(self, end_uv: tuple[float, float], predicted_uv: tuple[float, float]) -> float:
        """How far (px, at the predicted end) the found end's ray lies across from the predicted one's."""
        pencil = self.rays.pencil
        across, _ = pencil.across(pencil.coordinates(*end_uv)[0], predicted_uv)
        return float(across)
