"""A DVS pixel model: log-intensity contrast threshold with per-pixel mismatch, events timed by linear
interpolation between render steps, a refractory period, background-activity noise and hot pixels.

Each pixel remembers the log intensity of its last event. When the rendered log intensity has moved by
more than the pixel's ON or OFF threshold, it emits one event per threshold crossed, timed where the
linear interpolation between the two renders crosses each level. Crossings closer than the refractory
period to the pixel's previous event are lost and the reference stays at the last emitted level, so the
pixel fires later if the change persists, as a real pixel whose reset is held does.

`step_pixels` steps only the pixels a caller knows may have changed (a live camera over plain ground: where
the cable is and was), and those still behind their level (`lagging`); every other pixel's image and
reference are as they were, so it would emit nothing, and the events are the same as a whole step's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.events.types import EVENT_DTYPE, EventArray

__all__ = ["DvsParameters", "DvsSensor"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class DvsParameters:
    """Sensor behaviour; defaults are typical of a DAVIS 346 with default biases."""

    threshold: float = 0.25  # log-intensity contrast
    threshold_sigma: float = 0.03  # per-pixel mismatch (std of the threshold)
    refractory_us: int = 100
    noise_rate_hz: float = 0.2  # background activity per pixel
    hot_pixel_fraction: float = 2e-4
    hot_pixel_rate_hz: float = 300.0


class DvsSensor:
    """Turns a sequence of rendered log-intensity images into time-ordered events."""

    def __init__(self, width: int, height: int, params: DvsParameters, rng: np.random.Generator) -> None:
        self.width, self.height, self.params, self.rng = width, height, params, rng
        n = width * height
        self._c_on = np.clip(rng.normal(params.threshold, params.threshold_sigma, n), 0.05, None)
        self._c_off = np.clip(rng.normal(params.threshold, params.threshold_sigma, n), 0.05, None)
        n_hot = round(params.hot_pixel_fraction * n)
        self._hot = rng.choice(n, size=n_hot, replace=False)
        self._hot_polarity = rng.integers(0, 2, size=n_hot).astype(np.uint8)
        self._ref: FloatArray | None = None
        self._prev: FloatArray | None = None
        self._last_us = np.full(n, -(10**12), dtype=np.int64)
        self._t_prev_us = 0
        # Pixels whose reference is still a threshold or more from the image (crossings lost to the
        # refractory period): they fire in a later step even if the image holds still.
        self.lagging: npt.NDArray[np.intp] = np.empty(0, dtype=np.intp)

    def reset(self, log_image: FloatArray, t_us: int) -> None:
        """Start from a first image: every pixel's reference is its current level."""
        self._ref = log_image.ravel().copy()
        self._prev = self._ref.copy()
        self._t_prev_us = t_us

    def step(self, log_image: FloatArray, t_us: int) -> EventArray:
        """Events in (previous render time, t_us] for the new render, noise included, time-ordered."""
        if self._ref is None or self._prev is None:
            raise RuntimeError("DvsSensor.step() before reset()")
        cur = log_image.ravel()
        signal = self._threshold_events(self._ref, self._prev, cur, t_us, None)
        self._prev = cur.copy()
        return self._with_noise(signal, t_us)

    def step_pixels(self, log_values: FloatArray, pixels: npt.NDArray[np.intp], t_us: int) -> EventArray:
        """As `step`, for a render whose other pixels are as they were in the last one: log_values at the
        flat indices `pixels` (unique, and holding `lagging`)."""
        if self._ref is None or self._prev is None:
            raise RuntimeError("DvsSensor.step_pixels() before reset()")
        ref, prev = self._ref[pixels], self._prev[pixels]
        signal = self._threshold_events(ref, prev, log_values, t_us, pixels)
        self._ref[pixels] = ref
        self._prev[pixels] = log_values
        return self._with_noise(signal, t_us)

    def _with_noise(self, signal: EventArray, t_us: int) -> EventArray:
        noise = self._noise_events(self._t_prev_us, t_us)
        self._t_prev_us = t_us
        events = np.concatenate([signal, noise])
        return events[np.argsort(events["t"], kind="stable")]

    def _threshold_events(self, ref: FloatArray, prev: FloatArray, cur: FloatArray, t_us: int,
                          pixels: npt.NDArray[np.intp] | None) -> EventArray:
        """Threshold crossings since the previous render of these pixels (flat indices `pixels`, None: all
        of them); updates `ref` (theirs) in place, and `lagging`."""
        c_on = self._c_on if pixels is None else self._c_on[pixels]
        c_off = self._c_off if pixels is None else self._c_off[pixels]
        delta = cur - ref
        on = delta >= c_on
        off = -delta >= c_off
        pix = np.flatnonzero(on | off)
        if pix.size == 0:
            self.lagging = np.empty(0, dtype=np.intp)
            return np.empty(0, dtype=EVENT_DTYPE)
        flat = pix if pixels is None else pixels[pix]  # the sensor's own indices of the crossing pixels
        sign = np.where(on[pix], 1.0, -1.0)
        c = np.where(on[pix], c_on[pix], c_off[pix])
        count = np.floor(np.abs(delta[pix]) / c).astype(np.int64)
        # Crossing k (1-based) is at level ref + sign * k * c; time by linear interpolation in the step.
        rep = np.repeat(np.arange(pix.size), count)
        k = np.arange(rep.size) - np.repeat(np.cumsum(count) - count, count) + 1
        level = ref[pix][rep] + sign[rep] * k * c[rep]
        slope = cur[pix] - prev[pix]
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(slope[rep] != 0.0, (level - prev[pix][rep]) / slope[rep], 1.0)
        dt = t_us - self._t_prev_us
        t = self._t_prev_us + np.ceil(np.clip(frac, 0.0, 1.0) * dt).astype(np.int64)
        t = np.maximum(t, self._t_prev_us + 1)
        keep = self._refractory_keep(flat, rep, t)
        kept_pix_idx = rep[keep]
        # The reference moves to the level of each pixel's last emitted event.
        last_level = np.full(pix.size, np.nan)
        last_level[kept_pix_idx] = level[keep]
        moved = ~np.isnan(last_level)
        ref[pix[moved]] = last_level[moved]
        behind = cur[pix] - ref[pix]
        self.lagging = flat[(behind >= c_on[pix]) | (-behind >= c_off[pix])]
        out = np.empty(kept_pix_idx.size, dtype=EVENT_DTYPE)
        emitted = flat[kept_pix_idx]
        out["t"] = t[keep]
        out["x"] = emitted % self.width
        out["y"] = emitted // self.width
        out["p"] = (sign[kept_pix_idx] > 0).astype(np.uint8)
        return out

    def _refractory_keep(
        self, pix: npt.NDArray[np.intp], rep: npt.NDArray[np.intp], t: npt.NDArray[np.int64]
    ) -> npt.NDArray[np.bool_]:
        """Keep crossings at least refractory_us after the previously kept event of the same pixel."""
        refr = self.params.refractory_us
        keep = np.zeros(rep.size, dtype=bool)
        last = self._last_us[pix].copy()
        # Crossings of one pixel are consecutive in `rep`; walk them in rounds, one crossing per pixel each.
        order_in_pixel = np.arange(rep.size) - np.searchsorted(rep, rep)
        for k in range(int(order_in_pixel.max()) + 1 if rep.size else 0):
            sel = np.flatnonzero(order_in_pixel == k)
            ok = t[sel] - last[rep[sel]] >= refr
            keep[sel[ok]] = True
            last[rep[sel[ok]]] = t[sel[ok]]
        self._last_us[pix] = last
        return keep

    def _noise_events(self, t0_us: int, t1_us: int) -> EventArray:
        p = self.params
        span_s = (t1_us - t0_us) / 1e6
        n_pix = self.width * self.height
        n_ba = self.rng.poisson(p.noise_rate_hz * n_pix * span_s)
        n_hot = self.rng.poisson(p.hot_pixel_rate_hz * span_s, size=self._hot.size)
        flat = np.concatenate([self.rng.integers(0, n_pix, n_ba), np.repeat(self._hot, n_hot)])
        pol = np.concatenate(
            [self.rng.integers(0, 2, n_ba).astype(np.uint8), np.repeat(self._hot_polarity, n_hot)]
        )
        out = np.empty(flat.size, dtype=EVENT_DTYPE)
        out["t"] = self.rng.integers(t0_us + 1, t1_us + 1, flat.size)
        out["x"] = flat % self.width
        out["y"] = flat // self.width
        out["p"] = pol
        return out
