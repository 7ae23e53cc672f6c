"""ESIM-style event generation from a renderer of log intensity, with a DAVIS240C-like pixel.

The renderer is sampled along time with an adaptive step: after each sample the largest per-pixel
change of log intensity per second over the last step (of the rendered and of the low-passed
signal, whichever is larger) predicts the next step, chosen so that no pixel is expected to change
by more than ``max_step_fraction`` of the smaller mean threshold, within [min_dt_s, max_dt_s].
Between two samples each pixel's (low-passed) log intensity is taken as linear in time.

The pixel model, each part a setting of :class:`EventSimulatorConfig` (DAVIS240C defaults):

- **Photoreceptor low-pass.** The log intensity the comparator sees is a first-order IIR of the
  rendered one, applied per sample with the actual step ``dt`` (``y += (1 - exp(-2 pi f dt)) (x -
  y)`` with the sample's input ``x``, stable for any step), whose cutoff rises with brightness as in
  v2e: ``f = lowpass_cutoff_hz x (d + (1 - d) I)`` for the linear intensity ``I = exp(x) - log_eps``
  (1 the scenes' white), ``d`` = ``lowpass_dark_fraction``. A cutoff of 0 turns it off.
- **Thresholds.** Each pixel has its own ON and OFF threshold means, drawn once from
  N(``contrast_threshold_pos``, ``contrast_threshold_sigma_pos``) and N(``contrast_threshold_neg``,
  ``contrast_threshold_sigma_neg``) clipped at ``contrast_threshold_min`` (asymmetric: a DAVIS's
  OFF events outnumber its ON events). Each event redraws that pixel's next ON and OFF thresholds
  around its means with ``threshold_noise_sigma`` (per-event threshold noise, as DVS-Voltmeter and
  v2e). A pixel emits an event each time its log intensity moves by its current threshold away from
  the level of its last event; several crossings in one step give several events, their timestamps
  interpolated linearly. Timestamps are quantised to ``time_resolution_s`` (1 us, like a DAVIS).
- **Refractory period.** An event closer than ``refractory_s`` to the previous event kept at the
  same pixel is dropped (its threshold crossing still moves the pixel's reference level, as a DAVIS
  pixel resets during its refractory period and loses the change).
- **Leak events.** Each pixel's reference level drifts down by ``leak_rate_hz`` of its mean ON
  threshold per second (v2e's leak), so a static pixel emits ON events at about ``leak_rate_hz``.
- **Shot noise.** Events arrive as a Poisson process at ``shot_noise_rate_hz`` per pixel for a
  pixel at intensity 1, ``(1 + shot_noise_dark_gain (1 - I))`` times that at intensity ``I`` (more
  in the dark, as v2e), ON with probability ``shot_noise_on_fraction``.
- **Hot pixels.** ``hot_pixel_count`` pixels, drawn at the start, fire at ``hot_pixel_rate_hz``
  (Poisson), ON with probability ``hot_pixel_on_fraction``.

Shot-noise and hot-pixel events pass through the refractory filter and do not move the reference
level. All per-sample work is vectorised over pixels; the only Python loops are over time samples
and over the (few) crossings a pixel makes in one step.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from eventpose.progress import progress_bar
from eventpose.types import EventArray

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EventSimulatorConfig:
    """Parameters of :func:`simulate_events`: the DAVIS240C-like pixel model (see the module
    docstring) and the sampling. Thresholds are in log-intensity units, times in s, rates in Hz per
    pixel. :meth:`ideal` gives the ideal pixel (no low-pass, threshold noise, leak, noise or
    refractory period)."""

    # pixel model (generator version 3): the thresholds and refractory period were tuned with
    # benchmarks/bench_sensor.py so that the sensor figures (eventpose.evaluation.sensor) of
    # rate-matched simulated stretches match the Event Camera Dataset's shapes_rotation and
    # poster_translation excerpts (DAVIS240C; boxes_rotation and dynamic_translation held out):
    # ON share (C- < C+: OFF events outnumber ON), same-pixel interval p5 (the refractory period)
    # and median, polarity run; the low-pass, leak and noise settings are v2e-like, not tuned.
    # Issue 28's calibration: each excerpt against the stretch of its own moment of a 60-s
    # trajectory; 12 candidates of (C+, C-, refractory ms, threshold noise) scored by the
    # calibration targets met (of 12), then the summed |ratio - 1|: (0.5, 0.38, 2.3, 0.03) 11,
    # 1.99; refractory 2.0 / 1.95 / 1.9 ms 11, 1.61 / 1.60 / 1.62; (0.45, 0.34, 2.0) with noise
    # 0.03 / 0 / 0.08: 10; (0.46, 0.35, 2.0) 10; (0.40, 0.30, 2.0) 9; (0.55, 0.42, 2.0) 11, 1.92;
    # (0.48, 0.365) at 2.0 / 1.95 ms 11, 1.55 / 1.54; chosen (0.48, 0.365, 2.0, 0.02) 11, 1.45
    # (poster_translation's isolated share stays outside: 1.5-2x in every candidate)
    contrast_threshold_pos: float = 0.48
    contrast_threshold_neg: float = 0.365
    contrast_threshold_sigma_pos: float = 0.05
    contrast_threshold_sigma_neg: float = 0.04
    threshold_noise_sigma: float = 0.02
    contrast_threshold_min: float = 0.05
    refractory_s: float = 2.0e-3
    lowpass_cutoff_hz: float = 300.0
    lowpass_dark_fraction: float = 0.1
    leak_rate_hz: float = 0.1
    shot_noise_rate_hz: float = 0.1
    shot_noise_dark_gain: float = 2.0
    shot_noise_on_fraction: float = 0.5
    hot_pixel_count: int = 3
    hot_pixel_rate_hz: float = 50.0
    hot_pixel_on_fraction: float = 0.5
    # sampling
    log_eps: float = 1e-3
    # 1.5 x the smaller threshold (0.365): about 0.55 log units per sample (version 2's bound was about 0.6)
    max_step_fraction: float = 1.5
    min_dt_s: float = 1e-5
    max_dt_s: float = 1e-3
    time_resolution_s: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("contrast_threshold_pos", "contrast_threshold_neg", "contrast_threshold_min",
                     "log_eps", "max_step_fraction", "min_dt_s", "max_dt_s", "time_resolution_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("contrast_threshold_sigma_pos", "contrast_threshold_sigma_neg", "threshold_noise_sigma",
                     "refractory_s", "lowpass_cutoff_hz", "leak_rate_hz", "shot_noise_rate_hz",
                     "shot_noise_dark_gain", "hot_pixel_count", "hot_pixel_rate_hz"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("lowpass_dark_fraction", "shot_noise_on_fraction", "hot_pixel_on_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if int(self.hot_pixel_count) != self.hot_pixel_count:
            raise ValueError(f"hot_pixel_count must be an integer, got {self.hot_pixel_count}")
        if self.min_dt_s > self.max_dt_s:
            raise ValueError(f"min_dt_s {self.min_dt_s} exceeds max_dt_s {self.max_dt_s}")

    @classmethod
    def ideal(cls, **changes) -> "EventSimulatorConfig":
        """The ideal pixel: thresholds drawn once per pixel (spreads as the defaults) and nothing
        else (no per-event threshold noise, low-pass, refractory period, leak, shot noise or hot
        pixels); ``changes`` override any setting."""
        settings = {"threshold_noise_sigma": 0.0, "refractory_s": 0.0, "lowpass_cutoff_hz": 0.0,
                    "leak_rate_hz": 0.0, "shot_noise_rate_hz": 0.0, "hot_pixel_count": 0}
        return cls(**{**settings, **changes})

    def as_dict(self) -> dict:
        """The settings by name (JSON-ready), as a simulation stamp records them."""
        return dataclasses.asdict(self)


def sample_contrast_thresholds(shape: tuple[int, int], config: EventSimulatorConfig,
                               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ON and OFF threshold means, each float32 ``shape`` = (height, width):
    N(C+, sigma+) and N(C-, sigma-) clipped below at ``contrast_threshold_min``."""
    c_pos = rng.normal(config.contrast_threshold_pos, config.contrast_threshold_sigma_pos, shape)
    c_neg = rng.normal(config.contrast_threshold_neg, config.contrast_threshold_sigma_neg, shape)
    lo = config.contrast_threshold_min
    return np.maximum(c_pos, lo).astype(np.float32), np.maximum(c_neg, lo).astype(np.float32)


def threshold_crossings(log_prev: np.ndarray, log_new: np.ndarray, reference: np.ndarray,
                        c_pos: np.ndarray, c_neg: np.ndarray, active: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The threshold crossings of one step, for flat per-pixel float32 arrays (P,).

    ``log_prev`` / ``log_new``: log intensity at the step's start / end; ``reference``: the level
    of each pixel's last event (within one threshold of ``log_prev``); ``c_pos`` / ``c_neg``: the
    thresholds; ``active``: the pixels with ``log_new - reference`` >= c_pos or <= -c_neg, if the
    caller has them already. Returns ``(pixel, polarity, fraction, active, new_reference)``: one
    entry per crossing, pixel index int64, polarity int8 +-1, fraction float64 in [0, 1] of the
    step at which the linear ramp crosses the level, in time order within each pixel; ``active``
    int64 the pixels that crossed and ``new_reference`` float32 their updated levels.
    Inputs are not modified.
    """
    if active is None:
        delta = log_new - reference
        active = np.flatnonzero((delta >= c_pos) | (delta <= -c_neg))
    if active.size == 0:
        empty = np.zeros(0, np.int64)
        return empty, np.zeros(0, np.int8), np.zeros(0), empty, np.zeros(0, np.float32)
    ref = reference[active].astype(np.float64)
    new = log_new[active].astype(np.float64)
    prev = log_prev[active].astype(np.float64)
    d = new - ref
    up = d > 0
    c = np.where(up, c_pos[active], c_neg[active]).astype(np.float64)
    count = np.floor(np.abs(d) / c).astype(np.int64)
    step = np.where(up, c, -c)
    new_reference = (ref + count * step).astype(np.float32)
    if count.max() == 1:  # the common case: one crossing per active pixel
        level = ref + step
        ramp = new - prev
        with np.errstate(divide="ignore", invalid="ignore"):
            fraction = np.where(ramp != 0, (level - prev) / ramp, 1.0)
        return active, np.where(up, 1, -1).astype(np.int8), np.clip(fraction, 0.0, 1.0), active, new_reference
    which = np.repeat(np.arange(active.size), count)
    k = np.arange(which.size) - np.repeat(np.cumsum(count) - count, count) + 1
    level = ref[which] + k * step[which]
    lp = prev[which]
    ramp = new[which] - lp
    with np.errstate(divide="ignore", invalid="ignore"):
        fraction = np.where(ramp != 0, (level - lp) / ramp, 1.0)
    return (active[which], np.where(up[which], 1, -1).astype(np.int8), np.clip(fraction, 0.0, 1.0), active,
            new_reference)


def _active_pixels(log_new: np.ndarray, reference: np.ndarray, c_pos: np.ndarray,
                   minus_c_neg: np.ndarray, width: int) -> np.ndarray:
    """Flat indices (int64, row-major) of the pixels whose ``log_new - reference`` reaches
    ``c_pos`` or ``minus_c_neg``; all (height, width) float32. OpenCV, as it is several times faster
    than numpy for these whole-image operations."""
    delta = cv2.subtract(log_new, reference)
    mask = cv2.bitwise_or(cv2.compare(delta, c_pos, cv2.CMP_GE), cv2.compare(delta, minus_c_neg, cv2.CMP_LE))
    if cv2.countNonZero(mask) == 0:
        return np.zeros(0, np.int64)
    xy = cv2.findNonZero(mask).reshape(-1, 2).astype(np.int64)
    return xy[:, 1] * width + xy[:, 0]


class _NormalPool:
    """Standard normal draws from ``rng``, drawn 2**18 at a time (one call per event step costs
    more than the draws)."""

    def __init__(self, rng: np.random.Generator, size: int = 1 << 18) -> None:
        self._rng, self._size = rng, size
        self._pool = np.zeros(0)
        self._next = 0

    def take(self, n: int) -> np.ndarray:
        if self._next + n > self._pool.size:
            self._pool = np.concatenate([self._pool[self._next:], self._rng.standard_normal(max(self._size, n))])
            self._next = 0
        out = self._pool[self._next:self._next + n]
        self._next += n
        return out


def _noise_events(num_pixels: int, hot_pixels: np.ndarray, t_start_s: float, t_end_s: float,
                  config: EventSimulatorConfig, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Shot-noise candidates and hot-pixel events in (t_start, t_end]: (time in resolution ticks
    int64, pixel int64, polarity int8, draw float64), sorted by time. Shot-noise candidates come at
    the darkest pixel's rate ``shot_noise_rate_hz x (1 + shot_noise_dark_gain)``; one is kept when its
    draw (uniform in [0, 1 + gain)) is below ``1 + gain (1 - I)`` at its pixel's intensity ``I``, so
    a pixel fires at its own rate. Hot-pixel events have draw -1 (always kept)."""
    duration = t_end_s - t_start_s
    gain = config.shot_noise_dark_gain
    expected = config.shot_noise_rate_hz * (1.0 + gain) * num_pixels * duration
    n = int(rng.poisson(expected)) if expected > 0 else 0
    t = rng.uniform(t_start_s, t_end_s, n)
    pixel = rng.integers(0, num_pixels, n).astype(np.int64)
    polarity = np.where(rng.random(n) < config.shot_noise_on_fraction, 1, -1).astype(np.int8)
    draw = rng.random(n) * (1.0 + gain)
    if hot_pixels.size and config.hot_pixel_rate_hz > 0:
        counts = rng.poisson(config.hot_pixel_rate_hz * duration, hot_pixels.size)
        m = int(counts.sum())
        t = np.concatenate([t, rng.uniform(t_start_s, t_end_s, m)])
        pixel = np.concatenate([pixel, np.repeat(hot_pixels.astype(np.int64), counts)])
        polarity = np.concatenate([polarity, np.where(rng.random(m) < config.hot_pixel_on_fraction, 1, -1
                                                      ).astype(np.int8)])
        draw = np.concatenate([draw, np.full(m, -1.0)])
    order = np.argsort(t, kind="stable")
    ticks = np.rint(t[order] / config.time_resolution_s).astype(np.int64)
    start_tick = int(np.rint(t_start_s / config.time_resolution_s))
    ticks = np.maximum(ticks, start_tick + 1)
    return ticks, pixel[order], polarity[order], draw[order]


def _step_crossings(sig_prev: np.ndarray, sig_new: np.ndarray, reference: np.ndarray, cur_pos: np.ndarray,
                    cur_neg: np.ndarray, active: np.ndarray, drift: np.ndarray | None,
                    redraw: Callable[[np.ndarray], None] | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The threshold crossings of one step at the ``active`` pixels (int64 flat indices), one at a
    time per pixel so that each event can redraw the pixel's thresholds (``redraw(pixels)``
    updates ``cur_pos`` / ``cur_neg`` there; None keeps them). Flat float32 (P,) arrays:
    ``sig_prev`` / ``sig_new`` the (low-passed) log intensity at the step's ends, ``reference`` the
    levels of the last events at the step's end (updated in place), ``drift`` the leak's fall of the
    reference over the step (or None). Returns ``(pixel int64, polarity int8, fraction float64 in
    [0, 1] of the step, rounds)``, in time order within each pixel; ``rounds`` is how many
    crossings the busiest pixel made."""
    new = sig_new[active].astype(np.float64)
    prev = sig_prev[active].astype(np.float64)
    if drift is not None:  # the reference falls linearly over the step: as a signal rising by the drift
        prev -= drift[active]
    ref = reference[active].astype(np.float64)
    pixels, polarities, fractions = [], [], []
    idx = np.arange(active.size)
    rounds = 0
    while idx.size:
        a = active[idx]
        d = new[idx] - ref[idx]
        up = d > 0
        c = np.where(up, cur_pos[a], cur_neg[a]).astype(np.float64)
        ok = np.abs(d) >= c
        if not ok.all():
            idx, a, up, c = idx[ok], a[ok], up[ok], c[ok]
            if not idx.size:
                break
        level = ref[idx] + np.where(up, c, -c)
        p = prev[idx]
        ramp = new[idx] - p
        with np.errstate(divide="ignore", invalid="ignore"):
            fraction = np.where(ramp != 0, (level - p) / ramp, 1.0)
        pixels.append(a)
        polarities.append(np.where(up, 1, -1).astype(np.int8))
        fractions.append(np.clip(fraction, 0.0, 1.0))
        ref[idx] = level
        if redraw is not None:
            redraw(a)
        rounds += 1
    reference[active] = ref.astype(np.float32)
    if not pixels:
        return np.zeros(0, np.int64), np.zeros(0, np.int8), np.zeros(0), 0
    if rounds == 1:
        return pixels[0], polarities[0], fractions[0], 1
    return np.concatenate(pixels), np.concatenate(polarities), np.concatenate(fractions), rounds


def _refractory_filter(ticks: np.ndarray, pixel: np.ndarray, last_tick: np.ndarray,
                       refractory_ticks: int, unique_pixels: bool) -> np.ndarray:
    """Boolean keep-mask over candidate events (any order): greedy, per pixel in time order, an
    event is kept when it comes at least ``refractory_ticks`` after the pixel's last kept event.
    Updates ``last_tick`` (the simulator's own state) with the kept events."""
    if unique_pixels:
        keep = ticks - last_tick[pixel] >= refractory_ticks
        last_tick[pixel[keep]] = ticks[keep]
        return keep
    order = np.lexsort((ticks, pixel))
    pix_sorted = pixel[order]
    first = np.ones(order.size, bool)
    first[1:] = pix_sorted[1:] != pix_sorted[:-1]
    index = np.arange(order.size)
    rank = index - np.maximum.accumulate(np.where(first, index, 0))
    keep = np.zeros(order.size, bool)
    for r in range(int(rank.max()) + 1):  # each pixel appears at most once per rank
        sel = order[rank == r]
        ok = ticks[sel] - last_tick[pixel[sel]] >= refractory_ticks
        kept = sel[ok]
        keep[kept] = True
        last_tick[pixel[kept]] = ticks[kept]
    return keep


def simulate_events(render_log: Callable[[float], np.ndarray], t_start_s: float, t_end_s: float,
                    c_pos: np.ndarray, c_neg: np.ndarray, config: EventSimulatorConfig,
                    rng: np.random.Generator, *, progress: bool = False) -> EventArray:
    """Events of a pixel array watching ``render_log(t)`` (float32 (height, width) log intensity
    ``log(I + config.log_eps)`` at ``t`` s) over (t_start_s, t_end_s].

    ``c_pos`` / ``c_neg``: per-pixel ON / OFF threshold means (height, width), e.g. from
    :func:`sample_contrast_thresholds`; ``rng`` draws the per-event threshold noise, the hot pixels
    and the noise events. The low-pass starts settled on the first render. Returns the events
    sorted by time (stable), x the column, y the row, timestamps in s quantised to
    ``config.time_resolution_s``. ``progress`` shows a tqdm bar on stderr (simulated seconds).
    """
    if not t_end_s > t_start_s:
        raise ValueError(f"t_end_s {t_end_s} must exceed t_start_s {t_start_s}")
    height, width = c_pos.shape
    num_pixels = height * width
    mean_pos = np.ascontiguousarray(c_pos, dtype=np.float32)
    mean_neg = np.ascontiguousarray(c_neg, dtype=np.float32)
    sigma = config.threshold_noise_sigma
    # the thresholds in force at each pixel: redrawn around the means after each event
    cur_pos, cur_neg = (mean_pos.copy(), mean_neg.copy()) if sigma > 0 else (mean_pos, mean_neg)
    minus_cur_neg = -cur_neg
    flat_cur_pos, flat_cur_neg, flat_minus_neg = cur_pos.ravel(), cur_neg.ravel(), minus_cur_neg.ravel()
    flat_mean_pos, flat_mean_neg = mean_pos.ravel(), mean_neg.ravel()
    lo = config.contrast_threshold_min

    normals = _NormalPool(rng)

    def redraw(pixels: np.ndarray) -> None:
        n = pixels.size
        z = normals.take(2 * n)
        flat_cur_pos[pixels] = np.maximum(flat_mean_pos[pixels] + sigma * z[:n], lo)
        neg = np.maximum(flat_mean_neg[pixels] + sigma * z[n:], lo)
        flat_cur_neg[pixels] = neg
        flat_minus_neg[pixels] = -neg

    res = config.time_resolution_s
    refractory_ticks = int(round(config.refractory_s / res))
    hot_pixels = rng.choice(num_pixels, min(int(config.hot_pixel_count), num_pixels), replace=False)
    noise_ticks, noise_pixel, noise_pol, noise_draw = _noise_events(num_pixels, hot_pixels, t_start_s, t_end_s,
                                                                    config, rng)
    noise_next = 0
    gain = config.shot_noise_dark_gain
    eps = config.log_eps
    lowpass = config.lowpass_cutoff_hz > 0
    dark = config.lowpass_dark_fraction
    omega = 2.0 * np.pi * config.lowpass_cutoff_hz
    leak_slope = (config.leak_rate_hz * mean_pos).astype(np.float32) if config.leak_rate_hz > 0 else None

    step_limit = config.max_step_fraction * min(config.contrast_threshold_pos, config.contrast_threshold_neg)
    last_tick = np.full(num_pixels, np.iinfo(np.int64).min // 2, dtype=np.int64)
    t_prev = float(t_start_s)
    raw_prev = np.ascontiguousarray(render_log(t_prev), dtype=np.float32)
    if raw_prev.shape != (height, width):
        raise ValueError(f"renderer gave an image of {raw_prev.shape}, thresholds are {(height, width)}")
    sig_prev = raw_prev.copy()  # the low-passed log intensity the comparators see
    reference = sig_prev.copy()  # (height, width); flat_reference is a view of it
    flat_reference = reference.ravel()
    drift = np.empty_like(reference) if leak_slope is not None else None
    dt = config.min_dt_s
    chunks_t, chunks_pix, chunks_pol = [], [], []
    num_samples = 0
    wall_start = time.perf_counter()

    bar = progress_bar(round(t_end_s - t_start_s, 6), unit="s", desc="simulating", enabled=progress,
                       bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]")
    pending = 0.0
    while t_prev < t_end_s:
        t_new = min(t_prev + dt, t_end_s)
        if t_end_s - t_new < 0.1 * config.min_dt_s:
            t_new = t_end_s
        h = t_new - t_prev
        raw_new = np.ascontiguousarray(render_log(t_new), dtype=np.float32)
        if not cv2.checkRange(raw_new):
            raise ValueError(f"the renderer gave a non-finite log intensity at t = {t_new:.9f} s")
        num_samples += 1
        if lowpass:
            # first-order IIR with the actual step, its cutoff rising with the linear intensity
            # I = exp(raw) - eps: decay = exp(-omega h (d + (1 - d) I)), one fused exponent
            linear = cv2.exp(raw_new)
            decay = cv2.exp(cv2.addWeighted(linear, -omega * h * (1.0 - dark), linear, 0.0,
                                            -omega * h * (dark - (1.0 - dark) * eps)))
            sig_new = cv2.add(raw_new, cv2.multiply(cv2.subtract(sig_prev, raw_new), decay))
        else:
            sig_new = raw_new
        if drift is not None:
            cv2.multiply(leak_slope, h, dst=drift)
            cv2.subtract(reference, drift, dst=reference)
        active = _active_pixels(sig_new, reference, cur_pos, minus_cur_neg, width)
        if active.size:
            pixel, polarity, fraction, rounds = _step_crossings(
                sig_prev.ravel(), sig_new.ravel(), flat_reference, flat_cur_pos, flat_cur_neg, active,
                None if drift is None else drift.ravel(), redraw if sigma > 0 else None)
        else:
            pixel, polarity, fraction, rounds = active, np.zeros(0, np.int8), np.zeros(0), 0
        ticks = np.rint((t_prev + fraction * h) / res).astype(np.int64)
        tick_new = int(np.rint(t_new / res))
        noise_stop = int(np.searchsorted(noise_ticks, tick_new, side="right"))
        unique = rounds <= 1
        if noise_stop > noise_next:
            n_pix = noise_pixel[noise_next:noise_stop]
            n_draw = noise_draw[noise_next:noise_stop]
            if gain > 0:  # thin the shot-noise candidates to each pixel's own (intensity-dependent) rate
                level = np.clip(np.exp(raw_new.ravel()[n_pix].astype(np.float64)) - eps, 0.0, 1.0)
                keep = n_draw < 1.0 + gain * (1.0 - level)
            else:
                keep = n_draw < 1.0
            ticks = np.concatenate([ticks, noise_ticks[noise_next:noise_stop][keep]])
            pixel = np.concatenate([pixel, n_pix[keep]])
            polarity = np.concatenate([polarity, noise_pol[noise_next:noise_stop][keep]])
            noise_next = noise_stop
            unique = False
        if ticks.size:
            if refractory_ticks > 0:
                keep = _refractory_filter(ticks, pixel, last_tick, refractory_ticks, unique)
                ticks, pixel, polarity = ticks[keep], pixel[keep], polarity[keep]
            order = np.argsort(ticks, kind="stable")
            chunks_t.append(ticks[order])
            chunks_pix.append(pixel[order].astype(np.int32))  # 13 bytes per event held, not 17
            chunks_pol.append(polarity[order])
        # adaptive step: the largest per-pixel rate of change over this step (rendered or
        # low-passed, whichever is larger) predicts the next
        change = cv2.norm(raw_new, raw_prev, cv2.NORM_INF)
        if lowpass:
            change = max(change, cv2.norm(sig_new, sig_prev, cv2.NORM_INF))
        rate = change / h
        dt = config.max_dt_s if rate <= 0 else min(max(step_limit / rate, config.min_dt_s), config.max_dt_s)
        pending += h
        if pending > 0.01 and bar is not None:
            bar.update(pending)
            pending = 0.0
        t_prev, raw_prev, sig_prev = t_new, raw_new, sig_new
    if bar is not None:
        bar.update(pending)
        bar.close()

    events = _events_of_steps(chunks_t, chunks_pix, chunks_pol, res, width)
    log.info("simulated %.3f s in %.1f s wall: %d samples, %d events (%.2f M events/s)",
             t_end_s - t_start_s, time.perf_counter() - wall_start, num_samples, len(events),
             len(events) / (t_end_s - t_start_s) / 1e6)
    return events


def _events_of_steps(ticks: list, pixels: list, polarities: list, resolution_s: float, width: int) -> EventArray:
    """The EventArray of the steps' events, each step's sorted by time already: times from ticks of
    ``resolution_s``, x and y from the flat pixel index of a sensor ``width`` wide."""
    tick = np.concatenate(ticks) if ticks else np.zeros(0, np.int64)
    pixel = np.concatenate(pixels) if pixels else np.zeros(0, np.int32)
    polarity = np.concatenate(polarities) if polarities else np.zeros(0, np.int8)
    return EventArray(tick.astype(np.float64) * resolution_s, (pixel % width).astype(np.uint16),
                      (pixel // width).astype(np.uint16), polarity)
