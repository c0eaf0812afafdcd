"""Typed configuration: one frozen pydantic model per subsystem, loaded from a TOML file.

A file that holds only [camera], [mount] and [cable] is complete: every other key has its default.
Errors name the file, the section and the key: `config.toml: [camera] fx: must be > 0, got -3.0`.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from cableflight.errors import ConfigError

__all__ = ["CableConfig", "CameraConfig", "Config", "DaemonConfig", "DavisConfig", "EstimatorConfig", "FailsafeConfig",
           "MavlinkConfig", "MountConfig", "NmpcConfig", "VehicleConfig", "load_config", "parse_config"]

Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]


class _Section(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class CameraConfig(_Section):
    """Pinhole intrinsics in pixels, origin at the top-left pixel centre (DVS convention)."""

    width: int = Field(default=346, gt=0, le=4096)
    height: int = Field(default=260, gt=0, le=4096)
    fx: float = Field(default=250.0, gt=0)
    fy: float = Field(default=250.0, gt=0)
    cx: float = 173.0
    cy: float = 130.0
    # OpenCV plumb-bob [k1, k2, p1, p2, k3]; None means an ideal pinhole.
    distortion: tuple[float, float, float, float, float] | None = None

    @model_validator(mode="after")
    def _principal_point_on_sensor(self) -> Self:
        if not (0.0 <= self.cx <= self.width and 0.0 <= self.cy <= self.height):
            raise ValueError(
                f"principal point ({self.cx}, {self.cy}) lies outside the {self.width}x{self.height} sensor"
            )
        return self


class MountConfig(_Section):
    """Camera pose in the body frame B (FLU): x_B = R_BC x_C + t_BC."""

    R_BC: Matrix3 = ((0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
    t_BC: Vector3 = (0.12, 0.0, -0.08)

    @model_validator(mode="after")
    def _rotation_is_proper(self) -> Self:
        R = np.asarray(self.R_BC, dtype=float)
        err = float(np.abs(R @ R.T - np.eye(3)).max())
        if err > 1e-6 or np.linalg.det(R) < 0:
            raise ValueError("R_BC must be a proper rotation matrix (orthonormal, det = +1)")
        return self


class CableConfig(_Section):
    """The cable from its attachment point to the top of the load (the lower end the camera sees).

    The mixed-polarity filter keeps thin structures, whose two edges fall in one voxel: the cable, not
    the load's silhouette, so the estimated end is where the cable meets the load.
    """

    length_m: float = Field(default=1.7, gt=0.05, le=50.0)
    # Attachment point in B; the paper attaches at the CoM, i.e. the origin of B.
    attach_B: Vector3 = (0.0, 0.0, 0.0)
    diameter_m: float = Field(default=0.006, gt=0.0, le=0.1)
    # The seen end lies this far beyond the cable's end along it (the load's top is hidden under its
    # outline); h(u, v) puts it at length_m + end_offset_m. The default fits a typical load (the paper's
    # 0.5 kg bag, about 10 cm across: its radius). Calibrate against known angles.
    end_offset_m: float = Field(default=0.05, ge=0.0, le=1.0)
    load_mass_kg: float = Field(default=0.5, gt=0.0)


class EstimatorConfig(_Section):
    """Section IV of the paper; defaults are Table II's outdoor set and the values tuned in simulation."""

    window_ms: float = Field(default=25.0, gt=0.0, le=500.0)
    # "pencil": the cable as the best ray of the pencil of lines through the attachment point's image
    # (estimation/pencil.py, ray_detection.py); "rules": the paper's clusters and line fit with the rules
    # added to pass the simulator's scenes (detection.py).
    detector: Literal["pencil", "rules"] = "pencil"
    # The pencil's cells: ray bins ray_bin_px wide at the image centre, cells ray_cell_px long along a ray.
    ray_bin_px: float = Field(default=3.0, gt=0.0, le=64.0)
    ray_cell_px: float = Field(default=3.0, gt=0.0, le=64.0)
    # The ground under a ray is judged from this many ray bins on each side of it (past its neighbours).
    ray_background_bins: int = Field(default=8, ge=2, le=64)
    # A cell supports the cable when its events beat the ground's by this many sigmas of their noise;
    # acquiring, a ray is the cable when its score beats the other rays' by ray_min_sigmas.
    ray_noise_sigmas: float = Field(default=1.0, ge=0.0)
    ray_min_sigmas: float = Field(default=5.0, ge=0.0)
    # The cable is seen along at least this many pixels of its ray, and in this share of its ray's cells
    # from the image border to the load: what hangs into view from A, not texture lined up for a stretch.
    ray_min_length_px: float = Field(default=30.0, ge=0.0)
    ray_min_support: float = Field(default=0.5, ge=0.0, le=1.0)
    voxel_u_px: int = Field(default=10, ge=1, le=64)
    voxel_v_px: int = Field(default=3, ge=1, le=64)
    voxel_ms: float = Field(default=5.0, gt=0.0, le=100.0)
    # Euclidean clustering in (u px, v px, t ms * time_scale) of the mixed-polarity voxel centroids.
    cluster_tolerance_px: float = Field(default=8.0, gt=0.0, le=64.0)
    time_scale_px_per_ms: float = Field(default=1.0, gt=0.0)
    min_cluster_size: int = Field(default=4, ge=2)
    # With voxels fine along the cable (Table II's 3 px outdoors) the thin far tip of the load's outline
    # passes the polarity filter: the end found is then stepped back by the image radius of a load of
    # this radius. 0 when the end is seen where the cable meets the load (coarser voxels).
    load_tip_radius_m: float = Field(default=0.0, ge=0.0, le=1.0)
    # Centroids this close to the cable's line support it, whichever cluster they fell in; a gap longer
    # than line_max_gap_px along the line ends the cable (noise beyond the load is not the cable). A seed
    # cluster near the predicted end may lie 1.25 x line_support_px off its line (the load's silhouette,
    # detection.py, LOAD_BLOB_RMS_RATIO).
    line_support_px: float = Field(default=4.0, gt=0.0)
    line_max_gap_px: float = Field(default=25.0, gt=0.0)
    # With a prediction, the walks that stop at gaps of line_short_gap_px and line_long_gap_px are
    # candidates too, and the end nearest the prediction wins: a short gap keeps ground texture lined up
    # with the cable past the load out, a long one bridges a turning point's quiet load end. Once tracking,
    # an end short of the last one seen by more than this plus max_speed_px_s x the time since, with nothing
    # beyond it, is held where it was seen (detection.py, _gone_quiet); so is the end of a far larger line
    # taking over that passes within that distance of the end last seen (_taking_over).
    line_short_gap_px: float = Field(default=16.0, gt=0.0)
    line_long_gap_px: float = Field(default=45.0, gt=0.0)
    # An end this close to the image border may be the border, not the load: no detection.
    edge_margin_px: float = Field(default=3.0, ge=0.0)
    # A cluster whose lower end lies further than this from the predicted lower end is not the cable...
    gate_px: float = Field(default=40.0, gt=0.0)
    # ...unless the cable has been lost for this many updates: then the largest line re-acquires it,
    # once it has been seen in the same place for confirm_updates updates in a row.
    reacquire_after: int = Field(default=10, ge=1)
    confirm_updates: int = Field(default=3, ge=1)
    # Until the smoother is valid (and the pendulum started), the gate is centred on the median of the
    # track's last prediction_median_of ends seen (1: the last end alone).
    prediction_median_of: int = Field(default=5, ge=1)
    update_period_ms: float = Field(default=5.0, gt=0.0, le=100.0)
    bezier_order: int = Field(default=3, ge=2, le=12)
    bezier_points: int = Field(default=100, ge=4, le=2000)
    # Exponential weights w_i = 2^(-age/half_life): recent measurements count more (paper ref. [29]).
    bezier_half_life_ms: float = Field(default=250.0, gt=0.0)
    # Residual beyond which a detection's pull on the curve is capped (Huber weights, two IRLS passes):
    # texture on the ground that lines up with the cable drags its end tens of pixels for a moment.
    # 0 for Eq. 7 as the paper states it.
    bezier_huber_px: float = Field(default=4.0, ge=0.0)
    # Eq. 8 bounds in the image plane. The fit sees detections re-projected into the current camera
    # pose, so only the cable's own motion is bounded, not the vehicle's rotation: a 15 deg swing of a
    # 1.7 m cable seen from 1.6 m peaks near 160 px/s and 310 px/s^2, so these leave a factor 3-5.
    max_speed_px_s: float = Field(default=500.0, gt=0.0)
    max_accel_px_s2: float = Field(default=1500.0, gt=0.0)
    # Once the track has lasted pendulum_after detections, the prediction the gate and the rules compare
    # candidate ends with, and pendulum_estimate_after detections later the estimate too: the cable as a
    # pendulum hung along the thrust axis, corrected by each detection as an alpha-beta filter with the
    # innovation capped (estimation/pendulum_track.py). A run of wrong ends then moves it by at most
    # position gain x cap per update; the Bezier's value, used before that and with pendulum_after = 0
    # (the paper's estimator), follows them within a few updates. It starts from the smoother's
    # direction, with the smoother's rate when the smoother's weighted RMS residual over its history is
    # at most pendulum_start_fit_px (one smooth swing), at rest otherwise (a young track's history mixing
    # the load's ends with wrong ones); its state becomes the estimate pendulum_estimate_after
    # corrections after a start, when a start rate the smoother got wrong has been shed. pendulum_lost_after
    # capped innovations in a row (200 ms at 40) mean the pendulum has lost lock (a wrong start, a swing
    # it does not model): it starts again the same way.
    pendulum_after: int = Field(default=20, ge=0)
    pendulum_start_fit_px: float = Field(default=5.0, ge=0.0)
    pendulum_estimate_after: int = Field(default=60, ge=0)
    # The estimate pendulum carries on without a detection for this long (a still cable gives no events);
    # max_measurement_age_ms bounds the smoother's extrapolation, which runs away.
    pendulum_coast_ms: float = Field(default=250.0, gt=0.0)
    # A settled track whose band near the expected end holds at most this many events (sensor noise, a
    # hot pixel) while the camera streams, and no mixed-polarity cluster anywhere, is a still cable: not
    # a miss, and the estimate carries on.
    quiet_max_events: float = Field(default=20.0, ge=0.0)
    pendulum_position_gain: float = Field(default=0.05, gt=0.0, le=1.0)
    pendulum_rate_gain: float = Field(default=0.001, ge=0.0, le=1.0)
    pendulum_innovation_cap_deg: float = Field(default=2.0, gt=0.0, le=90.0)
    pendulum_damping_per_s: float = Field(default=0.2, ge=0.0)
    pendulum_lost_after: int = Field(default=40, ge=0)
    # No estimate (NaN) until the detections span this long (40 % of the 0.5 s the Bezier sees): a curve
    # through the first few is a guess (4.6 deg RMSE over the first 80 ms in the indoor scene).
    min_history_ms: float = Field(default=200.0, ge=0.0)
    # No estimate (NaN) when the newest accepted measurement is older than this.
    max_measurement_age_ms: float = Field(default=250.0, gt=0.0)

    @model_validator(mode="after")
    def _window_holds_voxels(self) -> Self:
        if self.voxel_ms > self.window_ms:
            raise ValueError(f"voxel_ms ({self.voxel_ms}) must not exceed window_ms ({self.window_ms})")
        if self.bezier_points <= self.bezier_order:
            raise ValueError("bezier_points must exceed bezier_order (the fit needs more points than knots)")
        return self


class VehicleConfig(_Section):
    """Eq. 5's vehicle: its mass and the autopilot's inner loops as first-order systems (identify them).

    Defaults are for an ArduCopter octorotor of about 8 kg with ATC_INPUT_TC near 0.15 s: a step in the
    roll or pitch target is followed with a time constant near 0.2 s and unit gain, yaw near 0.5 s, and
    the climb-rate loop (PSC_VELZ_P) near 0.3 s. Fit them from a flight log of targets against attitude.
    """

    mass_kg: float = Field(default=8.0, gt=0.0, le=200.0)
    tau_roll_s: float = Field(default=0.2, gt=0.0, le=5.0)
    tau_pitch_s: float = Field(default=0.2, gt=0.0, le=5.0)
    tau_yaw_s: float = Field(default=0.5, gt=0.0, le=10.0)
    gain_roll: float = Field(default=1.0, gt=0.0)
    gain_pitch: float = Field(default=1.0, gt=0.0)
    gain_yaw: float = Field(default=1.0, gt=0.0)
    tau_z_s: float = Field(default=0.3, gt=0.0, le=5.0)
    gain_z: float = Field(default=1.0, gt=0.0)
    # true when the autopilot's hover throttle has learnt the load (ArduCopter's MOT_HOVER_LEARN, on by
    # default): its thrust then carries vehicle and load. false is the paper's model (vehicle only).
    hover_learns_load: bool = False


class NmpcConfig(_Section):
    """Eq. 14: horizon, weights and input bounds, and the solver that runs it."""

    backend: Literal["rti", "rti-hpipm", "ipopt"] = "rti"
    # The paper's behaviour needs about 2 s of look-ahead (half a swing period of a 3.8 m cable).
    horizon_s: float = Field(default=2.0, gt=0.0, le=20.0)
    intervals: int = Field(default=20, ge=2, le=200)
    rk4_substeps: int = Field(default=1, ge=1, le=20)
    # Diagonal weights of Q (position, velocity, roll/pitch/yaw, cable angles, cable rates) and R.
    weight_position: Vector3 = (4.0, 4.0, 20.0)
    weight_velocity: Vector3 = (1.0, 1.0, 4.0)
    # Yaw heavily weighted: with a light one the solver yaws ~28 deg to get sqrt(2) more horizontal
    # acceleration out of the separate roll and pitch boxes.
    weight_attitude: Vector3 = (1.0, 1.0, 50.0)
    weight_cable_angle: float = Field(default=40.0, ge=0.0)
    weight_cable_rate: float = Field(default=20.0, ge=0.0)
    weight_input: tuple[float, float, float, float] = (80.0, 80.0, 50.0, 10.0)
    # Input boxes: |roll_d|, |pitch_d| (ArduCopter's ANGLE_MAX is 30 deg by default; stay inside it), yaw
    # target within max_yaw_offset_rad of the reference, climb rate within what WPNAV_SPEED_UP/DN allow.
    max_tilt_rad: float = Field(default=0.35, gt=0.0, lt=1.2)
    max_yaw_offset_rad: float = Field(default=0.35, gt=0.0, le=3.1416)
    max_climb_m_s: float = Field(default=1.0, gt=0.0)
    max_descent_m_s: float = Field(default=1.0, gt=0.0)
    # Optional hard bound on |phi_L| and |theta_L| over the horizon (rti-hpipm and ipopt only).
    max_cable_angle_rad: float | None = Field(default=None, gt=0.0, lt=1.5)
    # Compile the solver's CasADi functions to C once and cache them (gcc; falls back to interpreted).
    compile: bool = True
    cache_dir: str | None = None

    @model_validator(mode="after")
    def _bound_fits_backend(self) -> Self:
        if self.max_cable_angle_rad is not None and self.backend == "rti":
            raise ValueError("max_cable_angle_rad needs backend 'rti-hpipm' or 'ipopt' (rti bounds inputs only)")
        return self

    @property
    def dt_s(self) -> float:
        return self.horizon_s / self.intervals


class MavlinkConfig(_Section):
    """The link to the autopilot."""

    # As MAVProxy takes them: tcp:HOST:PORT (SITL), udpin:HOST:PORT, udpout:HOST:PORT, /dev/ttyTHS0,921600.
    connect: str = "tcp:127.0.0.1:5760"
    target_system: int = Field(default=1, ge=1, le=255)
    # Attitude targets per second at most; ArduCopter's attitude loop runs at 400 Hz, the NMPC at 50-200 Hz.
    max_rate_hz: float = Field(default=100.0, gt=0.0, le=1000.0)
    # A file holding the 32-byte MAVLink 2 signing key (raw, or 64 hex digits); None: unsigned.
    signing_key_file: str | None = None
    # GUID_OPTIONS bit 3 (the thrust field read as thrust, not a climb rate) is not flown: the NMPC's model
    # and its output are a climb rate. Only false is accepted; preflight refuses a vehicle with the bit set.
    thrust_as_thrust: bool = False

    @model_validator(mode="after")
    def _climb_rate_only(self) -> Self:
        if self.thrust_as_thrust:
            raise ValueError("thrust_as_thrust = true is not supported: the NMPC commands a climb rate; set it "
                             "false and clear bit 3 of GUID_OPTIONS on the vehicle")
        return self

    @model_validator(mode="after")
    def _url_parses(self) -> Self:
        from cableflight.mavlink.transport import LinkError, parse_endpoint

        try:
            parse_endpoint(self.connect)
        except LinkError as exc:
            raise ValueError(str(exc)) from None
        return self


class FailsafeConfig(_Section):
    """Failsafe thresholds (mission/failsafe.py); each default's reason is in config.toml."""

    predict_after_s: float = Field(default=0.015, gt=0.0)
    no_swing_feedback_after_s: float = Field(default=0.5, gt=0.0)
    hold_after_s: float = Field(default=3.0, gt=0.0)
    min_quality: float = Field(default=0.3, ge=0.0, le=1.0)
    max_cable_angle_rad: float = Field(default=0.5236, gt=0.0, lt=1.5)
    max_nmpc_failures: int = Field(default=5, ge=1)
    link_timeout_s: float = Field(default=3.0, gt=0.0)
    return_below_pct: int = Field(default=25, ge=0, le=100)
    land_below_pct: int = Field(default=12, ge=0, le=100)

    @model_validator(mode="after")
    def _tiers_in_order(self) -> Self:
        if not self.predict_after_s < self.no_swing_feedback_after_s < self.hold_after_s:
            raise ValueError("need predict_after_s < no_swing_feedback_after_s < hold_after_s")
        if self.land_below_pct > self.return_below_pct:
            raise ValueError("land_below_pct must not exceed return_below_pct (LAND is the later tier)")
        return self


class DavisBias(_Section):
    coarse: int = Field(ge=0, le=7)
    fine: int = Field(ge=0, le=255)


class DavisConfig(_Section):
    """The live DAVIS 346: which one, and what differs from libcaer's defaults."""

    serial: str | None = None  # needed only when several cameras are plugged in
    # Background-activity filter window (libcaer: on, 2 ms); 0 turns it off.
    background_filter_us: int = Field(default=2000, ge=0, le=2_000_000)
    # Refractory filter (libcaer: off); 0 keeps it off.
    refractory_us: int = Field(default=0, ge=0, le=2_000_000)
    # Bias overrides by name, e.g. DIFFBN = {coarse = 4, fine = 39}; the rest keep libcaer's values.
    biases: dict[str, DavisBias] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _known_biases(self) -> Self:
        if not self.biases:
            return self
        from cableflight.events.davis import BIAS_ADDRESSES

        unknown = sorted(set(self.biases) - set(BIAS_ADDRESSES))
        if unknown:
            raise ValueError(f"unknown bias name(s) {unknown} (known: {', '.join(sorted(BIAS_ADDRESSES))})")
        return self


class DaemonConfig(_Section):
    """The flight-companion daemon (`cableflight fly`); each default's reason is in config.toml."""

    source: Literal["davis", "replay", "sim"] = "davis"
    replay_file: str | None = None
    replay_speed: float = Field(default=1.0, gt=0.0, le=100.0)
    replay_loop: bool = False
    mission_file: str | None = None
    state_dir: str = "/var/lib/cableflight"
    operator_socket: str = "/run/cableflight/operator.sock"
    tension_N: float | None = Field(default=None, gt=0.0)
    tension_value_name: str | None = Field(default=None, min_length=1, max_length=10)
    tension_max_age_s: float = Field(default=0.5, gt=0.0)
    min_control_hz: float = Field(default=50.0, gt=0.0, le=1000.0)
    nmpc_deadline_ms: float = Field(default=8.0, gt=0.0)
    max_lead_m: float = Field(default=2.0, gt=0.0)
    health_hz: float = Field(default=20.0, gt=0.0, le=200.0)
    estimator_ready_s: float = Field(default=1.0, ge=0.0)
    quality_window: int = Field(default=20, ge=1)
    waypoint_reached_m: float = Field(default=0.3, gt=0.0)
    waypoint_settled_m_s: float = Field(default=0.3, gt=0.0)
    max_guid_timeout_s: float = Field(default=3.0, gt=0.0)
    record_events: bool = False
    record_max_mb: int = Field(default=512, ge=1)
    record_keep_mb: int = Field(default=16384, ge=1)
    log_max_mb: int = Field(default=64, ge=1)
    log_keep_mb: int = Field(default=2048, ge=1)
    sim_cable: Literal["auto", "vehicle", "pendulum"] = "auto"
    sim_render_step_ms: float = Field(default=5.0, gt=0.0, le=50.0)
    sim_seed: int = Field(default=0, ge=0)
    sim_ground: Literal["plain", "blobs", "fine", "lines", "grass", "gravel"] = "plain"
    sim_ground_height_m: float = Field(default=10.0, gt=0.0, le=200.0)

    @model_validator(mode="after")
    def _replay_has_a_file(self) -> Self:
        if self.source == "replay" and not self.replay_file:
            raise ValueError("source 'replay' needs replay_file")
        return self


class Config(_Section):
    """The whole configuration file."""

    camera: CameraConfig = CameraConfig()
    mount: MountConfig = MountConfig()
    cable: CableConfig = CableConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    vehicle: VehicleConfig = VehicleConfig()
    nmpc: NmpcConfig = NmpcConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    davis: DavisConfig = DavisConfig()
    daemon: DaemonConfig = DaemonConfig()

    def with_detector(self, detector: str) -> Config:
        """This configuration with [estimator] detector swapped (checked as a file's value is)."""
        estimator = EstimatorConfig.model_validate(self.estimator.model_dump() | {"detector": detector})
        return self.model_copy(update={"estimator": estimator})


def _where(loc: tuple[int | str, ...]) -> str:
    """('camera', 'fx') -> '[camera] fx'; list indices are appended as [i]."""
    parts = [str(p) for p in loc]
    if not parts:
        return "top level"
    section, rest = parts[0], parts[1:]
    if not rest:
        return f"[{section}]"
    key = rest[0] + "".join(f"[{p}]" for p in rest[1:])
    return f"[{section}] {key}"


def _describe(error: Any) -> str:
    msg = str(error["msg"])
    if error["type"] == "extra_forbidden":
        return "unknown key (not a setting; check the spelling)"
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if "input" in error and error["type"] not in ("missing",) and not isinstance(error["input"], dict):
        msg += f", got {error['input']!r}"
    return msg


def parse_config(data: dict[str, Any], source: str) -> Config:
    """Validate a parsed TOML document; `source` names it in errors."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise ConfigError(f"{source}: {_where(first['loc'])}: {_describe(first)}{more}") from None


def load_config(path: str | Path) -> Config:
    """Read and validate a TOML config file, raising ConfigError with a one-line message."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read config file: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from None
    return parse_config(data, str(p))
