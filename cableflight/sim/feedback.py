"""How the controller sees the cable: models of the measurement pipelines compared in Fig. 8.

A model samples the true cable state at its rate, delivers each sample `latency_s` later, with the error
its pipeline has. The event pipeline (Section IV) measures angles and rates directly at 200 Hz within a
few ms; its errors are smooth (the Bezier fit), so they are modelled as Gauss-Markov processes with the
RMSE measured on the outdoor scenes (docs/accuracy.md: about 1.5 deg and 12 deg/s). A 30 FPS frame
pipeline (the CNN of ref. [2], 33 ms inference) measures angles only, with independent per-frame errors;
its rates come from a least-squares slope over the last few frames, which adds lag and noise.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = ["FEEDBACK_MODELS", "CableFeedback", "FeedbackModel"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FeedbackModel:
    """A cable-state measurement pipeline; rate_hz = 0 means no cable feedback at all."""

    name: str
    rate_hz: float
    latency_s: float
    angle_noise_rad: float
    angle_noise_tau_s: float  # 0: independent per sample
    rate_noise_rad_s: float
    rate_noise_tau_s: float
    # 0: the pipeline measures rates; k >= 2: rates are the slope of the last k angle samples.
    rate_from_last: int = 0


FEEDBACK_MODELS = {
    "event": FeedbackModel("event", 200.0, 0.005, np.radians(1.5), 0.10, np.radians(12.0), 0.05),
    "frame": FeedbackModel("frame", 30.0, 0.033, np.radians(1.5), 0.0, 0.0, 0.0, rate_from_last=4),
    "none": FeedbackModel("none", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    # The true state at every control step, for comparing solvers rather than sensors.
    "truth": FeedbackModel("truth", 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0),
}


@dataclass
class CableFeedback:
    """Stateful sampler of one model: `observe(t, truth)` each control step, `latest()` what has arrived."""

    model: FeedbackModel
    seed: int = 0
    _rng: np.random.Generator = field(init=False)
    _next_sample_s: float = field(init=False, default=0.0)
    _in_flight: deque[tuple[float, FloatArray]] = field(init=False)
    _angles: deque[tuple[float, FloatArray]] = field(init=False)
    _error: FloatArray = field(init=False)
    _last_t: float | None = field(init=False, default=None)
    _latest: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._in_flight, self._angles = deque(), deque(maxlen=max(self.model.rate_from_last, 1))
        self._error = np.zeros(4)
        self._latest = np.zeros(4)

    def observe(self, t_s: float, truth: FloatArray) -> None:
        """Take the samples due by t_s from the true (phi_L, theta_L, phi_L_dot, theta_L_dot)."""
        if self.model.rate_hz <= 0.0:
            return
        while self._next_sample_s <= t_s + 1e-9:
            sample = self._measure(self._next_sample_s, truth)
            self._in_flight.append((self._next_sample_s + self.model.latency_s, sample))
            self._next_sample_s += 1.0 / self.model.rate_hz

    def latest(self, t_s: float) -> FloatArray:
        """The newest measurement delivered by t_s; zeros before the first (and always, for "none")."""
        while self._in_flight and self._in_flight[0][0] <= t_s + 1e-9:
            self._latest = self._in_flight.popleft()[1]
        return self._latest

    def _measure(self, t_s: float, truth: FloatArray) -> FloatArray:
        m = self.model
        dt = 1.0 / m.rate_hz if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        self._error[:2] = _gauss_markov(self._error[:2], m.angle_noise_rad, m.angle_noise_tau_s, dt, self._rng)
        self._error[2:] = _gauss_markov(self._error[2:], m.rate_noise_rad_s, m.rate_noise_tau_s, dt, self._rng)
        out = truth + self._error
        if m.rate_from_last >= 2:
            self._angles.append((t_s, out[:2].copy()))
            out[2:] = _slope(self._angles)
        return out


def _gauss_markov(e: FloatArray, std: float, tau_s: float, dt_s: float, rng: np.random.Generator) -> FloatArray:
    if std <= 0.0:
        return np.zeros_like(e)
    if tau_s <= 0.0:
        return np.asarray(std * rng.standard_normal(e.shape))
    a = np.exp(-dt_s / tau_s)
    return np.asarray(a * e + std * np.sqrt(1.0 - a * a) * rng.standard_normal(e.shape))


def _slope(samples: deque[tuple[float, FloatArray]]) -> FloatArray:
    if len(samples) < 2:
        return np.zeros(2)
    t = np.array([s[0] for s in samples])
    y = np.array([s[1] for s in samples])
    tc = t - t.mean()
    return np.asarray((tc @ (y - y.mean(axis=0))) / float(tc @ tc))
