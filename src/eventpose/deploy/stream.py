"""The streaming relocalizer: poses from an event stream, window by window, as the windows close.

A :class:`Relocalizer` takes events in chunks of any size (``push``) and returns the pose of every
window that the chunk closed; ``flush`` at the end of the stream closes the rest. Windows follow
DESIGN.md's fixed-duration rule, (t0 + k d, t0 + (k+1) d] from the first event's time t0 (a
window exists while its end is <= the last event's time), or consecutive runs of a fixed number
of events. A model trained on count windows (``data.window = "count"``: its predictor's
``window_events`` N) is given, at each of those fixed-duration ends, the last N events at or
before it (its training windows' rule, :func:`~eventpose.data.windows.windows_ending_at`); an end
before which fewer than N events have arrived gets no pose at all (the start of a stream: no
padded window, no guess), so its first pose is at the first end with N events behind it. Poses
are identical however the stream is chunked and identical to the batch path
(:func:`~eventpose.data.windows.windows_fixed_duration` + :func:`~eventpose.data.representations.represent`
over the whole array; for count windows, :func:`~eventpose.data.windows.windows_ending_at` at those
ends, the windows with N events). Memory is bounded: events of closed windows are dropped, and the windows
a pause in the stream owes (up to ``max_gap_s / window_s`` empty ones) are cut, represented and
predicted a batch at a time by ``iter_push``, so the memory a gap takes does not depend on its
length (``push`` returns them together: one PoseArray of them all).

Poses come from a *predictor* (:class:`eventpose.deploy.predictors.Predictor`: ``representation``,
``representation_options``, ``sensor_shape`` (H, W), ``window_s`` and ``predict(images)``):
:class:`~eventpose.deploy.predictors.TorchPredictor` runs a checkpoint,
:class:`~eventpose.deploy.predictors.OnnxPredictor` an exported ONNX file, and
:func:`~eventpose.deploy.predictors.load_predictor` picks one by the path. For example::

    predictor = load_predictor("runs/shapes/checkpoints/best.pt")
    relocalizer = Relocalizer(predictor)            # windows of predictor.window_s
    for events, _ in iter_events("events.txt"):     # or any source of EventArray chunks
        poses = relocalizer.push(events)            # a PoseArray, stamped at the window ends
    poses = relocalizer.flush()
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np

from eventpose.atomic import atomic_path, check_output
from eventpose.data.representations import draw_options, represent
from eventpose.data.windows import (
    Windows,
    fixed_duration_range,
    num_fixed_duration_windows,
)
from eventpose.deploy.predictors import Predictor, load_predictor
from eventpose.errors import InputError
from eventpose.geometry import mean_poses
from eventpose.io.ecd import format_pose_lines
from eventpose.io.sources import iter_event_chunks
from eventpose.types import EventArray, PoseArray, shape_to_size, size_to_shape

__all__ = ["DEFAULT_BATCH_SIZE", "DEFAULT_MAX_GAP_S", "Relocalizer", "StreamReport", "relocalize_chunks",
           "relocalize_stream"]

#: windows predicted at once
DEFAULT_BATCH_SIZE = 16
#: the largest jump between consecutive event times a stream may make (s): past it the times are
#: an input error (an absurd stamp, microseconds in a stream of seconds), not a pause that owes
#: millions of empty windows; a pause of up to this long owes max_gap_s / window_s of them
DEFAULT_MAX_GAP_S = 60.0
#: a time whose float64 resolution is coarser than this fraction of a window cannot be windowed
_RESOLUTION_FRACTION = 1e-3


# ------------------------------------------------------------------------------- relocalizer
class Relocalizer:
    """Incremental relocalization of an event stream (see the module docstring).

    ``window_s``: fixed-duration windows of that many seconds (default ``predictor.window_s``);
    ``window_events``: windows of that many events instead (a window closes with its last event;
    its pose is stamped with that event's time). ``last_events``: at each fixed-duration window's
    end, the window is the last that many events at or before it, and ends with fewer behind them
    get no pose (default: the predictor's ``window_events``, a model trained on count windows;
    None or 0: the events of the fixed-duration window). ``batch_size``: windows per ``predict`` call.
    ``max_gap_s``: the largest jump between consecutive event times (:data:`DEFAULT_MAX_GAP_S`);
    a larger one, or a time too large for float64 to resolve a window, is an InputError naming
    the event (its 1-based number in the stream) and its time, raised once the poses of the
    windows closed by the events before it are out.

    ``push(events)`` takes the next chunk (times non-decreasing, within and across chunks) and
    returns a :class:`~eventpose.types.PoseArray` of the windows it closed, stamped at their
    ends; ``flush()`` ends the stream and returns the rest. ``iter_push`` / ``iter_flush`` give
    the same poses one batch at a time (to write each as soon as it is known). A fixed-duration
    window closes when an event after its end arrives; empty windows (a gap in the stream) get
    the representation's empty image (all 0.5 for the paper's). Counters ``num_events``,
    ``num_windows``, ``num_buffered`` and ``duration_s`` (last event's time - first's) describe
    the stream so far. ``point_draws``: for a point model, each pose is the mean of that many
    independent draws of the window's points (as ``evaluate --point-draws``; one ``predict``
    call of ``point_draws`` times the batch).
    """

    def __init__(self, predictor: Predictor, *, window_s: float | None = None, window_events: int | None = None,
                 batch_size: int = DEFAULT_BATCH_SIZE, max_gap_s: float = DEFAULT_MAX_GAP_S,
                 point_draws: int = 1, last_events: int | None = None) -> None:
        if window_s is not None and window_events is not None:
            raise ValueError("give a window duration or a number of events per window, not both")
        if window_events is not None:
            if int(window_events) != window_events or window_events <= 0:
                raise ValueError(f"events per window must be a positive integer ({window_events})")
            window_events = int(window_events)
            last_events = None
        else:
            if last_events is None:
                last_events = getattr(predictor, "window_events", None)
            if last_events is not None and (int(last_events) != last_events or last_events < 0):
                raise ValueError(f"events per window must be a positive integer ({last_events})")
            last_events = int(last_events) if last_events else None
            window_s = float(predictor.window_s if window_s is None else window_s)
            if not (math.isfinite(window_s) and window_s > 0):
                raise ValueError(f"window duration must be positive ({window_s})")
        if int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch size must be a positive integer ({batch_size})")
        if not (math.isfinite(max_gap_s) and max_gap_s > 0):
            raise ValueError(f"the largest gap between events must be positive ({max_gap_s})")
        self.max_gap_s = float(max_gap_s)
        self.draws = draw_options(predictor.representation, predictor.representation_options, point_draws)
        self.predictor = predictor
        self.window_s = None if window_events is not None else window_s
        self.window_events = window_events
        self.last_events = last_events
        self.batch_size = int(batch_size)
        self.num_events = 0
        self.num_windows = 0
        self.t_first: float | None = None
        self.t_last: float | None = None
        self._buffer = EventArray.empty()  # events from the first one of the next window on
        self._next = 0  # index of the next window to close (fixed duration)
        self._count_t_start: float | None = None  # t_start of the next fixed-count window
        self._num_dropped = 0  # events dropped from the buffer's front so far (last_events)
        self._dropped_t: float | None = None  # the time of the last of them
        self._finished = False

    @property
    def duration_s(self) -> float:
        """Seconds of stream seen: the last event's time minus the first's (0 before two)."""
        return 0.0 if self.t_first is None else self.t_last - self.t_first

    @property
    def num_buffered(self) -> int:
        """Events held for the window still open (at most one window's worth; with
        ``last_events``, that many more)."""
        return len(self._buffer)

    def push(self, events: EventArray) -> PoseArray:
        """Add the next chunk; the poses of the windows it closed (possibly none)."""
        return _concat_poses(list(self.iter_push(events)))

    def flush(self) -> PoseArray:
        """End the stream: the poses of the windows still open that exist (end <= last event)."""
        return _concat_poses(list(self.iter_flush()))

    def iter_push(self, events: EventArray) -> Iterator[PoseArray]:
        """:meth:`push`, one batch at a time. The chunk is taken in at once; consume the iterator
        fully to get every pose (the windows it holds are closed already). The windows are cut
        only as the iterator reaches them: a long pause costs time, not memory."""
        if self._finished:
            raise RuntimeError("the stream was flushed; start a new Relocalizer")
        bad = self._first_bad_time(events)
        self._append(events if bad is None else events.slice(0, bad))
        batches = self._predict_batches(*self._close(final=False))
        return batches if bad is None else _then_raise(batches, self._time_error(events, bad))

    def iter_flush(self) -> Iterator[PoseArray]:
        """:meth:`flush`, one batch at a time."""
        if self._finished:
            return iter(())
        source, batches = self._close(final=True)
        self._finished = True
        self._buffer = EventArray.empty()
        return self._predict_batches(source, batches)

    # ------------------------------------------------------------------------------ internals
    def _first_bad_time(self, events: EventArray) -> int | None:
        """The index in ``events`` of the first time that jumps by more than ``max_gap_s`` from the
        one before (across chunks too) or that float64 cannot resolve to a window; None if none."""
        if len(events) == 0:
            return None
        t = np.asarray(events.t, dtype=np.float64)
        previous = np.concatenate([[t[0] if self.t_last is None else self.t_last], t[:-1]])
        with np.errstate(invalid="ignore", over="ignore"):
            bad = (t - previous > self.max_gap_s) | ~np.isfinite(t)
            if self.window_s is not None:
                bad |= np.spacing(np.abs(t)) > self.window_s * _RESOLUTION_FRACTION
        found = np.flatnonzero(bad)
        return int(found[0]) if len(found) else None

    def _time_error(self, events: EventArray, index: int) -> InputError:
        t = float(events.t[index])
        number = self.num_events + 1  # the bad event's number in the stream (the good ones are in)
        previous = self.t_last
        if not math.isfinite(t):
            return InputError(f"event {number}: time must be a finite number of seconds", value=repr(t))
        if previous is None or t - previous <= self.max_gap_s:
            return InputError(f"event {number}: time is too large for float64 to resolve windows of "
                              f"{self.window_s:g} s", value=repr(t))
        return InputError(f"event {number}: time jumps by {t - previous:.6g} s from the previous event's "
                          f"{previous!r} s, more than the {self.max_gap_s:g} s a stream may pause (max_gap_s)",
                          value=repr(t))

    def _append(self, events: EventArray) -> None:
        if len(events) == 0:
            return
        t = events.t
        if np.any(t[1:] < t[:-1]):
            row = int(np.flatnonzero(t[1:] < t[:-1])[0]) + 1
            raise InputError(f"event times go backwards within a chunk (event {row}: {float(t[row])!r} s "
                             f"after {float(t[row - 1])!r} s)")
        if self.t_last is not None and t[0] < self.t_last:
            raise InputError(f"event times go backwards across chunks ({float(t[0])!r} s after {self.t_last!r} s)")
        if self.t_first is None:
            self.t_first = float(t[0])
        self.t_last = float(t[-1])
        self.num_events += len(events)
        if len(self._buffer) == 0:
            self._buffer = events
        else:
            old = self._buffer
            self._buffer = EventArray(*(np.concatenate([getattr(old, c), getattr(events, c)]) for c in "txyp"))

    def _close(self, *, final: bool) -> tuple[EventArray, Iterator[Windows]]:
        """The windows that can close now, as batches of index ranges into the returned events,
        cut lazily (a gap of a million empty windows is never held at once: memory per gap does
        not depend on its length); the buffer keeps the events from the next window's first one
        on, and the counters move on at once, whether or not the batches are consumed."""
        source = self._buffer
        if self.t_first is None:
            return source, iter(())
        if self.window_events:
            windows = self._close_count(source)
            batches = (windows.take(slice(i, i + self.batch_size)) for i in range(0, len(windows), self.batch_size))
            keep_from = int(windows.stop[-1]) if len(windows) else 0
        else:
            first, stop = self._close_duration(final)
            # the last closing window's stop: the batch path's edge, bit for bit
            keep_from = int(fixed_duration_range(source.t, self.t_first, self.window_s, stop - 1, stop).stop[-1]) \
                if stop > first else 0
            if self.last_events:
                batches = self._last_events_batches(source, first, stop, self._num_dropped, self._dropped_t)
                keep_from = max(keep_from - self.last_events, 0)  # the next window's N events may reach back
            else:
                batches = self._duration_batches(source.t, first, stop)
        if keep_from:
            self._buffer = source.slice(keep_from, len(source))
            self._num_dropped += keep_from
            self._dropped_t = float(source.t[keep_from - 1])
        return source, batches

    def _close_duration(self, final: bool) -> tuple[int, int]:
        """The numbers ``first, stop`` of the fixed-duration windows that close now (none: equal)."""
        t0, d = self.t_first, self.window_s
        # windows 0 .. num - 1 exist once the stream ends at t_last (windows_fixed_duration's rule)
        num = num_fixed_duration_windows(t0, self.t_last, d)
        if not final:
            # ... but window k is complete only when an event after its end has arrived (at most
            # one step back: the times are resolved to far better than a window, see _first_bad_time)
            if num > self._next and t0 + d * num >= self.t_last:
                num -= 1
        first = self._next
        if num <= first:
            return first, first
        self._next = num
        return first, num

    def _duration_batches(self, event_t: np.ndarray, first: int, stop: int) -> Iterator[Windows]:
        """Windows ``first .. stop - 1``, ``batch_size`` at a time (the batch path's edges, bit for bit)."""
        for k in range(first, stop, self.batch_size):
            yield fixed_duration_range(event_t, self.t_first, self.window_s, k, min(k + self.batch_size, stop))

    def _last_events_batches(self, source: EventArray, first: int, stop: int, offset: int,
                             dropped_t: float | None) -> Iterator[Windows]:
        """Windows ``first .. stop - 1``'s ends, each with the last ``last_events`` events at or
        before it (:func:`~eventpose.data.windows.windows_ending_at`'s rule: t_start is the time of
        the event before the window), the ends with fewer events behind them left out; ``offset``
        events were dropped before ``source``, the last of them at ``dropped_t``."""
        count = self.last_events
        for w in self._duration_batches(source.t, first, stop):
            w = w.take(offset + w.stop >= count)
            if len(w) == 0:
                continue
            start = np.maximum(w.stop - count, 0)
            before = source.t[np.maximum(start - 1, 0)].astype(np.float64)
            first_t = self.t_first if dropped_t is None else dropped_t  # the event before local index 0
            yield Windows(start, w.stop, np.where(start > 0, before, first_t), w.t_end, w.label_index)

    def _close_count(self, source: EventArray) -> Windows:
        # as windows_fixed_count: t_start is the event before the window (the very first: its own)
        count = self.window_events
        num = len(source) // count
        if num == 0:
            return _no_windows()
        start = np.arange(num, dtype=np.int64) * count
        stop = start + count
        t_end = source.t[stop - 1].astype(np.float64)
        first = self.t_first if self._count_t_start is None else self._count_t_start
        t_start = np.concatenate([[first], t_end[:-1]])
        self._count_t_start = float(t_end[-1])
        return Windows(start, stop, t_start, t_end, np.full(num, -1, dtype=np.int64))

    def _predict_batches(self, source: EventArray, batches: Iterator[Windows]) -> Iterator[PoseArray]:
        predictor = self.predictor
        for batch in batches:
            images = np.concatenate([represent(predictor.representation, source, batch, tuple(predictor.sensor_shape),
                                               **options) for options in self.draws])
            poses = np.asarray(predictor.predict(images), dtype=np.float64)
            if poses.shape != (len(images), 7):
                raise ValueError(f"the predictor returned poses of shape {poses.shape} for {len(images)} images")
            if len(self.draws) > 1:
                poses = mean_poses(poses.reshape(len(self.draws), len(batch), 7))
            self.num_windows += len(batch)
            yield PoseArray.from_array(batch.t_end.copy(), poses)


def _then_raise(batches: Iterator[PoseArray], error: Exception) -> Iterator[PoseArray]:
    yield from batches
    raise error


def _no_windows() -> Windows:
    z = np.zeros(0, dtype=np.int64)
    return Windows(z, z.copy(), np.zeros(0), np.zeros(0), z.copy())


def _concat_poses(parts: list[PoseArray]) -> PoseArray:
    if not parts:
        return PoseArray.from_array(np.zeros(0), np.zeros((0, 7)))
    if len(parts) == 1:
        return parts[0]
    return PoseArray(np.concatenate([p.t for p in parts]), np.concatenate([p.position for p in parts]),
                     np.concatenate([p.quaternion for p in parts]))


# ----------------------------------------------------------------------------------- sources
def relocalize_chunks(relocalizer: Relocalizer, chunks, *, name: str | os.PathLike = "events") -> Iterator[PoseArray]:
    """The poses of a stream, a batch at a time as windows close: ``chunks`` yields
    ``(events, (width, height))`` (as :func:`iter_event_chunks` and the readers of
    :mod:`eventpose.io` do: the size is converted to a (height, width) shape here, once); the
    stream is flushed at its end. InputError naming ``name`` when the events' sensor is not the
    predictor's."""
    shape = tuple(relocalizer.predictor.sensor_shape)
    for events, size in chunks:
        if size_to_shape(size) != shape:
            width, height = shape_to_size(shape)
            raise InputError(f"the events come from a {size[0]} x {size[1]} sensor, the model takes {width} x {height} "
                             "(the events' 'width height' first line or --sensor-size)", path=name)
        try:
            yield from relocalizer.iter_push(events)
        except InputError as err:
            if err.path is None:
                raise InputError(err.message, path=name, value=err.value) from None
            raise
    yield from relocalizer.iter_flush()


@dataclass(frozen=True)
class StreamReport:
    """What a :func:`relocalize_stream` did: ``num_windows`` poses written, from ``num_events``
    events spanning ``duration_s`` of stream, in ``wall_s`` seconds; ``window`` says the windows
    (``"5 ms"``, ``"2000 events"`` or ``"the last 2000 events every 5 ms"``)."""

    num_windows: int
    num_events: int
    duration_s: float
    wall_s: float
    window: str

    @property
    def windows_per_s(self) -> float:
        return self.num_windows / max(self.wall_s, 1e-9)

    @property
    def real_time_factor(self) -> float:
        """Seconds of stream relocalized per second of wall time (above 1: faster than real time)."""
        return self.duration_s / max(self.wall_s, 1e-9)


def relocalize_stream(model: str | os.PathLike, events: str | os.PathLike, out: str | os.PathLike | BinaryIO, *,
                      window_s: float | None = None, window_events: int | None = None,
                      batch_size: int = DEFAULT_BATCH_SIZE, max_gap_s: float = DEFAULT_MAX_GAP_S,
                      device: str = "cpu", threads: int | None = None, mc_samples: int = 0, point_draws: int = 1,
                      sensor_size: tuple[int, int] | None = None, sort: bool = False, use_cache: bool = True,
                      progress: bool = False, force: bool = False) -> StreamReport:
    """The poses of an event stream, written as its windows close: what ``eventpose relocalize``
    does.

    ``model``: a checkpoint, a run folder or an exported ``.onnx`` (:func:`load_predictor`);
    ``events``: any source :func:`~eventpose.io.sources.iter_event_chunks` reads (``"-"``:
    stdin, read as it arrives); events without a ``width height`` first line are taken to come
    from the model's sensor. ``out``: a path (written to a temporary file that replaces it only
    when the whole stream went well) or a binary stream (written and flushed after every batch,
    e.g. stdout). The pose lines are groundtruth.txt's (:func:`~eventpose.io.ecd.format_pose_lines`),
    stamped at the window ends. ``sensor_size`` (width, height): the sensor the events come from,
    checked against the model's. The rest as :class:`Relocalizer` takes them. InputError for a
    point-draw count with an image model, a sensor the model does not take, bad events, or an
    ``out`` path that exists already without ``force`` (checked before anything is read).
    """
    if isinstance(out, (str, os.PathLike)):
        check_output(out, force=force, kind="file")
    predictor = load_predictor(model, device=device, threads=threads, mc_samples=mc_samples)
    try:
        relocalizer = Relocalizer(predictor, window_s=window_s, window_events=window_events, batch_size=batch_size,
                                  max_gap_s=max_gap_s, point_draws=point_draws)
    except ValueError as err:
        raise InputError(str(err), path=model) from None
    # the sensor is a (height, width) shape inside; sizes at the edge are (width, height)
    width, height = shape_to_size(predictor.sensor_shape)
    if sensor_size is not None and size_to_shape(sensor_size) != tuple(predictor.sensor_shape):
        raise InputError(f"the model takes events of a {width} x {height} sensor", path="--sensor-size",
                         value=" ".join(map(str, sensor_size)))
    from_stdin = os.fspath(events) == "-"
    chunks = iter_event_chunks(events, sensor_size=(width, height), sort=sort, use_cache=use_cache,
                               progress=progress and not from_stdin)
    t_start = time.perf_counter()
    poses = relocalize_chunks(relocalizer, chunks, name="<stdin>" if from_stdin else events)
    if isinstance(out, (str, os.PathLike)):
        with atomic_path(out) as tmp, open(tmp, "wb") as f:
            for batch in poses:
                f.write(format_pose_lines(batch))
    else:
        for batch in poses:
            out.write(format_pose_lines(batch))
            out.flush()
    r = relocalizer
    return StreamReport(r.num_windows, r.num_events, r.duration_s, time.perf_counter() - t_start,
                        f"{r.window_events} events" if r.window_events else
                        f"the last {r.last_events} events every {r.window_s * 1e3:g} ms" if r.last_events else
                        f"{r.window_s * 1e3:g} ms")
