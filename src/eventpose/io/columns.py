"""What every reader shares, whatever its format: the reading options, the growable output
columns, the checks of events and poses, which sensor size wins, and the sort by time.

Each rule lives here once. A check takes a ``fail(index, field, message)`` callback that raises:
the format knows where row ``index`` is (a line number, ``dataset[i]``, "message n, event j") and
which value to quote, the rule knows what is wrong. ``field`` names the column: ``t``, ``x``,
``y``, ``p`` for events; ``t``, ``px`` .. ``qw`` for poses, or None for a pose's whole quaternion.

>>> def fail(index, field, message):
...     raise ValueError(f"row {index}, {field}: {message}")
>>> check_time_order(np.array([0.1, 0.3, 0.2]), -np.inf, sort=False, fail=fail)
Traceback (most recent call last):
...
ValueError: row 2, t: time goes backwards from the previous event's 0.3 s (sort=True sorts events by time)
"""

from __future__ import annotations

import logging
import mmap
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import NoReturn

import numpy as np

from eventpose import geometry
from eventpose.errors import InputError
from eventpose.types import (
    DEFAULT_HEIGHT,
    DEFAULT_WIDTH,
    P_DTYPE,
    T_DTYPE,
    XY_DTYPE,
    EventArray,
    PoseArray,
)

log = logging.getLogger(__name__)

#: a check's way to say what is wrong at row ``index`` of column ``field``: it raises
Fail = Callable[[int, "str | None", str], NoReturn]

MAX_SENSOR_SIDE = int(np.iinfo(XY_DTYPE).max) + 1
#: the largest |position| a pose may have, in metres: far past any mocap, GPS or UTM coordinate,
#: and far below where sums and squares of positions overflow float64 (and numpy warns)
MAX_POSITION_M = 1e9
#: the largest |time| of a ground-truth stamp, in seconds (about 31,700 years): a time since
#: 1970 in seconds is well inside, one in microseconds or nanoseconds is past it
MAX_POSE_TIME_S = 1e12
#: a quaternion's norm this many float64 epsilons from 1 is unit already (:func:`canonical_poses`)
UNIT_NORM_ULPS = 4
#: the columns of a pose, as groundtruth.txt has them
POSE_FIELDS = ("t", "px", "py", "pz", "qx", "qy", "qz", "qw")
PIXEL_LABELS = {"x": "pixel x (column)", "y": "pixel y (row)"}


#: what a reader's "no ground truth" error suggests (the commands that read events alone,
#: inspect, images, relocalize and convert, do not ask for it)
GROUNDTRUTH_HINT = "--groundtruth FILE pairs a trajectory recorded apart"


@dataclass(frozen=True)
class ReadOptions:
    """The options every reader of a sequence takes, in one value.

    ``sensor_size`` (width, height) applies when the source records none (else 240 x 180);
    ``sort`` sorts events stably by time instead of refusing times that go backwards;
    ``use_cache`` / ``cache_dir`` (:mod:`eventpose.io.cache`); ``require_groundtruth``: no ground
    truth is an error; ``progress``: a bar on stderr.
    """

    sensor_size: tuple[int, int] | None = None
    sort: bool = False
    use_cache: bool = True
    cache_dir: str | os.PathLike | None = None
    require_groundtruth: bool = True
    progress: bool = False


    def checked_sensor_size(self) -> tuple[int, int] | None:
        """``sensor_size`` as :func:`check_sensor_size` reads it (InputError when it is no size),
        or None."""
        return None if self.sensor_size is None else check_sensor_size(self.sensor_size)


# ---------------------------------------------------------------------------------- columns
class EventColumns:
    """Growable output columns ``t``, ``x``, ``y``, ``p`` with ``n`` rows filled.

    Prefaulted by the kernel (MAP_POPULATE: touching fresh pages one fault at a time costs more
    than parsing them), grown by copying when the estimate was short, and trimmed at the end by
    handing the unused tail's pages back (MADV_DONTNEED). With ``populate=False`` pages are made
    as they are first written: for a generous upper bound (a ROS bag's or a camera file's size)
    of which only a part will be used. (Huge pages, MADV_HUGEPAGE, faulted a third faster on
    average but stalled a first read for 0.2 s compacting memory on a busy machine: not used.)"""

    def __init__(self, capacity: int, *, populate: bool = True) -> None:
        self.n = 0
        self._populate = populate
        self._maps: list[mmap.mmap | None] = []
        self.t, self.x, self.y, self.p = (self._allocate(capacity, d) for d in (T_DTYPE, XY_DTYPE, XY_DTYPE, P_DTYPE))

    def _allocate(self, capacity: int, dtype) -> np.ndarray:
        nbytes = max(capacity, 1) * np.dtype(dtype).itemsize
        flags = getattr(mmap, "MAP_PRIVATE", 0) | getattr(mmap, "MAP_ANONYMOUS", 0)
        flags |= getattr(mmap, "MAP_POPULATE", 0) if self._populate else 0
        try:
            buffer = mmap.mmap(-1, nbytes, flags=flags) if flags else None
        except (OSError, ValueError):
            buffer = None
        if buffer is None:  # not Linux: plain memory
            return np.empty(capacity, dtype)
        self._maps.append(buffer)
        return np.frombuffer(buffer, dtype=dtype, count=capacity)

    def reserve(self, extra: int) -> None:
        """Room for ``extra`` more rows after the ``n`` filled."""
        need = self.n + extra
        if need > len(self.t):
            capacity = max(need, int(len(self.t) * 1.5) + 1024)
            log.debug("growing event columns to %d", capacity)
            old, self._maps = (self.t, self.x, self.y, self.p), []
            self.t, self.x, self.y, self.p = (self._allocate(capacity, a.dtype) for a in old)
            for new, a in zip((self.t, self.x, self.y, self.p), old):
                new[: self.n] = a[: self.n]

    def trim(self) -> EventArray:
        """The ``n`` filled rows as an :class:`EventArray`; the pages past them go back."""
        for a, buffer in zip((self.t, self.x, self.y, self.p), self._maps):
            start = -(-self.n * a.itemsize // mmap.PAGESIZE) * mmap.PAGESIZE  # first whole unused page
            if start < len(buffer) and hasattr(buffer, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
                buffer.madvise(mmap.MADV_DONTNEED, start, len(buffer) - start)
        return EventArray(self.t[: self.n], self.x[: self.n], self.y[: self.n], self.p[: self.n])


def empty_columns(n: int) -> list[np.ndarray]:
    """Fresh ``[t, x, y, p]`` arrays of ``n`` rows in the library's dtypes."""
    return [np.empty(n, d) for d in (T_DTYPE, XY_DTYPE, XY_DTYPE, P_DTYPE)]


# ------------------------------------------------------------------------------ sensor size
def _whole_pixels(value) -> int:
    """An int from a whole number of pixels; ValueError or TypeError for anything else."""
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and float(value).is_integer():  # False for NaN, infinity
        return int(value)
    if isinstance(value, (str, bytes)) and value.strip().isdigit():
        return int(value)
    raise ValueError(value)


def check_sensor_size(sensor_size: object, *, path: str | os.PathLike | None = None,
                      line: int | None = None) -> tuple[int, int]:
    """``(width, height)`` from two whole numbers of pixels (ints, whole floats such as 346.0, or
    digit strings), each 1..MAX_SENSOR_SIDE; InputError naming ``path``/``line`` and the value
    for anything else (346.7, NaN, infinity, True, a list)."""
    try:
        width, height = (_whole_pixels(v) for v in sensor_size)
    except (TypeError, ValueError):
        raise InputError("sensor size must be two integers 'width height'", path=path, line=line,
                         value=sensor_size) from None
    if not (0 < width <= MAX_SENSOR_SIDE and 0 < height <= MAX_SENSOR_SIDE):
        raise InputError(f"sensor size must be 1..{MAX_SENSOR_SIDE} pixels a side", path=path, line=line,
                         value=f"{width} {height}")
    return width, height


def choose_sensor_size(declared: tuple[int, int] | None, asked: tuple[int, int] | None, *,
                       name: str | os.PathLike = "", whose: str = "the file's",
                       warn: bool = True) -> tuple[int, int]:
    """The sensor size a reader uses: the one the source ``declared`` (a ``width height`` line,
    attributes, the messages) wins over the one ``asked`` for (an option), with a warning naming
    ``name`` when they differ and ``warn``; else ``asked``; else 240 x 180 (DAVIS240C). Both are
    checked (:func:`check_sensor_size`) already."""
    if declared is not None:
        if warn and asked is not None and tuple(asked) != tuple(declared):
            log.warning("%s: %s sensor size %d x %d wins over the %d x %d asked for", name, whose, *declared, *asked)
        return tuple(declared)
    return tuple(asked) if asked is not None else (DEFAULT_WIDTH, DEFAULT_HEIGHT)


# ----------------------------------------------------------------------------------- events
def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def check_pixels(values: np.ndarray, field: str, sensor_size: tuple[int, int], fail: Fail, *,
                 hint: str = "") -> None:
    """``fail`` at the first pixel ``values`` of column ``field`` ("x" or "y") outside the
    ``(width, height)`` sensor; ``hint`` ends the message."""
    width, height = sensor_size
    limit = width if field == "x" else height
    if len(values) and ((values.dtype.kind != "u" and values.min() < 0) or values.max() >= limit):
        fail(_first((values < 0) | (values >= limit)), field,
             f"{PIXEL_LABELS[field]} is outside the {width} x {height} sensor{hint}")


def check_polarity(p: np.ndarray, fail: Fail) -> None:
    """``fail`` at the first integer polarity other than -1, 0 or 1 (0/1 or -1/+1 in files)."""
    if len(p) and (p.min() < -1 or p.max() > 1):
        fail(_first((p < -1) | (p > 1)), "p", "polarity must be 0/1 or -1/+1")


def signed_polarity(raw: np.ndarray, out: np.ndarray) -> None:
    """Polarity ``raw`` (bool, 0/1 or -1/+1) into ``out`` (int8) as -1/+1: positive -> +1."""
    np.greater(raw, 0, out=out.view(np.bool_))
    out *= 2
    out -= 1


def _seconds_text(t) -> str:
    return repr(float(t))


def check_time_order(t: np.ndarray, prev_t: float, *, sort: bool, fail: Fail,
                     stamp: Callable[[object], str] = _seconds_text) -> int:
    """The time order of a block of event times ``t`` after ``prev_t`` (the last time before
    it, -inf for none): with ``sort``, the number of times that go backwards (to be sorted at
    the end, :func:`sort_events_by_time`); without, ``fail`` at the first (``stamp`` writes a
    time for the message, seconds by default) and 0."""
    if len(t) == 0:
        return 0
    backwards = t[1:] < t[:-1]
    first_back = t[0] < prev_t
    if sort:
        return int(backwards.sum()) + int(first_back)
    if first_back or backwards.any():
        j = 0 if first_back else int(np.flatnonzero(backwards)[0]) + 1
        prev = prev_t if first_back else t[j - 1]
        fail(j, "t", f"time goes backwards from the previous event's {stamp(prev)} s (sort=True sorts events by time)")
    return 0


def last_time(t: np.ndarray, prev_t: float, *, sort: bool) -> float:
    """The time a next block must not go back from, after block ``t``: its last time (the
    greatest so far with ``sort``)."""
    if len(t) == 0:
        return prev_t
    return t[-1] if not sort else max(prev_t, t.max())


def sort_events_by_time(events: EventArray, name: str | os.PathLike, num_backwards: int) -> EventArray:
    """``events`` sorted stably by time (``sort=True`` of the readers), with a warning."""
    log.warning("%s: %d times went backwards; sorting %d events by time", name, num_backwards, len(events))
    order = np.argsort(events.t, kind="stable")
    columns = [events.t, events.x, events.y, events.p]
    del events
    for i in range(4):  # one column at a time: index + one new column at once
        columns[i] = columns[i][order]
    return EventArray(*columns)


# ------------------------------------------------------------------------------------ poses
def check_poses(t: np.ndarray, values: np.ndarray, fail: Fail, *, prev_t: float | None = None,
                stamp: Callable[[object], str] = _seconds_text) -> None:
    """The checks every ground-truth reader makes, in this order: ``fail`` at the first time
    that is not finite or past +-MAX_POSE_TIME_S (float times in seconds; integer stamps, a
    bag's nanoseconds, are whole and in range by construction), the first value of the (N, 7)
    ``values`` ``px py pz qx qy qz qw`` that is not finite or a position past +-MAX_POSITION_M,
    the first quaternion whose norm is more than 1 % off (field None), then the first time that
    is not strictly greater than the one before (``prev_t``: the last of an earlier block)."""
    if len(t) == 0:
        return
    if t.dtype.kind == "f":
        bad = ~(np.abs(t) <= MAX_POSE_TIME_S)  # NaN too
        if bad.any():
            row = _first(bad)
            fail(row, "t", "t must be a finite number" if not np.isfinite(t[row])
                 else f"t is past +-{MAX_POSE_TIME_S:g} s: no time in seconds")
    finite = np.isfinite(values)
    if not finite.all():
        row, col = (int(v) for v in np.argwhere(~finite)[0])
        fail(row, POSE_FIELDS[col + 1], f"{POSE_FIELDS[col + 1]} must be a finite number")
    far = np.abs(values[:, :3]) > MAX_POSITION_M
    if far.any():
        row, col = (int(v) for v in np.argwhere(far)[0])
        fail(row, POSE_FIELDS[col + 1], f"{POSE_FIELDS[col + 1]} is past +-{MAX_POSITION_M:g} m: no position in metres")
    with np.errstate(over="ignore"):  # a huge component: an infinite norm, refused here
        norm = np.linalg.norm(values[:, 3:], axis=1)
    off = np.abs(norm - 1.0) > geometry.QUATERNION_NORM_TOLERANCE
    if off.any():
        row = _first(off)
        fail(row, None, f"quaternion norm {norm[row]:.6g} is off by more than "
                        f"{geometry.QUATERNION_NORM_TOLERANCE:.0%} from 1")
    message = "ground-truth times must be strictly increasing (previous pose at {} s)"
    if prev_t is not None and t[0] <= prev_t:
        fail(0, "t", message.format(stamp(prev_t)))
    step = np.flatnonzero(t[1:] <= t[:-1])
    if len(step):
        row = int(step[0]) + 1
        fail(row, "t", message.format(stamp(t[row - 1])))


def canonical_poses(t: np.ndarray, position: np.ndarray, quaternion: np.ndarray) -> PoseArray:
    """A :class:`PoseArray` of checked poses (:func:`check_poses`): quaternions normalised and
    canonical (qw >= 0), since mocap flips q / -q between samples; contiguous columns. A
    quaternion whose norm is 1 to within UNIT_NORM_ULPS units in the last place is kept as it is:
    dividing by such a norm only moves its last bits, so a pose written and read again (a
    conversion's round trip) comes back exactly."""
    quaternion = np.asarray(quaternion, dtype=np.float64)
    norm = np.linalg.norm(quaternion, axis=-1, keepdims=True)
    unit = np.abs(norm - 1.0) <= UNIT_NORM_ULPS * np.finfo(np.float64).eps
    q = geometry.canonicalize_quaternion(np.where(unit, quaternion, geometry.normalize_quaternion(quaternion)))
    return PoseArray(np.ascontiguousarray(t), np.ascontiguousarray(position), np.ascontiguousarray(q))
