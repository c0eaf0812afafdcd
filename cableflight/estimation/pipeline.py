"""The estimator of Section IV as one object: events in, cable state out, at a fixed update period.

Pure: `update()` is given the new events, the update time and the vehicle attitude, and never reads a
clock, logs or does I/O. An optional StageTimer (given a clock by the caller) records per-stage times.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from statistics import median
from typing import Protocol

import numpy as np
import numpy.typing as npt

from cableflight.config import Config
from cableflight.estimation.bezier import BezierFit, BezierSettings, BezierSmoother
from cableflight.estimation.camera import CableGeometry
from cableflight.estimation.clustering import ClusterMetric, GridClusterer
from cableflight.estimation.detection import (
    CableDetection,
    HeldEnd,
    TakeOverVotes,
    near_prediction,
    select_cable,
    track_cable,
)
from cableflight.estimation.history import DetectionHistory
from cableflight.estimation.line import CableLine
from cableflight.estimation.pencil import Pencil, PencilWindow
from cableflight.estimation.pendulum_track import PendulumSettings, PendulumTrack
from cableflight.estimation.ray_detection import RayDetector, RaySettings
from cableflight.estimation.voxels import VoxelCloud, VoxelGridSpec, VoxelWindow
from cableflight.events.types import EventArray
from cableflight.frames import cable_state

__all__ = [
    "AttitudeSource",
    "CableEstimate",
    "CableEstimator",
    "CableMeasurement",
    "StageTimer",
    "grid_spec",
]

FloatArray = npt.NDArray[np.float64]
# A detection supported by fewer centroids than this counts less in the Bezier fit, in proportion: small
# clusters are where the cable is seen only in part (a turning point, busy ground behind it).
QUALITY_FULL_SIZE = 40.0
# A detection's time is that of the centroids within this many voxels of its end.
END_TIME_REACH = 1.0
# An end seen this many times line_support_px (plus what the load can have moved) short of the end last
# seen has fallen back faster than the load moves: it does not become the end last seen.
FALL_BACK_RATIO = 2.0
# The end last seen is held once the track has lasted this share of the Bezier's history: a younger track
# may still be on ground texture.
HOLD_AFTER_HISTORY_SHARE = 0.4


class AttitudeSource(Protocol):
    """The vehicle attitude R_WB at any recent time (an interpolated track or telemetry history)."""

    def rotation(self, t_us: npt.ArrayLike) -> FloatArray:
        """R_WB at the given time(s), shape (..., 3, 3)."""
        ...


class StageTimer(Protocol):
    """Receives a mark after each stage of an update."""

    def lap(self, stage: str) -> None:
        """Close the running stage under this name and start the next."""


@dataclass(frozen=True, slots=True)
class CableMeasurement:
    """One detection: the lower end's pixel (undistorted), when it was seen, and the cluster behind it."""

    t_us: int
    u: float
    v: float
    cluster_size: int
    line: CableLine


@dataclass(frozen=True, slots=True)
class CableEstimate:
    """The cable state at t_us in W (Eq. 2-3), and what it was computed from."""

    t_us: int
    phi_L: float
    theta_L: float
    phi_L_dot: float
    theta_L_dot: float
    u_L: float
    v_L: float
    detected: bool
    valid: bool  # False until the Bezier has data, and when the newest detection is too old
    candidates: int
    cluster_size: int


def grid_spec(config: Config) -> VoxelGridSpec:
    """The voxel grid the [estimator] section asks for, over the [camera] sensor."""
    est = config.estimator
    return VoxelGridSpec(
        width=config.camera.width,
        height=config.camera.height,
        voxel_u=est.voxel_u_px,
        voxel_v=est.voxel_v_px,
        voxel_us=round(est.voxel_ms * 1000),
        window_us=round(est.window_ms * 1000),
    )


class CableEstimator:
    """Section IV end to end, incremental over a stream of events.

    One departure from the paper, for a camera that turns with the vehicle: each detection is stored as
    the cable direction in W (through the attitude at the time it was seen), and before every fit the
    stored directions are re-projected into the camera as it is posed now. The Bezier then smooths what
    a camera held at the current attitude would have seen, so the vehicle's rotation (vibration, tilting
    to accelerate) is not smoothed away as if the cable had moved, and Eq. 9-13 apply unchanged. With a
    level, still vehicle this is exactly the paper's pixel-space fit.
    """

    def __init__(self, config: Config) -> None:
        est = config.estimator
        self.config = config
        self.spec = grid_spec(config)
        self.window = VoxelWindow(self.spec)
        self.clusterer = GridClusterer(self.spec, ClusterMetric(est.cluster_tolerance_px, est.time_scale_px_per_ms))
        self.geometry = CableGeometry.from_config(config)
        self.bezier = BezierSmoother(
            BezierSettings(
                order=est.bezier_order,
                half_life_s=est.bezier_half_life_ms / 1000.0,
                max_speed_px_s=est.max_speed_px_s,
                max_accel_px_s2=est.max_accel_px_s2,
                huber_px=est.bezier_huber_px,
            )
        )
        self._attach_h = self.geometry.attach_pixel_homogeneous()
        self._p_C = self.geometry.p_B @ self.geometry.R_BC
        cam = self.geometry.camera
        self._focal, self._centre = np.array([cam.fx, cam.fy]), np.array([cam.cx, cam.cy])
        self.history = DetectionHistory(est.bezier_points)
        self._misses = 0
        self._last: tuple[float, float] | None = None
        self._ends_seen: deque[tuple[float, float]] = deque(maxlen=config.estimator.prediction_median_of)
        # The end last seen by a mixed-polarity detection: where a cable that has stopped still is.
        self._last_seen: tuple[float, float] | None = None
        self._last_seen_us = 0
        self._line: CableLine | None = None
        self._tentative: list[tuple[float, float]] = []
        self._votes: TakeOverVotes | None = None  # a far larger line elsewhere, seen in updates in a row
        self._track_length = 0  # detections since the track was last (re)acquired
        self._quiet_us = 0  # the latest update at which the tracked cable was quiet (0: never)
        self.pendulum = PendulumTrack(
            PendulumSettings(
                length_m=self.geometry.length_m,
                position_gain=est.pendulum_position_gain,
                rate_gain=est.pendulum_rate_gain,
                innovation_cap_rad=math.radians(est.pendulum_innovation_cap_deg),
                damping_per_s=est.pendulum_damping_per_s,
                lost_after=est.pendulum_lost_after,
                period_s=est.update_period_ms / 1000.0,
            )
        )
        self.last_measurement: CableMeasurement | None = None
        self.last_prediction: tuple[float, float] | None = None  # where the latest update expected the end
        self.last_fit: BezierFit | None = None  # the smoother's latest fit (the estimate until the pendulum settles)
        self.rays: PencilWindow | None = None
        self.ray_detector: RayDetector | None = None
        if est.detector == "pencil":
            attach_C = self.geometry.R_BC.T @ (-self.geometry.p_B)
            pencil = Pencil(self.geometry.camera, attach_C, config.cable.diameter_m, est.ray_bin_px, est.ray_cell_px)
            self.rays = PencilWindow(pencil, self.spec.window_us)
            self.ray_detector = RayDetector(pencil, RaySettings(
                est.ray_background_bins, est.ray_noise_sigmas, est.ray_min_sigmas, est.gate_px, est.edge_margin_px,
                est.ray_min_length_px, est.ray_min_support,
            ))

    @property
    def update_period_us(self) -> int:
        """The fixed period between estimates."""
        return round(self.config.estimator.update_period_ms * 1000)

    def update(
        self,
        events: EventArray,
        t_now_us: int,
        attitude: AttitudeSource,
        timer: StageTimer | None = None,
    ) -> CableEstimate:
        """Take the events since the last update (t <= t_now_us) and estimate the cable state at t_now_us."""
        streaming = events.shape[0] > 0
        if self.rays is not None and self.ray_detector is not None:
            self.rays.advance(events, t_now_us)
            _lap(timer, "window")
            R_WB = attitude.rotation(t_now_us)
            measurement = self._measure_on_rays(self.rays, self.ray_detector, t_now_us, R_WB, streaming)
            candidates = int(np.count_nonzero(self.rays.counts))
        else:
            self.window.advance(events, t_now_us)
            _lap(timer, "window")
            cloud = self.window.mixed_voxels()
            _lap(timer, "polarity_filter")
            labels = self.clusterer.labels(cloud)
            _lap(timer, "clustering")
            R_WB = attitude.rotation(t_now_us)
            measurement = self._measure(cloud, labels, t_now_us, R_WB, streaming)
            candidates = len(cloud)
        if measurement is not None:
            self._remember(measurement, attitude)
        _lap(timer, "line_fit")
        estimate = self._estimate(t_now_us, R_WB, measurement, candidates, timer)
        _lap(timer, "geometry")
        return estimate

    def _measure_on_rays(self, rays: PencilWindow, detector: RayDetector, t_now_us: int, R_WB: FloatArray,
                         streaming: bool) -> CableMeasurement | None:
        """The cable's end on the best ray of the pencil, or None (see ray_detection.py)."""
        camera, est = self.geometry.camera, self.config.estimator
        predicted, gate_px = self._ray_prediction(t_now_us, R_WB)
        self.last_prediction = predicted
        gate: tuple[float, float] | None = None
        if predicted is not None:
            gu, gv = camera.undistort(*predicted)
            gate = (float(gu), float(gv))
        found = detector.find(rays, gate, gate_px)
        if found is None:
            if (gate is not None and streaming and self._pendulum_settled()
                    and detector.events_near(rays, gate) <= est.quiet_max_events):
                self._stay_still(t_now_us, R_WB)
                return None  # a still cable makes no events: it is where it was
            self._misses += 1
            return None
        end = np.array(found.end_px)
        if predicted is None:
            if not self._confirmed(end):
                return None
            self._track_length = 0
            if not (self._pendulum_settled() and self._coasting_within(t_now_us)):
                self.pendulum.stop()
        self._track_length += 1
        self._misses = 0
        self._line = found.line
        seen = (float(end[0]), float(end[1]))
        self._last = self._median_end(seen, fresh=predicted is None)
        self._last_seen, self._last_seen_us = seen, t_now_us
        # The run ends at the far side of the load's outline: its centre lies a load radius back, and
        # h(u, v) puts it end_offset_m past the cable's end (a ball hung at its top: its radius).
        u, v = self._stepped_back(*found.end_uv, found.line, self.config.cable.end_offset_m)
        self.last_measurement = CableMeasurement(min(found.t_us, t_now_us), u, v, found.support, found.line)
        return self.last_measurement

    def _ray_prediction(self, t_now_us: int, R_WB: FloatArray) -> tuple[tuple[float, float] | None, float]:
        """Where the track expects the load, and how far from it the load may be seen: the gate, grown by
        what the load can have moved (Eq. 8's speed bound) since it was last seen. The track lives as long
        as its estimate may coast (pendulum_coast_ms); then anything anywhere may start a new one."""
        est = self.config.estimator
        since_us = t_now_us - self._last_seen_us
        if self._last is None or since_us > est.pendulum_coast_ms * 1000:
            return None, est.gate_px
        return self._expected_end(self._last, t_now_us, R_WB), est.gate_px + est.max_speed_px_s * since_us / 1e6

    def _prediction(self, t_now_us: int, R_WB: FloatArray) -> tuple[float, float] | None:
        """Where the load end is expected now: the pendulum's direction seen by the camera posed as it is,
        before that the smoother's last value; None while (re)acquiring."""
        if self._last is None or self._misses >= self.config.estimator.reacquire_after:
            return None
        return self._expected_end(self._last, t_now_us, R_WB)

    def _expected_end(self, last: tuple[float, float], t_now_us: int, R_WB: FloatArray) -> tuple[float, float]:
        """The pendulum's direction seen by the camera posed as it is, or `last` (the smoother's value)
        before the pendulum has started."""
        n_W = self.pendulum.direction_at(t_now_us, R_WB[:, 2])
        if n_W is None:
            return last
        x_C = self._in_camera(n_W, R_WB)
        if not x_C[2] > 0.0:
            return last  # behind the camera: no place in the image to gate around
        u, v = self.geometry.camera.project(x_C)
        return float(u), float(v)

    def _measure(
        self, cloud: VoxelCloud, labels: npt.NDArray[np.int64], t_now_us: int, R_WB: FloatArray, streaming: bool
    ) -> CableMeasurement | None:
        """The cable's end in this window, or None; streaming: this update brought events."""
        predicted = self.last_prediction = self._prediction(t_now_us, R_WB)
        found = select_cable(
            cloud, labels, self.config.estimator, self._attach_h, predicted, self.spec.width, self.spec.height,
            self._held_end(t_now_us) if predicted is not None else None, self._votes,
        )
        self._votes = found.contested if found is not None else None
        tracked = found is not None and found.held
        if found is None and self._line is not None and predicted is not None:
            # A cable that has stopped (a turning point, a still hover) is where it was last seen. The Bezier's
            # value now would extrapolate its last velocity, and fed back as the next measurement it drifted
            # along the line: 15-25 deg in theta_L over a still second in the dry run.
            held = self._last_seen if self._last_seen is not None else predicted
            voxels = self.window.all_voxels()
            found = track_cable(voxels, self._line, held, self.config.estimator, self._attach_h)
            tracked = True
            if found is None and streaming and self._quiet(labels, voxels, self._line, predicted):
                self._stay_still(t_now_us, R_WB)
                return None  # not a miss: the cable is where it was
        if found is not None and predicted is None:
            if not self._confirmed(found.end):
                found = None
            else:
                self._track_length = 0  # a new track: what it sees first may be ground, not the load
                if not (self._pendulum_settled() and self._coasting_within(t_now_us)):
                    self.pendulum.stop()  # the old track's pendulum: the new one starts it afresh
        if found is None:
            self._misses += 1
            return None
        members, end, line = found.members, found.end, found.line
        self._track_length += 1
        self._line = line
        self._misses = 0
        seen = (float(end[0]), float(end[1]))
        self._last = self._median_end(seen, fresh=predicted is None)  # until the Bezier gives a smoother one
        if not tracked and not self._moved_too_far(end, line, t_now_us):
            self._last_seen, self._last_seen_us = seen, t_now_us
        u, v = self._load_centre(end, line)
        t_us = self._end_time(found)
        self.last_measurement = CableMeasurement(
            min(t_us, t_now_us), float(u), float(v), int(members.size), line
        )
        return self.last_measurement

    def _quiet(
        self, labels: npt.NDArray[np.int64], voxels: VoxelCloud, line: CableLine, predicted: tuple[float, float]
    ) -> bool:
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
        est = self.config.estimator
        if not self._pendulum_settled():
            return False
        if labels.size and int(np.bincount(labels).max()) >= est.min_cluster_size:
            return False
        band = np.abs(line.across(voxels.u, voxels.v)) <= est.line_support_px
        near = np.hypot(voxels.u - predicted[0], voxels.v - predicted[1]) <= est.gate_px
        return float(voxels.count[band & near].sum()) <= est.quiet_max_events

    def _stay_still(self, t_now_us: int, R_WB: FloatArray) -> None:
        """A quiet update: the end last seen is still there now, and the pendulum is carried on to the
        window's start (a measurement resuming the track can be no older than that)."""
        self._quiet_us = t_now_us
        if self._last_seen is not None:
            self._last_seen_us = t_now_us
        self.pendulum.advance(t_now_us - self.spec.window_us, R_WB[:, 2])

    def _median_end(self, seen: tuple[float, float], fresh: bool) -> tuple[float, float]:
        """The median of the track's last prediction_median_of ends seen, this one included.

        Before the smoother is valid the prediction used to be the last end seen, so one short end (a
        walk stopped on the cable's near part, 8 centroids) moved the gate 36 px in 5 ms, further than
        the load can move in 70 ms, and the next update's near part was inside it (outdoor seed 98 at
        0.29 s, theta_L 21 deg off until 0.61 s). A median of 5 keeps the gate at the load through a
        run of two such ends; on outdoor seeds 1-215 both bounds held on 196 (195 with the last end;
        a median of 3 or 9: 196, 195). On seeds 216-235 and 256-285, simulated after it was chosen, the
        same 44 of 50 pass with and without it: it mends a failure that is rare, for 1 us an update.
        """
        if fresh:
            self._ends_seen.clear()  # a new track: the old one's ends are elsewhere
        self._ends_seen.append(seen)
        return median(e[0] for e in self._ends_seen), median(e[1] for e in self._ends_seen)

    def _start_pendulum(self, t_now_us: int, n_W: FloatArray, n_W_dot: FloatArray, residual_px: float) -> None:
        """Start the pendulum from the smoother's direction, with the smoother's rate if the smoother
        fits its history as one smooth swing (residual_px at most pendulum_start_fit_px), else at rest.

        In a young track the smoother's rate is the least reliable thing it gives: its history mixes
        the load's ends with short walks and ground texture in line, and a jump between them reads as a
        fast swing. When the pendulum starts (about 0.22 s into an outdoor scene) the smoother's rate
        was 45-550 px/s over 15 seeds, median 150 (seed 327: 360, seed 322: 550; Eq. 8 bounds each axis at
        500). Started with it the pendulum swung away on its own and the gate followed it (seed 327 at
        0.2-0.6 s: the prediction ran 110 px away from the load, theta_L up to 23 deg off; 3.94 -> 1.66
        deg at rest). But a load that is swinging when the track starts (the indoor rig's, 30 deg/s)
        started at rest is left behind: once the pendulum became the estimate, indoor seed 11's phi_L
        went 0.16 -> 1.13 deg, and each loss of lock started it at rest again. The two differ in the
        smoother's fit: the residual at the start was 2.4-3.9 px on indoor seeds 1, 2, 3 and 11 and
        1.2-3.4 px on clean outdoor tracks, 9-25 px on outdoor seeds 7, 45 and 133, whose young tracks
        mixed the ends. 5 px gave indoor seed 11 0.15 deg (3 px: 0.81); outdoor seeds were the same with
        3, 5 and 8 px. A restart after a loss of lock starts the same way.
        """
        limit = self.config.estimator.pendulum_start_fit_px
        self.pendulum.start(t_now_us, n_W, n_W_dot if residual_px <= limit else np.zeros(3))

    def _track_lasted(self) -> bool:
        """The track has lasted pendulum_after detections: the smoother's direction may start the pendulum."""
        after = self.config.estimator.pendulum_after
        return 0 < after <= self._track_length

    def _held_end(self, t_now_us: int) -> HeldEnd | None:
        """Where a quiet load end is held: the last end seen, once the track has lasted
        HOLD_AFTER_HISTORY_SHARE of the detections the Bezier's history holds.

        Before that the track may still be on a wrong end (acquisition over ground texture in line with
        the cable, outdoor seed 4's first 0.25 s), and holding it would keep it there. It is counted from
        the last (re)acquisition, not from the start: after the cable was lost for reacquire_after
        updates the history is still full, and a re-acquisition on ground texture 100 px away was held
        for 160 ms in a trial of a looser hold (outdoor seed 7, 3.26 s). The whole history (the earlier
        rule) left a young track nothing to hold: outdoor seed 56's load end went quiet 60 detections
        into the track, the walk fell back 32 px and the cable's near part took over (0.43-0.69 s,
        theta_L up to 12 deg off; 2.80 -> 1.04 deg). It was 70 %: 40 % then re-opened seed 7's case
        (2.26 -> 2.75 deg). With the pendulum as the estimate, carried into re-acquired tracks, 40 %
        gave 106 of the 121 cached outdoor scenes both bounds against 105, none broken (125 2.44 ->
        1.07, 378 1.47 -> 1.17 deg; seed 7 4.77 -> 4.75; the largest loss 213, 1.42 -> 1.52), and on
        the fresh seeds 441-452 11 of 12 either way (theta_L mean 1.04 -> 0.98: 451 4.04 -> 3.07,
        442 1.39 -> 1.61). 50 % did not mend 125 (2.60).
        """
        if self._last_seen is None or self._track_length < HOLD_AFTER_HISTORY_SHARE * self.history.capacity:
            return None
        return HeldEnd(self._last_seen, self._reach_px(t_now_us))

    def _reach_px(self, t_now_us: int) -> float:
        """How far from the end last seen the end may now be seen: what it can have moved since, plus
        the short gap."""
        return self.config.estimator.line_short_gap_px + self._moved_px(t_now_us)

    def _moved_px(self, t_now_us: int) -> float:
        """How far the end can have moved since it was last seen (Eq. 8's speed bound)."""
        return self.config.estimator.max_speed_px_s * (t_now_us - self._last_seen_us) / 1e6

    def _moved_too_far(self, end: FloatArray, line: CableLine, t_now_us: int) -> bool:
        """The end lies further from the end last seen, along the line, than the load can have moved:
        it is measured (the gate let it through), but it does not become the hold's reference.

        Outwards: the load does not jump away; a walk does, when ground texture lined up with the
        cable joins it past the load. Taken as the end last seen, such an end was then held for 60 ms
        against the walks that came back to the load (outdoor seed 27, 2.40-2.51 s: theta_L 13-17 deg
        off). The margin there is the short gap, as the hold's own.

        Inwards: a load end going quiet shortens the walk in steps, each within the hold's allowance,
        and each one taken as the end last seen walked the reference up the cable with the walk, so
        nothing was held (outdoor seed 42, 3.26-3.29 s: the load at v = 118 px, the walk's end at 121,
        136, 139, 145, 148; theta_L up to 13 deg off for 700 ms). There the margin is FALL_BACK_RATIO x
        line_support_px, half the short gap: 4 px kept an overshoot taken as the reference from ever
        coming back (seed 14, 1.04 -> 5.02 deg). Seed 45, where the ratchet was first seen, gains less
        (9.70 -> 8.53 deg): its walk falls back 30 px at once, after the allowance has grown. Either
        way the reference catches up once what the load can have moved since has grown to the end.
        An end last seen off this line by more than that (a take-over elsewhere, on ground) is no
        place along it: the reference then follows the line. Held against the walks that came back
        to the cable, it kept outdoor seed 72 at the ground 60 px off for 50 ms (1.75 -> 3.26 deg).
        """
        if self._last_seen is None:
            return False
        reach = self._reach_px(t_now_us)
        ahead = line.along_at(float(end[0]), float(end[1])) - line.along_at(*self._last_seen)
        if ahead >= 0.0:
            return ahead > reach
        if abs(line.across_at(*self._last_seen)) > reach:
            return False  # the reference is not on this line (a take-over elsewhere): it follows the line
        return -ahead > FALL_BACK_RATIO * self.config.estimator.line_support_px + self._moved_px(t_now_us)

    def _load_centre(self, end: FloatArray, line: CableLine) -> tuple[float, float]:
        """The seen end, undistorted, stepped back along the line by the image radius of the load whose
        outline's far tip the detector reached (load_tip_radius_m)."""
        u, v = self.geometry.camera.undistort(end[0], end[1])
        return self._stepped_back(float(u), float(v), line, self.config.estimator.load_tip_radius_m)

    def _stepped_back(self, u: float, v: float, line: CableLine, radius: float) -> tuple[float, float]:
        """An undistorted end stepped back along the line by the image radius of a ball of `radius` there."""
        if radius <= 0.0:
            return float(u), float(v)
        z = self.geometry.depth_at(float(u), float(v))
        if not math.isfinite(z) or z <= 0:
            return float(u), float(v)
        step = self.geometry.camera.fx * radius / z
        return float(u - step * line.direction[0]), float(v - step * line.direction[1])

    def _confirmed(self, end: FloatArray) -> bool:
        """Acquiring (no prediction): a line counts as the cable once it has been seen, each time near
        where it was, for `confirm_updates` updates in a row. Transient lines on the ground do not last."""
        gate = self.config.estimator.gate_px
        if self._tentative and near_prediction(end, self._tentative[-1], gate):
            self._tentative.append((float(end[0]), float(end[1])))
        else:
            self._tentative = [(float(end[0]), float(end[1]))]
        if len(self._tentative) < self.config.estimator.confirm_updates:
            return False
        self._tentative = []
        return True

    def _end_time(self, found: CableDetection) -> int:
        """When the end was where it was seen: the mean time of the centroids near it. The window's
        extreme along the line is its most advanced position, which is not the window's mean time."""
        reach = END_TIME_REACH * max(self.spec.voxel_u, self.spec.voxel_v)
        near = found.members[found.members_along >= found.end_along - reach]
        if near.size == 0:
            near = found.members
        w = found.cloud.count[near]
        total = float(w.sum())
        return round(float(found.cloud.t_us[near] @ w) / total) if total > 0 else round(float(found.cloud.t_us.max()))

    def _remember(self, m: CableMeasurement, attitude: AttitudeSource) -> None:
        """Store the detection as a direction in W (Eq. 10-11 through the attitude when it was seen)."""
        newest = self.history.newest_us
        if newest is not None and m.t_us <= newest:
            return
        n_B, _ = self.geometry.cable_in_body_at(m.u, m.v, 0.0, 0.0)
        if not np.isfinite(n_B).all():
            return
        quality = min(1.0, m.cluster_size / QUALITY_FULL_SIZE)
        R_WB = attitude.rotation(m.t_us)
        n_W = R_WB @ n_B
        self.history.append(m.t_us, n_W, quality)
        self.pendulum.observe(m.t_us, n_W, R_WB[:, 2])

    def _in_camera(self, n_W: FloatArray, R_WB: FloatArray) -> FloatArray:
        """The load end in C for cable directions in W (rows), the vehicle posed at R_WB."""
        g = self.geometry
        # x_C = R_BC^T (l R_WB^T n_W - p_B) for every n_W, as rows.
        x_C: FloatArray = n_W @ (g.length_m * (R_WB @ g.R_BC)) - self._p_C
        return x_C

    def _pixels_now(self, R_WB_now: FloatArray) -> FloatArray:
        """Where the stored directions would appear to the camera posed as it is now, shape (N, 2)."""
        return self._pinhole(self._in_camera(self.history.directions(), R_WB_now))

    def _pinhole(self, x_C: FloatArray) -> FloatArray:
        """Undistorted pixels of points in C (one, or rows), as the smoother's pixels are."""
        out: FloatArray = x_C[..., :2] / x_C[..., 2:] * self._focal + self._centre
        return out

    def _estimate(
        self,
        t_now_us: int,
        R_WB: FloatArray,
        measurement: CableMeasurement | None,
        candidates: int,
        timer: StageTimer | None,
    ) -> CableEstimate:
        max_age_us = self.config.estimator.max_measurement_age_ms * 1000
        cluster = measurement.cluster_size if measurement else 0
        detected = measurement is not None
        times = self.history.times_us()
        settled_us = self.config.estimator.min_history_ms * 1000
        # Enough detections, spanning long enough, the newest fresh enough (short-circuits when empty).
        ready = (
            times.shape[0] > self.config.estimator.bezier_order
            and times[-1] - times[0] >= settled_us
            and t_now_us - times[-1] <= max_age_us
        )
        if not ready:
            return self._coasting(t_now_us, R_WB, detected, candidates, cluster)
        uv = self._pixels_now(R_WB)
        fit = self.last_fit = self.bezier.fit(times, uv, t_now_us, self.history.qualities())
        _lap(timer, "bezier")
        if np.isfinite(fit.u) and np.isfinite(fit.v):
            du, dv = self.geometry.camera.distort_pixel(fit.u, fit.v)
            self._last = (float(du), float(dv))
        # The virtual camera is held at the current attitude, so n_B_dot is already the rate in W, in B.
        n_B, n_B_dot = self.geometry.cable_in_body_at(fit.u, fit.v, fit.u_dot, fit.v_dot)
        n_W, n_W_dot = R_WB @ n_B, R_WB @ n_B_dot
        smoothed = bool(np.isfinite(n_W).all() and np.isfinite(n_W_dot).all())
        if smoothed and detected and not self.pendulum.started and self._track_lasted():
            self._start_pendulum(t_now_us, n_W, n_W_dot, self._fit_residual_px(times, uv, t_now_us, fit))
        u_L, v_L = fit.u, fit.v
        if (state := self._settled_pendulum(t_now_us, R_WB)) is not None:
            n_W, n_W_dot = state
            u_L, v_L = self._pinhole_pixel(n_W, R_WB)
        return self._cable_estimate(t_now_us, n_W, n_W_dot, (u_L, v_L), detected, candidates, cluster)

    def _coasting(self, t_now_us: int, R_WB: FloatArray, detected: bool, candidates: int,
                  cluster: int) -> CableEstimate:
        """No fresh detection for the smoother: the settled pendulum's state carried on, within
        pendulum_coast_ms of its last correction or quiet update (_quiet); not valid otherwise.

        A cable that hangs still gives no events, and a still hover is where the pendulum as the estimate
        gets the cable to: in the dry run's 4 m hop the cable went unseen for 235 ms over the target, the
        smoother (max_measurement_age_ms = 60 there, its extrapolation runs away) lapsed, and the NMPC flew
        on a 240 ms old estimate (end-to-end latency p99 137-167 ms in 3 of 10 runs). The pendulum is a
        model, damped, carried on along the thrust axis: through such a gap it stays where the cable is.
        """
        state = self._settled_pendulum(t_now_us, R_WB)
        if state is None or not self._coasting_within(t_now_us):
            nan = float("nan")
            return CableEstimate(t_now_us, nan, nan, nan, nan, nan, nan, detected, False, candidates, cluster)
        n_W, n_W_dot = state
        return self._cable_estimate(t_now_us, n_W, n_W_dot, self._pinhole_pixel(n_W, R_WB), detected,
                                    candidates, cluster)

    @staticmethod
    def _cable_estimate(t_now_us: int, n_W: FloatArray, n_W_dot: FloatArray, uv: tuple[float, float],
                        detected: bool, candidates: int, cluster: int) -> CableEstimate:
        """The estimate of Eq. 2-3 from a direction and its rate in W; valid when all of it is finite."""
        phi, theta, phi_dot, theta_dot = cable_state(n_W, n_W_dot)
        valid = all(math.isfinite(x) for x in (phi, theta, phi_dot, theta_dot))
        return CableEstimate(
            t_now_us, float(phi), float(theta), float(phi_dot), float(theta_dot), uv[0], uv[1],
            detected, valid, candidates, cluster,
        )

    def _pendulum_settled(self) -> bool:
        """The pendulum has taken pendulum_estimate_after corrections since it (re)started: it is the estimate."""
        return self.pendulum.corrections >= self.config.estimator.pendulum_estimate_after

    def _coasting_within(self, t_now_us: int) -> bool:
        """The pendulum was corrected, or its cable quiet (_quiet tells as much), pendulum_coast_ms ago or less.

        Within it the settled pendulum is carried on as the estimate, and into a new track: a track that is
        re-acquired 10 updates after the last detection often starts on a wrong end, as young tracks do
        (outdoor seed 167 at 1.43 s: the turning load end quiet, the new track on the cable's near part 50
        px short, theta_L 10-16 deg off for 0.35 s while the old pendulum still had the load). Carried
        into it, the pendulum takes the new track's ends as corrections, capped: the right ones move it
        at once, a run of wrong ones at most by the cap until it loses lock and starts afresh.
        """
        still_us = max(self.pendulum.corrected_us, self._quiet_us)
        return t_now_us - still_us <= self.config.estimator.pendulum_coast_ms * 1000

    def _settled_pendulum(self, t_now_us: int, R_WB: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """The pendulum's direction and rate now, once it has taken pendulum_estimate_after corrections
        since it (re)started: then it is the estimate, not the smoother.

        The Bezier follows a run of wrong ends within a few updates (and reads a swing into each jump:
        its theta_L rate was 22-34 deg/s RMS off on outdoor seeds that failed), the pendulum moves by at
        most its capped correction. Just after its start it is not yet better: a start rate the
        smoother got wrong takes it a few hundred ms to shed (indoor seed 10: started at 25 / -4.5 deg/s
        against the load's 11.5 / 15.9, theta_L 2.4 deg off 0.3 s later; 1.02 deg RMSE with the
        pendulum as the estimate from its start, 0.74 after 60 corrections, 0.72 after 100).
        """
        if not self._pendulum_settled():
            return None
        return self.pendulum.state_at(t_now_us, R_WB[:, 2])

    def _fit_residual_px(self, times: npt.NDArray[np.int64], uv: FloatArray, t_now_us: int, fit: BezierFit) -> float:
        """The smoother's weighted RMS distance from the detections it was fitted to (Eq. 7's weights)."""
        B, w, centred, _, origin = self.bezier.problem(times, uv, t_now_us, self.history.qualities())
        r = B @ (fit.control_points - origin) - centred
        return float(np.sqrt((w * (r[:, 0] ** 2 + r[:, 1] ** 2)).sum() / w.sum()))

    def _pinhole_pixel(self, n_W: FloatArray, R_WB: FloatArray) -> tuple[float, float]:
        """Where the load end of a cable along n_W appears to the camera posed at R_WB, undistorted (as
        the smoother's pixels are); NaN behind the camera."""
        x_C = self._in_camera(n_W, R_WB)
        if not x_C[2] > 0.0:
            return math.nan, math.nan
        uv = self._pinhole(x_C)
        return float(uv[0]), float(uv[1])


def _lap(timer: StageTimer | None, stage: str) -> None:
    if timer is not None:
        timer.lap(stage)
