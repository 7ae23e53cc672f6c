"""Sensor figures of an event stream: how an event camera's pixels fire, as opposed to how the
camera moves (:mod:`eventpose.evaluation.motion`).

They let a user hold any stream (real, simulated, their own) against a genuine recording's at
the level of the sensor: a simulator that matches the event rate but fires in longer polarity
runs, at shorter same-pixel intervals or with fewer isolated (noise) events makes images that
look different to a network. ``eventpose inspect`` prints them; :func:`sensor_figures` computes
them from an :class:`~eventpose.types.EventArray` (numpy only, vectorised).

Definitions (times in the stream's seconds; a *pixel* is one (x, y); the events need not be
sorted in time, any order gives the same figures):

- ``num_events``: N; ``duration_s``: last minus first event time; ``event_rate_m_per_s``:
  N / duration / 1e6 (None when the duration is 0).
- ``on_share``: the share of events with polarity +1.
- ``interval_p5_ms`` / ``interval_median_ms``: over every pair of consecutive events at the same
  pixel (any polarities), the time between them in ms: its 5th percentile and its median
  (numpy's linear interpolation). N events at P distinct pixels give N - P intervals; None when
  there are none (no pixel fired twice).
- ``polarity_run``: each pixel's events in time order split into runs of equal polarity
  (+,+,-,+ is three runs: 2, 1, 1); the mean length of all runs of all pixels, which is N over the
  number of runs. 1.0: every event flips its pixel's polarity; large: pixels fire in bursts of
  one sign.
- ``isolated_share``: the share of events that have no *other* event within +-``isolation_s``
  (2 ms, both ends included) at any of the 9 pixels of their 3x3 neighbourhood, their own pixel
  included (a second event at the same pixel is a neighbour; the event itself is not). At the
  sensor's border the neighbourhood is the pixels that exist. Background-activity noise is
  isolated; an edge crossing the sensor is not.
- ``hot_pixel_share``: the share of events fired by the busiest ``hot_fraction`` (0.1 %) of the
  sensor's width x height pixels (at least one pixel). A uniform stream over a DAVIS240's 43,200
  pixels gives about 0.001; a few hot pixels push it up.

An empty stream gives ``num_events`` 0, ``duration_s`` 0.0 and None for every other figure; a
stream of one event has no interval (None), one run (``polarity_run`` 1.0), is isolated
(``isolated_share`` 1.0) and has no rate (None).

The work is two sorts and nine ``searchsorted`` passes: the events are ordered by one int64 key,
pixel x stride + time in integer ticks (1 ns, coarser only where a long stream on a large sensor
would overflow int64), so each pixel's events are one contiguous, time-sorted block; a
neighbour pixel's block is found by shifting the key by whole pixels. About 0.5 s for 1 M events
on one core.

>>> import numpy as np
>>> from eventpose.types import EventArray
>>> ev = EventArray.from_columns([0.000, 0.001, 0.003, 0.007], [5] * 4, [5] * 4, [1, 1, -1, 1])
>>> f = sensor_figures(ev, 10, 10)
>>> f["on_share"], f["interval_median_ms"], f["polarity_run"], f["isolated_share"]
(0.75, 2.0, 1.3333333333333333, 0.25)
"""

from __future__ import annotations

import math

import numpy as np

from eventpose.errors import InputError
from eventpose.types import EventArray

__all__ = ["FIGURES", "MAX_SAMPLE_EVENTS", "format_figures", "middle_sample", "sensor_figures"]

#: the figures' keys, in the order `eventpose inspect` prints them
FIGURES = ("num_events", "duration_s", "event_rate_m_per_s", "on_share", "interval_p5_ms", "interval_median_ms",
           "polarity_run", "isolated_share", "hot_pixel_share")

#: the most events :func:`middle_sample` keeps (``eventpose inspect``'s bound on a long stream)
MAX_SAMPLE_EVENTS = 1_000_000

#: the finest time tick of the isolation test's integer key, s
_TICK_S = 1e-9
#: the largest key the int64 sort key may reach
_KEY_MAX = 2**62


def sensor_figures(events: EventArray, width: int, height: int, *, isolation_s: float = 2e-3,
                   hot_fraction: float = 1e-3) -> dict:
    """The sensor figures of ``events`` on a ``width`` x ``height`` sensor (see the module's
    docstring for each definition): a dict with the keys of :data:`FIGURES`, Python floats and
    ints (or None). ``events``: an EventArray (t (N,) float64 s, x, y (N,) uint16, p (N,) int8
    +-1), in any order. ``isolation_s``: the half-width of the isolation test's time window, s.
    ``hot_fraction``: the share of the sensor's pixels whose events ``hot_pixel_share`` counts.

    InputError for an event outside the sensor (its x or y named) or a non-positive size,
    ``isolation_s`` or ``hot_fraction`` outside (0, 1]."""
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise InputError("the sensor size must be positive", value=(width, height))
    if not isolation_s > 0:
        raise InputError("isolation_s must be positive", value=isolation_s)
    if not 0 < hot_fraction <= 1:
        raise InputError("hot_fraction must be in (0, 1]", value=hot_fraction)
    n = len(events)
    figures = dict.fromkeys(FIGURES)
    figures["num_events"] = n
    figures["duration_s"] = 0.0
    if n == 0:
        return figures
    x = events.x.astype(np.int64)
    y = events.y.astype(np.int64)
    for name, column, size in (("x", x, width), ("y", y, height)):
        if column.max() >= size:
            raise InputError(f"an event lies outside the {width} x {height} sensor",
                             value=f"{name} = {int(column.max())}")
    t = events.t
    t0 = float(t.min())
    duration = float(t.max()) - t0
    figures["duration_s"] = duration
    figures["event_rate_m_per_s"] = n / duration / 1e6 if duration > 0 else None
    figures["on_share"] = float(np.count_nonzero(events.p > 0)) / n

    # one key orders the events by pixel, then time; a pixel's block spans less than `stride`
    num_pixels = width * height
    tick = _TICK_S
    while True:
        radius = max(1, int(round(isolation_s / tick)))
        span = int(math.ceil(duration / tick)) + 1
        stride = span + radius + 1
        if (num_pixels + 1) * stride < _KEY_MAX:
            break
        tick *= 10.0
    pixel = y * width + x
    ticks = np.rint((t - t0) / tick).astype(np.int64)
    order = np.argsort(pixel * stride + ticks, kind="stable")
    pixel = pixel[order]
    ticks = ticks[order]
    key = pixel * stride + ticks
    same = pixel[1:] == pixel[:-1]

    intervals_ms = np.diff(t[order])[same] * 1e3
    if len(intervals_ms):
        p5, median = np.percentile(intervals_ms, [5, 50])
        figures["interval_p5_ms"], figures["interval_median_ms"] = float(p5), float(median)

    p = events.p[order]
    num_runs = 1 + int(np.count_nonzero(~same | (p[1:] != p[:-1])))
    figures["polarity_run"] = n / num_runs

    # the same pixel: the previous or next event of its block within the radius
    close = same & (ticks[1:] - ticks[:-1] <= radius)
    has_neighbour = np.zeros(n, dtype=bool)
    has_neighbour[1:] |= close
    has_neighbour[:-1] |= close
    xs, ys = x[order], y[order]
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx == 0 and dy == 0:
                continue
            valid = (xs + dx >= 0) & (xs + dx < width) & (ys + dy >= 0) & (ys + dy < height) & ~has_neighbour
            query = key[valid] + (dy * width + dx) * stride
            first = np.searchsorted(key, query - radius, side="left")
            found = first < n
            found[found] = key[first[found]] <= query[found] + radius
            has_neighbour[np.flatnonzero(valid)[found]] = True
    figures["isolated_share"] = float(np.count_nonzero(~has_neighbour)) / n

    counts = np.bincount(pixel, minlength=num_pixels)
    num_hot = max(1, int(math.ceil(hot_fraction * num_pixels)))
    figures["hot_pixel_share"] = float(np.partition(counts, num_pixels - num_hot)[num_pixels - num_hot:].sum()) / n
    return figures


def middle_sample(num_events: int, max_events: int = MAX_SAMPLE_EVENTS) -> tuple[int, int]:
    """The ``(start, stop)`` indices of the middle ``max_events`` of ``num_events`` (all of them
    when there are no more): the bounded stretch whose figures stand for a long stream (its
    middle, past a recording's start-up, where a camera is often still).

    >>> middle_sample(10, 4), middle_sample(3, 4)
    ((3, 7), (0, 3))
    """
    if max_events < 1:
        raise InputError("the sample must hold at least one event", value=max_events)
    if num_events <= max_events:
        return 0, int(num_events)
    start = (num_events - max_events) // 2
    return int(start), int(start + max_events)


def format_figures(figures: dict) -> list[tuple[str, str]]:
    """``(label, text)`` lines of :func:`sensor_figures` for a terminal ("-" for None)."""
    def num(v, digits: int, scale: float = 1.0) -> str:
        return "-" if v is None else f"{scale * v:.{digits}f}"

    return [
        ("events, duration (s), rate (M events/s)",
         f"{figures['num_events']:,}, {num(figures['duration_s'], 3)}, {num(figures['event_rate_m_per_s'], 3)}"),
        ("ON share", num(figures["on_share"], 3)),
        ("same-pixel interval p5/median (ms)",
         f"{num(figures['interval_p5_ms'], 3)}/{num(figures['interval_median_ms'], 2)}"),
        ("mean polarity run (events)", num(figures["polarity_run"], 2)),
        ("isolated events (none in 3x3, +-2 ms)", "-" if figures["isolated_share"] is None
         else f"{num(figures['isolated_share'], 1, 100)} %"),
        ("events of the busiest 0.1 % of pixels", "-" if figures["hot_pixel_share"] is None
         else f"{num(figures['hot_pixel_share'], 1, 100)} %"),
    ]
