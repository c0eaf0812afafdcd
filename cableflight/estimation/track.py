"""The cable track: what the estimator keeps of the cable between updates, whichever detector measures it.

Where its end was seen and is expected next (the pendulum's direction seen by the camera as it is posed
now, before that the median of the ends seen), how long the track has lasted, when it was last quiet, and
the rules that keep one wrong end from moving it: a new track must be confirmed, an end that has moved
further than the load can does not become the reference, a quiet load end is held where it was.
"""

from __future__ import annotations

import math
from collections import deque
from statistics import median

import numpy as np
import numpy.typing as npt

from cableflight.config import EstimatorConfig
from cableflight.estimation.camera import CableGeometry
from cableflight.estimation.detection import HeldEnd, TakeOverVotes, near_prediction
from cableflight.estimation.line import CableLine
from cableflight.estimation.pendulum_track import PendulumTrack
from cableflight.estimation.projection import EndProjection

__all__ = ["CableTrack"]

FloatArray = npt.NDArray[np.float64]
# An end seen this many times line_support_px (plus what the load can have moved) short of the end last
# seen has fallen back faster than the load moves: it does not become the end last seen.
FALL_BACK_RATIO = 2.0
# The end last seen is held once the track has lasted this share of the Bezier's history: a younger track
# may still be on ground texture.
HOLD_AFTER_HISTORY_SHARE = 0.4


class CableTrack:
    def __init__(self, est: EstimatorConfig, geometry: CableGeometry, projection: EndProjection,
                 pendulum: PendulumTrack, window_us: int, history_capacity: int) -> None:
        self.est, self.geometry, self.projection, self.pendulum = est, geometry, projection, pendulum
        self.window_us, self.history_capacity = window_us, history_capacity
        self.misses = 0
        self.last: tuple[float, float] | None = None  # where the prediction starts from without a pendulum
        self.ends_seen: deque[tuple[float, float]] = deque(maxlen=est.prediction_median_of)
        # The end last seen by a mixed-polarity detection: where a cable that has stopped still is.
        self.last_seen: tuple[float, float] | None = None
        self.last_seen_us = 0
        self.line: CableLine | None = None
        self.tentative: list[tuple[float, float]] = []
        self.votes: TakeOverVotes | None = None  # a far larger line elsewhere, seen in updates in a row
        self.length = 0  # detections since the track was last (re)acquired
        self.quiet_us = 0  # the latest update at which the tracked cable was quiet (0: never)
        # Whether the track found its cable, in each of its updates over the last pendulum_coast_ms.
        self.found: deque[bool] = deque(maxlen=max(1, round(est.pendulum_coast_ms / est.update_period_ms)))

    # ----------------------------------------------------------------- where the end is expected
    def prediction(self, t_now_us: int, R_WB: FloatArray) -> tuple[float, float] | None:
        """Where the load end is expected now: the pendulum's direction seen by the camera posed as it is,
        before that the smoother's last value; None while (re)acquiring."""
        if self.last is None or self.misses >= self.est.reacquire_after:
            return None
        return self.expected_end(self.last, t_now_us, R_WB)

    def ray_prediction(self, t_now_us: int, R_WB: FloatArray) -> tuple[tuple[float, float] | None, float]:
        """Where the track expects the load, and how far from it the load may be seen: the gate, grown by
        what the load can have moved (Eq. 8's speed bound) since it was last seen. The track lives as long
        as its estimate may coast (pendulum_coast_ms); then anything anywhere may start a new one.
        """
        since_us = t_now_us - self.last_seen_us
        if self.last is None or since_us > self.est.pendulum_coast_ms * 1000:
            return None, self.est.gate_px
        return self.expected_end(self.last, t_now_us, R_WB), self.est.gate_px + self.est.max_speed_px_s * since_us / 1e6

    def expected_end(self, last: tuple[float, float], t_now_us: int, R_WB: FloatArray) -> tuple[float, float]:
        """The pendulum's direction seen by the camera posed as it is, or `last` (the smoother's value)
        before the pendulum has started.
        """
        n_W = self.pendulum.direction_at(t_now_us, R_WB[:, 2])
        if n_W is None:
            return last
        seen = self.projection.distorted(n_W, R_WB)
        return last if seen is None else seen

    # ----------------------------------------------------------------- a detection taken into the track
    def confirmed(self, end: FloatArray) -> bool:
        """Acquiring (no prediction): a line counts as the cable once it has been seen, each time near
        where it was, for `confirm_updates` updates in a row. Transient lines on the ground do not last.
        """
        gate = self.est.gate_px
        if self.tentative and near_prediction(end, self.tentative[-1], gate):
            self.tentative.append((float(end[0]), float(end[1])))
        else:
            self.tentative = [(float(end[0]), float(end[1]))]
        if len(self.tentative) < self.est.confirm_updates:
            return False
        self.tentative = []
        return True

    def tally(self, found: bool) -> bool:
        """Count whether the track found its cable this update; False once it has in under half of its
        updates over the last pendulum_coast_ms (reacquire_after of them at least). A cable in view is
        found in nearly every update (moving, along its whole run; still, as a quiet gate); a track on
        ground texture only where the texture happens to line up with a ray near the last one."""
        self.found.append(found)
        return len(self.found) < self.est.reacquire_after or 2 * sum(self.found) >= len(self.found)

    def forget(self) -> None:
        """What the track followed was not a cable: the next update acquires afresh, and the pendulum it
        corrected goes with it."""
        self.pendulum.stop()
        self.last = self.last_seen = self.line = None
        self.last_seen_us = 0
        self.tentative = []
        self.ends_seen.clear()
        self.found.clear()
        self.length = 0

    def restart(self, t_now_us: int) -> None:
        """A new track: what it sees first may be ground, not the load. The old track's pendulum is carried
        into it while it is the estimate and still coasting (coasting_within), else it starts afresh."""
        self.length = 0
        self.found.clear()
        if not (self.pendulum_settled() and self.coasting_within(t_now_us)):
            self.pendulum.stop()

    def seen(self, end: FloatArray, line: CableLine, fresh: bool) -> tuple[float, float]:
        """The track saw its end here on this line (fresh: a new track); the end as floats."""
        self.length += 1
        self.misses = 0
        self.line = line
        seen = (float(end[0]), float(end[1]))
        self.last = self.median_end(seen, fresh)  # until the Bezier gives a smoother one
        return seen

    def median_end(self, seen: tuple[float, float], fresh: bool) -> tuple[float, float]:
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
            self.ends_seen.clear()  # a new track: the old one's ends are elsewhere
        self.ends_seen.append(seen)
        return median(e[0] for e in self.ends_seen), median(e[1] for e in self.ends_seen)

    def stay_still(self, t_now_us: int, R_WB: FloatArray) -> None:
        """A quiet update: the end last seen is still there now, and the pendulum is carried on to the
        window's start (a measurement resuming the track can be no older than that).
        """
        self.quiet_us = t_now_us
        if self.last_seen is not None:
            self.last_seen_us = t_now_us
        self.pendulum.advance(t_now_us - self.window_us, R_WB[:, 2])

    # ----------------------------------------------------------------- the hold on the end last seen
    def held_end(self, t_now_us: int) -> HeldEnd | None:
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
        if self.last_seen is None or self.length < HOLD_AFTER_HISTORY_SHARE * self.history_capacity:
            return None
        return HeldEnd(self.last_seen, self.reach_px(t_now_us))

    def reach_px(self, t_now_us: int) -> float:
        """How far from the end last seen the end may now be seen: what it can have moved since, plus
        the short gap.
        """
        return self.est.line_short_gap_px + self.moved_px(t_now_us)

    def moved_px(self, t_now_us: int) -> float:
        """How far the end can have moved since it was last seen (Eq. 8's speed bound)."""
        return self.est.max_speed_px_s * (t_now_us - self.last_seen_us) / 1e6

    def moved_too_far(self, end: FloatArray, line: CableLine, t_now_us: int) -> bool:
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
        if self.last_seen is None:
            return False
        reach = self.reach_px(t_now_us)
        ahead = line.along_at(float(end[0]), float(end[1])) - line.along_at(*self.last_seen)
        if ahead >= 0.0:
            return ahead > reach
        if abs(line.across_at(*self.last_seen)) > reach:
            return False  # the reference is not on this line (a take-over elsewhere): it follows the line
        return -ahead > FALL_BACK_RATIO * self.est.line_support_px + self.moved_px(t_now_us)

    # ----------------------------------------------------------------- from the end seen to the load
    def load_centre(self, end: FloatArray, line: CableLine, tip_radius_m: float) -> tuple[float, float]:
        """The seen end, undistorted, stepped back along the line by the image radius of the load whose
        outline's far tip the detector reached (load_tip_radius_m).
        """
        u, v = self.geometry.camera.undistort(end[0], end[1])
        return self.stepped_back(float(u), float(v), line, tip_radius_m)

    def stepped_back(self, u: float, v: float, line: CableLine, radius: float) -> tuple[float, float]:
        """An undistorted end stepped back along the line by the image radius of a ball of `radius` there."""
        if radius <= 0.0:
            return float(u), float(v)
        z = self.geometry.depth_at(float(u), float(v))
        if not math.isfinite(z) or z <= 0:
            return float(u), float(v)
        step = self.geometry.camera.fx * radius / z
        return float(u - step * line.direction[0]), float(v - step * line.direction[1])

    # ----------------------------------------------------------------- the pendulum as the track's model
    def lasted(self) -> bool:
        """The track has lasted pendulum_after detections: the smoother's direction may start the pendulum."""
        return 0 < self.est.pendulum_after <= self.length

    def pendulum_settled(self) -> bool:
        """The pendulum has taken pendulum_estimate_after corrections since it (re)started: it is the estimate."""
        return self.pendulum.corrections >= self.est.pendulum_estimate_after

    def coasting_within(self, t_now_us: int) -> bool:
        """The pendulum was corrected, or its cable quiet (_quiet tells as much), pendulum_coast_ms ago or less.

        Within it the settled pendulum is carried on as the estimate, and into a new track: a track that is
        re-acquired 10 updates after the last detection often starts on a wrong end, as young tracks do
        (outdoor seed 167 at 1.43 s: the turning load end quiet, the new track on the cable's near part 50
        px short, theta_L 10-16 deg off for 0.35 s while the old pendulum still had the load). Carried
        into it, the pendulum takes the new track's ends as corrections, capped: the right ones move it
        at once, a run of wrong ones at most by the cap until it loses lock and starts afresh.
        """
        still_us = max(self.pendulum.corrected_us, self.quiet_us)
        return t_now_us - still_us <= self.est.pendulum_coast_ms * 1000
