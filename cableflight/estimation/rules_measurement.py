"""The end of the cable by the paper's point-cloud detector and the rules around it (detection.py): the
largest mixed-polarity cluster's line, gated by the track's prediction, held where it was last seen when
its end goes quiet, and a quiet cable taken as still where it was."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from cableflight.config import Config
from cableflight.estimation.detection import CableDetection, track_cable
from cableflight.estimation.line import CableLine
from cableflight.estimation.measurement import CableMeasurement
from cableflight.estimation.selection import select_cable
from cableflight.estimation.track import CableTrack
from cableflight.estimation.voxels import VoxelCloud, VoxelGridSpec, VoxelWindow

__all__ = ["RuleMeasurement"]

FloatArray = npt.NDArray[np.float64]
# A detection's time is that of the centroids within this many voxels of its end.
END_TIME_REACH = 1.0


class RuleMeasurement:
    def __init__(self, config: Config, spec: VoxelGridSpec, attach_h: FloatArray) -> None:
        self.est, self.spec, self.attach_h = config.estimator, spec, attach_h
        self.tip_radius_m = config.estimator.load_tip_radius_m

    def measure(self, track: CableTrack, window: VoxelWindow, cloud: VoxelCloud, labels: npt.NDArray[np.int64],
                t_now_us: int, R_WB: FloatArray, streaming: bool) -> tuple[CableMeasurement | None,
                                                                           tuple[float, float] | None]:
        """The cable's end in this window or None, and where it was expected; streaming: this update
        brought events."""
        predicted = track.prediction(t_now_us, R_WB)
        found = select_cable(
            cloud, labels, self.est, self.attach_h, predicted, self.spec.width, self.spec.height,
            track.held_end(t_now_us) if predicted is not None else None, track.votes,
        )
        track.votes = found.contested if found is not None else None
        tracked = found is not None and found.held
        if found is None and track.line is not None and predicted is not None:
            # A cable that has stopped (a turning point, a still hover) is where it was last seen. The Bezier's
            # value now would extrapolate its last velocity, and fed back as the next measurement it drifted
            # along the line: 15-25 deg in theta_L over a still second in the dry run.
            held = track.last_seen if track.last_seen is not None else predicted
            voxels = window.all_voxels()
            found = track_cable(voxels, track.line, held, self.est, self.attach_h)
            tracked = True
            if found is None and streaming and self._quiet(track, labels, voxels, track.line, predicted):
                track.stay_still(t_now_us, R_WB)
                return None, predicted  # not a miss: the cable is where it was
        if found is not None and predicted is None:
            if not track.confirmed(found.end):
                found = None
            else:
                track.restart(t_now_us)
        if found is None:
            track.misses += 1
            return None, predicted
        end, line = found.end, found.line
        seen = track.seen(end, line, fresh=predicted is None)
        if not tracked and not track.moved_too_far(end, line, t_now_us):
            track.last_seen, track.last_seen_us = seen, t_now_us
        u, v = track.load_centre(end, line, self.tip_radius_m)
        t_us = self._end_time(found)
        return CableMeasurement(min(t_us, t_now_us), float(u), float(v), int(found.members.size), line), predicted

    def _quiet(self, track: CableTrack, labels: npt.NDArray[np.int64], voxels: VoxelCloud, line: CableLine,
               predicted: tuple[float, float]) -> bool:
        """The settled track's cable makes (almost) no events: at most quiet_max_events in the band
        around its last line (line_support_px) within gate_px of where its end is expected, no cluster
        of mixed polarity anywhere (the caller asks only while the camera streams: sensor noise elsewhere).

        A DVS sees change only, so a cable that hangs still is silent, and that silence says where it
        is: where it was. The dry run's hovers went 0.2-0.8 s without a detection; missed, those updates
        re-acquired the track and the estimate lapsed, and the NMPC flew on a stale state (end-to-end
        latency p99 400 ms in 2 of 10 runs of the 4 m hop). Any motion of the cable, or of textured
        ground behind it, fills the band with events. Without events at all (the camera gone) nothing
        is quiet: the estimate lapses pendulum_coast_ms after the last correction. A cable that moved
        away from where it is expected (the gate lost it) is not quiet either: it makes clusters
        elsewhere, and those updates are misses, so the track is re-acquired; judged by the band alone,
        a gate left behind would have held its track for as long as the cable stayed away.
        """
        est = self.est
        if not track.pendulum_settled():
            return False
        if labels.size and int(np.bincount(labels).max()) >= est.min_cluster_size:
            return False
        band = np.abs(line.across(voxels.u, voxels.v)) <= est.line_support_px
        near = np.hypot(voxels.u - predicted[0], voxels.v - predicted[1]) <= est.gate_px
        return float(voxels.count[band & near].sum()) <= est.quiet_max_events

    def _end_time(self, found: CableDetection) -> int:
        """When the end was where it was seen: the mean time of the centroids near it. The window's
        extreme along the line is its most advanced position, which is not the window's mean time.
        """
        reach = END_TIME_REACH * max(self.spec.voxel_u, self.spec.voxel_v)
        near = found.members[found.members_along >= found.end_along - reach]
        if near.size == 0:
            near = found.members
        w = found.cloud.count[near]
        total = float(w.sum())
        return round(float(found.cloud.t_us[near] @ w) / total) if total > 0 else round(float(found.cloud.t_us.max()))
