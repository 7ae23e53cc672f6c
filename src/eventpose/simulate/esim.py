"""ESIM-style event generation from a renderer of log intensity.

The renderer is sampled along time with an adaptive step: after each sample the largest per-pixel
change of log intensity per second over the last step predicts the next step, chosen so that no
pixel is expected to change by more than ``max_step_fraction`` of the contrast threshold, within
[min_dt_s, max_dt_s]. Between two samples each pixel's log intensity is taken as linear in time.
A pixel emits an event each time its log intensity moves by its threshold (``C+`` up, ``C-``
down, per pixel, drawn once from N(C, sigma) clipped at ``contrast_threshold_min``) away from the
level of its last event; several crossings in one step give several events, their timestamps
interpolated linearly. Timestamps are quantised to ``time_resolution_s`` (1 us, like a DAVIS).
An event closer than ``refractory_s`` to the previous event kept at the same pixel is dropped (its
threshold crossing still moves the pixel's reference level, as a DAVIS pixel resets during its
refractory period and loses the change). Background-activity noise events arrive as a Poisson
process at ``noise_rate_hz`` per pixel with random polarity; they pass through the same refractory
filter and do not move the reference level.

All per-sample work is vectorised over pixels; the only Python loops are over time samples and
over the (few) crossings a pixel makes in one step.
"""

from __future__ import annotations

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
    """Parameters of :func:`simulate_events`. Thresholds are in log-intensity units, times in s."""

    # thresholds and refractory period chosen so that the suite's event rates are of the order of
    # the dataset's (shapes_rotation: about 0.4 M events/s on average; ours at hand-held speeds
    # about 0.45); a DAVIS pixel's bandwidth also caps how many events one fast edge makes
    contrast_threshold_pos: float = 0.6
    contrast_threshold_neg: float = 0.6
    contrast_threshold_sigma: float = 0.06
    contrast_threshold_min: float = 0.05
    refractory_s: float = 3e-3
    noise_rate_hz: float = 0.1
    log_eps: float = 1e-3
    max_step_fraction: float = 1.0
    min_dt_s: float = 1e-5
    max_dt_s: float = 1e-3
    time_resolution_s: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("contrast_threshold_pos", "contrast_threshold_neg", "contrast_threshold_min",
                     "log_eps", "max_step_fraction", "min_dt_s", "max_dt_s", "time_resolution_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("contrast_threshold_sigma", "refractory_s", "noise_rate_hz"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.min_dt_s > self.max_dt_s:
            raise ValueError(f"min_dt_s {self.min_dt_s} exceeds max_dt_s {self.max_dt_s}")


def sample_contrast_thresholds(shape: tuple[int, int], config: EventSimulatorConfig,
                               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel positive and negative thresholds, each float32 ``shape`` = (height, width):
    N(C, sigma) clipped below at ``contrast_threshold_min``."""
    c_pos = rng.normal(config.contrast_threshold_pos, config.contrast_threshold_sigma, shape)
    c_neg = rng.normal(config.contrast_threshold_neg, config.contrast_threshold_sigma, shape)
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


def _noise_events(num_pixels: int, t_start_s: float, t_end_s: float, config: EventSimulatorConfig,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Background activity in (t_start, t_end]: (time in resolution ticks int64, pixel int64,
    polarity int8), sorted by time."""
    expected = config.noise_rate_hz * num_pixels * (t_end_s - t_start_s)
    n = int(rng.poisson(expected)) if expected > 0 else 0
    t = np.sort(rng.uniform(t_start_s, t_end_s, n))
    ticks = np.rint(t / config.time_resolution_s).astype(np.int64)
    start_tick = int(np.rint(t_start_s / config.time_resolution_s))
    ticks = np.maximum(ticks, start_tick + 1)
    pixel = rng.integers(0, num_pixels, n).astype(np.int64)
    polarity = np.where(rng.random(n) < 0.5, 1, -1).astype(np.int8)
    return ticks, pixel, polarity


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
    at ``t`` s) over (t_start_s, t_end_s].

    ``c_pos`` / ``c_neg``: per-pixel thresholds (height, width), e.g. from
    :func:`sample_contrast_thresholds`; ``rng`` draws the noise events. Returns the events sorted
    by time (stable), x the column, y the row, timestamps in s quantised to
    ``config.time_resolution_s``. ``progress`` shows a tqdm bar on stderr (simulated seconds).
    """
    if not t_end_s > t_start_s:
        raise ValueError(f"t_end_s {t_end_s} must exceed t_start_s {t_start_s}")
    height, width = c_pos.shape
    num_pixels = height * width
    c_pos = np.ascontiguousarray(c_pos, dtype=np.float32)
    c_neg = np.ascontiguousarray(c_neg, dtype=np.float32)
    minus_c_neg = -c_neg
    flat_c_pos, flat_c_neg = c_pos.ravel(), c_neg.ravel()
    res = config.time_resolution_s
    refractory_ticks = int(round(config.refractory_s / res))
    noise_ticks, noise_pixel, noise_pol = _noise_events(num_pixels, t_start_s, t_end_s, config, rng)
    noise_next = 0

    step_limit = config.max_step_fraction * min(config.contrast_threshold_pos, config.contrast_threshold_neg)
    last_tick = np.full(num_pixels, np.iinfo(np.int64).min // 2, dtype=np.int64)
    t_prev = float(t_start_s)
    log_prev = np.ascontiguousarray(render_log(t_prev), dtype=np.float32)
    if log_prev.shape != (height, width):
        raise ValueError(f"renderer gave an image of {log_prev.shape}, thresholds are {(height, width)}")
    reference = log_prev.copy()  # (height, width); flat_reference is a view of it
    flat_reference = reference.ravel()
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
        log_new = np.ascontiguousarray(render_log(t_new), dtype=np.float32)
        if not cv2.checkRange(log_new):
            raise ValueError(f"the renderer gave a non-finite log intensity at t = {t_new:.9f} s")
        num_samples += 1
        active = _active_pixels(log_new, reference, c_pos, minus_c_neg, width)
        pixel, polarity, fraction, active, new_reference = threshold_crossings(
            log_prev.ravel(), log_new.ravel(), flat_reference, flat_c_pos, flat_c_neg, active)
        flat_reference[active] = new_reference
        ticks = np.rint((t_prev + fraction * (t_new - t_prev)) / res).astype(np.int64)
        tick_new = int(np.rint(t_new / res))
        noise_stop = int(np.searchsorted(noise_ticks, tick_new, side="right"))
        unique = pixel.size == active.size
        if noise_stop > noise_next:
            ticks = np.concatenate([ticks, noise_ticks[noise_next:noise_stop]])
            pixel = np.concatenate([pixel, noise_pixel[noise_next:noise_stop]])
            polarity = np.concatenate([polarity, noise_pol[noise_next:noise_stop]])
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
        # adaptive step: the largest per-pixel rate of change over this step predicts the next
        rate = cv2.norm(log_new, log_prev, cv2.NORM_INF) / (t_new - t_prev)
        dt = config.max_dt_s if rate <= 0 else min(max(step_limit / rate, config.min_dt_s), config.max_dt_s)
        pending += t_new - t_prev
        if pending > 0.01 and bar is not None:
            bar.update(pending)
            pending = 0.0
        t_prev, log_prev = t_new, log_new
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
