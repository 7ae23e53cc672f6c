"""Windows of events: ``(start, stop)`` index pairs into an event stream, found by searchsorted.

A window never copies events; it is a slice ``start:stop`` of the event columns. Three ways to cut
a stream (see DESIGN.md, "Conventions"):

- :func:`windows_between_stamps` — the paper's: events with t_k < t <= t_{k+1} form window k,
  labelled with the pose at t_{k+1}; a window exists only where t_k >= the first event's time and
  t_{k+1} <= the last event's time.
- :func:`windows_fixed_duration` — (t0 + k d, t0 + (k+1) d] from the first event t0.
- :func:`windows_fixed_count` — consecutive runs of ``count`` events.

:func:`select_fraction` keeps the last floor(f n) events of each window (the paper's robustness
study).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Windows:
    """K windows over an event stream.

    ``start``, ``stop`` (K,) int64: event index range ``start:stop``; ``t_start``, ``t_end`` (K,)
    float64 s: the window's time span (t_start, t_end]; ``label_index`` (K,) int64: index of the
    ground-truth pose labelling the window (the one at t_end), or -1 where there is none.
    """

    start: np.ndarray
    stop: np.ndarray
    t_start: np.ndarray
    t_end: np.ndarray
    label_index: np.ndarray

    def __len__(self) -> int:
        return len(self.start)

    @property
    def num_events(self) -> np.ndarray:
        """(K,) int64 events per window."""
        return self.stop - self.start

    def take(self, index) -> "Windows":
        """The windows at ``index`` (an int array, a slice or a boolean mask)."""
        return Windows(self.start[index], self.stop[index], self.t_start[index], self.t_end[index],
                       self.label_index[index])


def windows_between_stamps(event_t: np.ndarray, stamp_t: np.ndarray, *, max_gap_s: float | None = None) -> Windows:
    """The paper's windows: events between consecutive ground-truth stamps.

    ``event_t`` (N,) float64 s, non-decreasing; ``stamp_t`` (M,) float64 s, increasing.
    Window k holds events with stamp_t[k] < t <= stamp_t[k+1] and is labelled ``k + 1``. Only
    windows inside [event_t[0], event_t[-1]] exist; empty ones are kept. With ``max_gap_s``,
    windows whose stamps are more than that apart (a dropped mocap sample) are dropped.

    >>> w = windows_between_stamps(np.array([0.0, 0.1, 0.2, 0.2, 0.35]), np.array([0.0, 0.1, 0.2, 0.3, 0.4]))
    >>> w.start.tolist(), w.stop.tolist(), w.label_index.tolist()
    ([1, 2, 4], [2, 4, 4], [1, 2, 3])
    """
    event_t = np.asarray(event_t)
    stamp_t = np.asarray(stamp_t, dtype=np.float64)
    if len(event_t) == 0 or len(stamp_t) < 2:
        return _empty_windows()
    lo, hi = stamp_t[:-1], stamp_t[1:]
    keep = (lo >= event_t[0]) & (hi <= event_t[-1])
    if max_gap_s is not None:
        keep &= (hi - lo) <= max_gap_s
    k = np.flatnonzero(keep)
    start = np.searchsorted(event_t, lo[k], side="right").astype(np.int64)
    stop = np.searchsorted(event_t, hi[k], side="right").astype(np.int64)
    return Windows(start, stop, lo[k].copy(), hi[k].copy(), (k + 1).astype(np.int64))


def windows_fixed_duration(event_t: np.ndarray, duration_s: float, *, stamp_t: np.ndarray | None = None) -> Windows:
    """Windows (t0 + k d, t0 + (k+1) d] for k = 0, 1, ... while the end is <= the last event.

    ``label_index`` is -1: the label is the ground truth interpolated at ``t_end`` (see
    :func:`eventpose.geometry.interpolate_poses`); ``stamp_t`` is accepted for symmetry and unused.
    """
    del stamp_t
    if duration_s <= 0:
        raise ValueError(f"window duration must be positive ({duration_s})")
    event_t = np.asarray(event_t)
    if len(event_t) == 0:
        return _empty_windows()
    t0 = float(event_t[0])
    num = int(np.floor((float(event_t[-1]) - t0) / duration_s + 1e-9))
    edges = t0 + duration_s * np.arange(num + 1, dtype=np.float64)
    idx = np.searchsorted(event_t, edges, side="right").astype(np.int64)
    return Windows(idx[:-1], idx[1:], edges[:-1], edges[1:], np.full(num, -1, dtype=np.int64))


def windows_fixed_count(event_t: np.ndarray, count: int) -> Windows:
    """Consecutive windows of exactly ``count`` events; a short tail is dropped.

    t_start is the time of the event before the window (the first event's own time for the first
    window), t_end the time of its last event; ``label_index`` is -1.
    """
    if count <= 0:
        raise ValueError(f"events per window must be positive ({count})")
    event_t = np.asarray(event_t)
    num = len(event_t) // count
    start = np.arange(num, dtype=np.int64) * count
    stop = start + count
    t_end = event_t[stop - 1].astype(np.float64) if num else np.zeros(0)
    t_start = event_t[np.maximum(start - 1, 0)].astype(np.float64) if num else np.zeros(0)
    return Windows(start, stop, t_start, t_end, np.full(num, -1, dtype=np.int64))


def select_fraction(windows: Windows, fraction: float) -> Windows:
    """Keep the last floor(fraction * n) of each window's n events (those nearest t_end).

    >>> w = Windows(np.array([0, 10]), np.array([10, 13]), np.zeros(2), np.ones(2), np.array([1, 2]))
    >>> select_fraction(w, 0.25).start.tolist()
    [8, 13]
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must lie in [0, 1] ({fraction})")
    if fraction == 1.0:
        return windows
    n = windows.stop - windows.start
    # floor with a small tolerance so that e.g. 0.3 * 10 keeps 3, not 2
    keep = np.floor(fraction * n + 1e-9).astype(np.int64)
    return Windows(windows.stop - keep, windows.stop.copy(), windows.t_start, windows.t_end, windows.label_index)


def window_labels(windows: Windows, poses) -> "object":
    """The ground-truth pose of each window as a PoseArray: the stamp pose for between-stamp
    windows, otherwise the pose interpolated at ``t_end`` (linear position, slerp rotation)."""
    from eventpose.geometry import interpolate_poses

    if len(windows) and np.all(windows.label_index >= 0):
        return poses.take(windows.label_index)
    return interpolate_poses(poses, windows.t_end)


def _empty_windows() -> Windows:
    z = np.zeros(0, dtype=np.int64)
    return Windows(z, z.copy(), np.zeros(0), np.zeros(0), z.copy())
