"""The estimator of Section IV as one object: events in, cable state out, at a fixed update period.

Pure: `update()` is given the new events, the update time and the vehicle attitude, and never reads a
clock, logs or does I/O. An optional StageTimer (given a clock by the caller) records per-stage times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from cableflight.config import Config
from cableflight.estimation.bezier import BezierFit, BezierSettings, BezierSmoother
from cableflight.estimation.camera import CableGeometry
from cableflight.estimation.clustering import ClusterMetric, GridClusterer
from cableflight.estimation.history import DetectionHistory
from cableflight.estimation.measurement import CableMeasurement
from cableflight.estimation.pencil import Pencil
from cableflight.estimation.pendulum_track import PendulumSettings, PendulumTrack
from cableflight.estimation.projection import EndProjection
from cableflight.estimation.ray_measurement import RayMeasurement
from cableflight.estimation.rules_measurement import RuleMeasurement
from cableflight.estimation.track import CableTrack
from cableflight.estimation.voxels import VoxelGridSpec, VoxelWindow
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
        self.projection = EndProjection(self.geometry)
        self.bezier = BezierSmoother(
            BezierSettings(
                order=est.bezier_order,
                half_life_s=est.bezier_half_life_ms / 1000.0,
                max_speed_px_s=est.max_speed_px_s,
                max_accel_px_s2=est.max_accel_px_s2,
                huber_px=est.bezier_huber_px,
            )
        )
        self.history = DetectionHistory(est.bezier_points)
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
        self.track = CableTrack(est, self.geometry, self.projection, self.pendulum, self.spec.window_us,
                                self.history.capacity)
        self.last_measurement: CableMeasurement | None = None
        self.last_prediction: tuple[float, float] | None = None  # where the latest update expected the end
        self.last_fit: BezierFit | None = None  # the smoother's latest fit (the estimate until the pendulum settles)
        self.rules = RuleMeasurement(config, self.spec, self.geometry.attach_pixel_homogeneous())
        self.rays: RayMeasurement | None = None
        if est.detector == "pencil":
            attach_C = self.geometry.R_BC.T @ (-self.geometry.p_B)
            pencil = Pencil(self.geometry.camera, attach_C, config.cable.diameter_m, est.ray_bin_px, est.ray_cell_px)
            self.rays = RayMeasurement(config, pencil, self.spec.window_us)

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
        if self.rays is not None:
            self.rays.rays.advance(events, t_now_us)
            _lap(timer, "window")
            R_WB = attitude.rotation(t_now_us)
            measurement, self.last_prediction = self.rays.measure(self.track, t_now_us, R_WB, streaming)
            if self.rays.rejected:
                self._drop_track()
            candidates = int(np.count_nonzero(self.rays.rays.counts))
        else:
            self.window.advance(events, t_now_us)
            _lap(timer, "window")
            cloud = self.window.mixed_voxels()
            _lap(timer, "polarity_filter")
            labels = self.clusterer.labels(cloud)
            _lap(timer, "clustering")
            R_WB = attitude.rotation(t_now_us)
            measurement, self.last_prediction = self.rules.measure(self.track, self.window, cloud, labels, t_now_us,
                                                                   R_WB, streaming)
            candidates = len(cloud)
        if measurement is not None:
            self.last_measurement = measurement
            self._remember(measurement, attitude)
        _lap(timer, "line_fit")
        estimate = self._estimate(t_now_us, R_WB, measurement, candidates, timer)
        _lap(timer, "geometry")
        return estimate

    def _drop_track(self) -> None:
        """The track was on ground, not the cable: what it measured goes, and its pendulum (the estimate is
        not valid again until a new track has lasted min_history_ms)."""
        self.history.clear()
        self.track.forget()
        self.last_measurement = None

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
        uv = self.projection.pinhole(self.projection.in_camera(self.history.directions(), R_WB))
        fit = self.last_fit = self.bezier.fit(times, uv, t_now_us, self.history.qualities())
        _lap(timer, "bezier")
        if np.isfinite(fit.u) and np.isfinite(fit.v):
            du, dv = self.geometry.camera.distort_pixel(fit.u, fit.v)
            self.track.last = (float(du), float(dv))
        # The virtual camera is held at the current attitude, so n_B_dot is already the rate in W, in B.
        n_B, n_B_dot = self.geometry.cable_in_body_at(fit.u, fit.v, fit.u_dot, fit.v_dot)
        n_W, n_W_dot = R_WB @ n_B, R_WB @ n_B_dot
        smoothed = bool(np.isfinite(n_W).all() and np.isfinite(n_W_dot).all())
        if smoothed and detected and not self.pendulum.started and self.track.lasted():
            self._start_pendulum(t_now_us, n_W, n_W_dot, self._fit_residual_px(times, uv, t_now_us, fit))
        u_L, v_L = fit.u, fit.v
        if (state := self._settled_pendulum(t_now_us, R_WB)) is not None:
            n_W, n_W_dot = state
            u_L, v_L = self.projection.undistorted(n_W, R_WB)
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
        if state is None or not self.track.coasting_within(t_now_us):
            nan = float("nan")
            return CableEstimate(t_now_us, nan, nan, nan, nan, nan, nan, detected, False, candidates, cluster)
        n_W, n_W_dot = state
        return self._cable_estimate(t_now_us, n_W, n_W_dot, self.projection.undistorted(n_W, R_WB), detected,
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
        if not self.track.pendulum_settled():
            return None
        return self.pendulum.state_at(t_now_us, R_WB[:, 2])

    def _fit_residual_px(self, times: npt.NDArray[np.int64], uv: FloatArray, t_now_us: int, fit: BezierFit) -> float:
        """The smoother's weighted RMS distance from the detections it was fitted to (Eq. 7's weights)."""
        B, w, centred, _, origin = self.bezier.problem(times, uv, t_now_us, self.history.qualities())
        r = B @ (fit.control_points - origin) - centred
        return float(np.sqrt((w * (r[:, 0] ** 2 + r[:, 1] ** 2)).sum() / w.sum()))


def _lap(timer: StageTimer | None, stage: str) -> None:
    if timer is not None:
        timer.lap(stage)
