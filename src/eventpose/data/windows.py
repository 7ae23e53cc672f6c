"""Windows of events: ``(start, stop)`` index pairs into an event stream, found by searchsorted.

A window never copies events; it is a slice ``start:stop`` of the event columns. Three ways to cut
a stream (see DESIGN.md, "Conventions"):

- :func:`windows_between_stamps` — the paper's: events with t_k < t <= t_{k+1} form window k,
  labelled with the pose at t_{k+1}; a window exists only where t_k >= the first event's time and
  t_{k+1} <= the last event's time.
- :func:`windows_fixed_duration` — (t0 + k d, t0 + (k+1) d] from the first event t0.
- :func:`windows_fixed_count` — consecutive runs of ``count`` events.
- :func:`windows_ending_at` — one window per given end time: the events of the ``duration_s``
  before it, or the last ``count`` events at or before it (fewer where the stream holds fewer:
  the window takes what there is, see below).

:func:`sequence_windows` is the rule a run's config chooses applied to a
:class:`~eventpose.types.Sequence` (what train, evaluate and ``inspect`` cut): ``window="time"``
the paper's between-stamp windows, ``window="count"`` the last ``window_events`` events at or
before each of those windows' stamps (same stamps, same labels, same number of windows, so a
split indexes either). A count window near the start of a stream, where fewer than N events came
before its stamp, holds all of them (padding by taking what there is, never events after the
stamp): its ``num_events`` says how many; the streaming relocalizer instead emits no pose until N
events have arrived. :func:`num_fixed_duration_windows` and
:func:`fixed_duration_range` are the fixed-duration rule in the pieces the streaming relocalizer
reuses, window by window. :func:`groundtruth_gaps` and :func:`max_gap_s` find the holes in the
ground truth that ``max_gap_s`` drops windows across. :func:`select_fraction` keeps the last
floor(f n) events of each window (the paper's robustness study).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from eventpose.errors import InputError
from eventpose.geometry import interpolate_poses

if TYPE_CHECKING:
    from eventpose.types import PoseArray, Sequence

#: how close (in windows) the last event may fall short of a fixed-duration window's end and the
#: window still exist: float noise in t0 + k d, not a missing event
FIXED_DURATION_TOLERANCE = 1e-9
#: how a run's windows are cut (``data.window``): "time" the paper's between-stamp windows, "count"
#: the last ``data.window_events`` events before each stamp
WINDOW_KINDS = ("time", "count")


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
        raise InputError("window duration must be positive", value=duration_s)
    event_t = np.asarray(event_t)
    if len(event_t) == 0:
        return _empty_windows()
    t0 = float(event_t[0])
    return fixed_duration_range(event_t, t0, duration_s, 0, num_fixed_duration_windows(t0, float(event_t[-1]), duration_s))


def num_fixed_duration_windows(t_first: float, t_last: float, duration_s: float) -> int:
    """How many fixed-duration windows (t_first + k d, t_first + (k+1) d] end at or before
    ``t_last`` (s), up to :data:`FIXED_DURATION_TOLERANCE` of a window.

    >>> num_fixed_duration_windows(1.0, 1.3, 0.1), num_fixed_duration_windows(1.0, 1.29, 0.1)
    (3, 2)
    """
    return int(np.floor((t_last - t_first) / duration_s + FIXED_DURATION_TOLERANCE))


def fixed_duration_range(event_t: np.ndarray, t_first: float, duration_s: float, first: int, stop: int) -> Windows:
    """Fixed-duration windows ``first .. stop - 1`` from ``t_first`` (s) as index ranges into
    ``event_t`` (N,) float64 s, non-decreasing: any run of the stream that holds those windows'
    events. The edges t_first + k d are computed the same way whatever ``first`` is, so windows
    cut piece by piece are bit for bit those cut at once.

    >>> w = fixed_duration_range(np.array([0.05, 0.15, 0.25]), 0.0, 0.1, 1, 3)
    >>> w.start.tolist(), w.stop.tolist(), w.t_end.tolist()
    ([1, 2], [2, 3], [0.2, 0.30000000000000004])
    """
    edges = t_first + duration_s * np.arange(first, max(stop, first) + 1, dtype=np.float64)
    index = np.searchsorted(event_t, edges, side="right").astype(np.int64)
    return Windows(index[:-1], index[1:], edges[:-1], edges[1:], np.full(len(edges) - 1, -1, dtype=np.int64))


def windows_fixed_count(event_t: np.ndarray, count: int) -> Windows:
    """Consecutive windows of exactly ``count`` events; a short tail is dropped.

    t_start is the time of the event before the window (the first event's own time for the first
    window), t_end the time of its last event; ``label_index`` is -1.
    """
    if count <= 0:
        raise InputError("events per window must be positive", value=count)
    event_t = np.asarray(event_t)
    num = len(event_t) // count
    start = np.arange(num, dtype=np.int64) * count
    stop = start + count
    t_end = event_t[stop - 1].astype(np.float64) if num else np.zeros(0)
    t_start = event_t[np.maximum(start - 1, 0)].astype(np.float64) if num else np.zeros(0)
    return Windows(start, stop, t_start, t_end, np.full(num, -1, dtype=np.int64))


def windows_ending_at(event_t: np.ndarray, t_end: np.ndarray, *, duration_s: float | None = None,
                      count: int | None = None, label_index: np.ndarray | None = None) -> Windows:
    """One window per end time: ``t_end`` (K,) float64 s into ``event_t`` (N,) float64 s, non-decreasing.

    With ``duration_s`` (s): the events with t_end - duration_s < t <= t_end (t_start =
    t_end - duration_s). With ``count``: the last ``count`` events with t <= t_end; where fewer
    than ``count`` lie at or before t_end, all of them (the window is short: ``num_events`` <
    count; nothing after t_end is ever taken). A count window's t_start is the time of the event
    just before it (the first event's own time when it starts at the stream's first event; t_end
    for an empty window), as :func:`windows_fixed_count`'s. Exactly one of the two; ``label_index``
    (K,) int64 (default -1: interpolated labels, :func:`window_labels`).

    >>> w = windows_ending_at(np.array([0.1, 0.2, 0.3, 0.4, 0.5]), np.array([0.25, 0.45]), count=3)
    >>> w.start.tolist(), w.stop.tolist(), w.t_start.tolist()
    ([0, 1], [2, 4], [0.1, 0.1])
    """
    if (duration_s is None) == (count is None):
        raise ValueError("give a window duration or a number of events per window, not both")
    event_t = np.asarray(event_t)
    t_end = np.asarray(t_end, dtype=np.float64).reshape(-1)
    labels = np.full(len(t_end), -1, dtype=np.int64) if label_index is None else np.asarray(label_index, dtype=np.int64)
    stop = np.searchsorted(event_t, t_end, side="right").astype(np.int64)
    if duration_s is not None:
        if not duration_s > 0:
            raise InputError("window duration must be positive", value=duration_s)
        t_start = t_end - float(duration_s)
        start = np.minimum(np.searchsorted(event_t, t_start, side="right").astype(np.int64), stop)
        return Windows(start, stop, t_start, t_end.copy(), labels.copy())
    if int(count) != count or count <= 0:
        raise InputError("events per window must be a positive integer", value=count)
    start = np.maximum(stop - int(count), 0)
    if len(event_t):
        before = event_t[np.maximum(start - 1, 0)].astype(np.float64)
        t_start = np.where(stop > 0, before, t_end)
    else:
        t_start = t_end.copy()
    return Windows(start, stop, t_start, t_end.copy(), labels.copy())


def select_fraction(windows: Windows, fraction: float) -> Windows:
    """Keep the last floor(fraction * n) of each window's n events (those nearest t_end).

    >>> w = Windows(np.array([0, 10]), np.array([10, 13]), np.zeros(2), np.ones(2), np.array([1, 2]))
    >>> select_fraction(w, 0.25).start.tolist()
    [8, 13]
    """
    if not 0.0 <= fraction <= 1.0:
        raise InputError("fraction must lie in [0, 1]", value=fraction)
    if fraction == 1.0:
        return windows
    n = windows.stop - windows.start
    # floor with a small tolerance so that e.g. 0.3 * 10 keeps 3, not 2
    keep = np.floor(fraction * n + 1e-9).astype(np.int64)
    return Windows(windows.stop - keep, windows.stop.copy(), windows.t_start, windows.t_end, windows.label_index)


def sequence_windows(seq: Sequence, *, max_gap_s: float | None = None, window: str = "time",
                     window_events: int | None = None) -> Windows:
    """The windows of ``seq`` a run cuts (``data.window``, ``data.window_events``): "time", the
    paper's (:func:`windows_between_stamps` of its events and ground-truth stamps; ``max_gap_s``
    as there); "count", the last ``window_events`` events at or before each of those windows'
    stamps (:func:`windows_ending_at`; same stamps and labels, short windows at the stream's start
    take what there is). InputError when it has no ground truth, for another ``window`` or a
    count window without a positive ``window_events``.

    >>> from eventpose.types import EventArray, PoseArray, Sequence
    >>> ev = EventArray.from_columns(np.arange(1, 11) / 100, np.zeros(10), np.zeros(10), np.ones(10))
    >>> gt = PoseArray.from_array(np.array([0.01, 0.05, 0.1]), np.tile([0, 0, 0, 0, 0, 0, 1.0], (3, 1)))
    >>> seq = Sequence("s", ev, gt, None, 4, 4)
    >>> sequence_windows(seq).num_events.tolist(), sequence_windows(seq, window="count", window_events=6).num_events.tolist()
    ([4, 5], [5, 6])
    """
    if seq.poses is None:
        raise InputError("no ground truth to cut windows between stamps", path=seq.path or seq.name)
    if window not in WINDOW_KINDS:
        raise InputError(f"data.window must be one of {', '.join(WINDOW_KINDS)}", value=window)
    stamps = windows_between_stamps(seq.events.t, seq.poses.t, max_gap_s=max_gap_s)
    if window == "time":
        return stamps
    if window_events is None or int(window_events) != window_events or window_events < 1:
        raise InputError('count windows (data.window = "count") need data.window_events, a positive integer',
                         value=window_events)
    return windows_ending_at(seq.events.t, stamps.t_end, count=int(window_events), label_index=stamps.label_index)


def window_labels(windows: Windows, poses) -> "object":
    """The ground-truth pose of each window as a PoseArray: the stamp pose for between-stamp
    windows, otherwise the pose interpolated at ``t_end`` (linear position, slerp rotation)."""

    if len(windows) and np.all(windows.label_index >= 0):
        return poses.take(windows.label_index)
    return interpolate_poses(poses, windows.t_end)


class Gap(NamedTuple):
    """An interval between consecutive ground-truth stamps: ``start_s`` < ``end_s``, in seconds."""

    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def groundtruth_gaps(t: np.ndarray | PoseArray, *, factor: float = 2.0) -> list[Gap]:
    """The intervals between consecutive ground-truth stamps ``t`` (M,) s (or a PoseArray's) that
    last more than ``factor`` times the median interval, in time order.

    >>> groundtruth_gaps(np.array([0.0, 0.005, 0.010, 0.050, 0.055]))
    [Gap(start_s=0.01, end_s=0.05)]
    """
    t = np.asarray(getattr(t, "t", t), dtype=np.float64)
    if len(t) < 2:
        return []
    dt = np.diff(t)
    limit = factor * float(np.median(dt))
    return [Gap(float(t[i]), float(t[i + 1])) for i in np.flatnonzero(dt > limit)]


def max_gap_s(t: np.ndarray | PoseArray) -> float:
    """The longest interval in seconds between consecutive stamps ``t`` (M,) (0.0 for M < 2)."""
    t = np.asarray(getattr(t, "t", t), dtype=np.float64)
    return float(np.diff(t).max()) if len(t) >= 2 else 0.0


def _empty_windows() -> Windows:
    z = np.zeros(0, dtype=np.int64)
    return Windows(z, z.copy(), np.zeros(0), np.zeros(0), z.copy())


def shared_events(event_t: np.ndarray, windows: Windows, reference: np.ndarray, queries: np.ndarray, *,
                  reach: float = 0.0) -> np.ndarray:
    """(len(queries),) float: the share of each query window's events that also lie in some
    ``reference`` window (indices into ``windows``), each reference window reaching back
    ``reach`` times its span further (an augmentation's ``duration_jitter``: the longest window
    training may read). A test window that shares events with training windows is partly an
    input the model trained on: 0 for the paper's between-stamp windows on any split, often
    most of the window for long count windows on the random split, whose test windows lie
    between training windows in time. An empty query window shares nothing (0).

    >>> w = Windows(np.array([0, 4, 8]), np.array([4, 8, 12]), np.array([0.0, 0.4, 0.8]),
    ...             np.array([0.4, 0.8, 1.2]), np.array([0, 1, 2]))
    >>> t = np.arange(12) / 10 + 0.05
    >>> shared_events(t, w, np.array([1]), np.array([0, 2])).tolist()
    [0.0, 0.0]
    >>> shared_events(t, w, np.array([1]), np.array([0, 2]), reach=0.5).tolist()
    [0.5, 0.0]
    """
    event_t = np.asarray(event_t)
    reference, queries = np.asarray(reference, dtype=np.int64), np.asarray(queries, dtype=np.int64)
    if not len(queries):
        return np.zeros(0)
    start = windows.start[reference]
    if reach > 0 and len(reference):
        back = windows.t_start[reference] - reach * (windows.t_end[reference] - windows.t_start[reference])
        start = np.minimum(start, np.searchsorted(event_t, back, side="right"))
    covered = np.zeros(len(event_t) + 1, dtype=np.int32)
    np.add.at(covered, start, 1)
    np.add.at(covered, windows.stop[reference], -1)
    inside = np.concatenate([[0], np.cumsum(np.cumsum(covered, dtype=np.int32)[:-1] > 0, dtype=np.int64)])
    q_start, q_stop = windows.start[queries], windows.stop[queries]
    counts = q_stop - q_start
    return np.where(counts > 0, (inside[q_stop] - inside[q_start]) / np.maximum(counts, 1), 0.0)
