"""The Event Camera Dataset layout: a folder, or a ``.zip`` of one, holding

- ``events.txt``: ``t x y p`` per line (seconds, column, row, polarity 0/1 or -1/+1), optionally
  a first line ``width height`` that sets the sensor size;
- ``groundtruth.txt``: ``t px py pz qx qy qz qw`` per line (seconds, metres, unit quaternion);
- ``calib.txt`` (optional): ``fx fy cx cy k1 k2 p1 p2 k3`` (fewer distortion terms are zeros);
- anything else (images.txt, imu.txt, images/) is ignored.

Readers convert to the conventions of :mod:`eventpose.types` here, at the edge, and reject bad
input with :class:`eventpose.errors.InputError` naming the file, the 1-based line and the value.
"""

from __future__ import annotations

import logging
import mmap
import os
import stat
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np
import pyarrow as pa

from eventpose import geometry
from eventpose.errors import InputError
from eventpose.io import text, zips
from eventpose.types import (
    DEFAULT_HEIGHT,
    DEFAULT_WIDTH,
    P_DTYPE,
    T_DTYPE,
    XY_DTYPE,
    Calibration,
    EventArray,
    PoseArray,
    Sequence,
)

log = logging.getLogger(__name__)

EVENTS_FILE = "events.txt"
GROUNDTRUTH_FILE = "groundtruth.txt"
CALIBRATION_FILE = "calib.txt"

EVENT_COLUMNS = text.ColumnSpec(("t", "x", "y", "p"), (pa.float64(), pa.uint16(), pa.uint16(), pa.int8()))
POSE_COLUMNS = text.ColumnSpec(("t", "px", "py", "pz", "qx", "qy", "qz", "qw"), (pa.float64(),) * 8)
MAX_SENSOR_SIDE = int(np.iinfo(XY_DTYPE).max) + 1
#: the largest |position| a pose may have, in metres: far past any mocap, GPS or UTM coordinate,
#: and far below where sums and squares of positions overflow float64 (and numpy warns)
MAX_POSITION_M = 1e9
#: the largest |time| of a ground-truth stamp, in seconds (about 31,700 years): a time since
#: 1970 in seconds is well inside, one in microseconds or nanoseconds is past it
MAX_POSE_TIME_S = 1e12

#: output arrays are sized from the source size and the first block's bytes per event, times this
_CAPACITY_MARGIN = 1.15
#: the block size of :func:`iter_events`: a chunk of about 160,000 events at most
STREAM_BLOCK_SIZE = 4 << 20


# ------------------------------------------------------------------------------------ events
def read_events(
    path: str | os.PathLike | BinaryIO,
    *,
    sensor_size: tuple[int, int] | None = None,
    sort: bool = False,
    progress: bool = False,
    block_size: int = text.DEFAULT_BLOCK_SIZE,
) -> tuple[EventArray, tuple[int, int]]:
    """Read an ``events.txt`` into an :class:`EventArray` and the sensor size ``(width, height)``.

    ``path`` is a file (or an open binary stream). The sensor size is the file's ``width height``
    first line if it has one, else ``sensor_size``, else 240 x 180. Times must not go backwards
    unless ``sort=True``, which sorts the events stably by time. ``progress`` shows a bar of the
    bytes read on stderr.

    Memory: the returned arrays (13 bytes per event) plus one block of ``block_size`` bytes and
    its parsed columns, about 3 x ``block_size`` in all.

    Raises InputError (file, line, value) for a line with the wrong number of fields, a value that
    is not a number, a time that is NaN or infinite or goes backwards, a polarity other than
    0/1/-1/+1, a pixel outside the sensor, or a file with no events.

    A ROS 1 ``.bag`` gives its events through :func:`eventpose.io.rosbag.read_bag_events`, an
    HDF5 file (``.h5``, ``.hdf5``) through :func:`eventpose.io.hdf5.read_hdf5_events`.
    """
    from eventpose.io import hdf5, rosbag

    if rosbag.bag_kind(path):
        return rosbag.read_bag_events(path, sensor_size=sensor_size, sort=sort, progress=progress)
    if hdf5.is_hdf5_file(path):
        return hdf5.read_hdf5_events(path, sensor_size=sensor_size, sort=sort, progress=progress)
    with _open_source(path) as (stream, name, size):
        return _read_events_stream(stream, name, size=size, sensor_size=sensor_size, sort=sort,
                                   progress=progress, block_size=block_size)


@contextmanager
def _open_source(path) -> Iterator[tuple[BinaryIO, str, int | None]]:
    if hasattr(path, "readinto"):
        yield path, str(getattr(path, "name", "<stream>")), None
        return
    path = Path(path)
    try:
        f = open(path, "rb", buffering=0)
    except FileNotFoundError:
        raise InputError("no such file", path=path) from None
    except IsADirectoryError:
        raise InputError("is a folder, not a file", path=path) from None
    with f:
        st = os.fstat(f.fileno())
        if stat.S_ISREG(st.st_mode) and zips.looks_like_zip(os.pread(f.fileno(), 4, 0)):
            raise _zip_read_as_text(path)
        yield f, str(path), st.st_size


def _zip_read_as_text(path) -> InputError:
    """The error for a zip given where a text file is read: the damage of a damaged one
    (:func:`eventpose.io.zips.open_zip`), else that it is a zip."""
    with zips.open_zip(path):
        pass
    return InputError("is a .zip, not a text file (give the .zip itself as the sequence)", path=path)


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


def _check_sensor_size(sensor_size, *, path=None, line=None) -> tuple[int, int]:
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


class _Columns:
    """Output columns, prefaulted by the kernel (MAP_POPULATE: touching fresh pages one fault at
    a time costs more than parsing them), grown by copying when the estimate was short, and
    trimmed at the end by handing the unused tail's pages back (MADV_DONTNEED). With
    ``populate=False`` pages are made as they are first written: for a generous upper bound
    (a ROS bag's size) of which only a part will be used."""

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
        need = self.n + extra
        if need > len(self.t):
            capacity = max(need, int(len(self.t) * 1.5) + 1024)
            log.debug("growing event columns to %d", capacity)
            old, self._maps = (self.t, self.x, self.y, self.p), []
            self.t, self.x, self.y, self.p = (self._allocate(capacity, a.dtype) for a in old)
            for new, a in zip((self.t, self.x, self.y, self.p), old):
                new[: self.n] = a[: self.n]

    def trim(self) -> EventArray:
        for a, buffer in zip((self.t, self.x, self.y, self.p), self._maps):
            start = -(-self.n * a.itemsize // mmap.PAGESIZE) * mmap.PAGESIZE  # first whole unused page
            if start < len(buffer) and hasattr(buffer, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
                buffer.madvise(mmap.MADV_DONTNEED, start, len(buffer) - start)
        return EventArray(self.t[: self.n], self.x[: self.n], self.y[: self.n], self.p[: self.n])


def _read_events_stream(stream, name, *, size, sensor_size, sort, progress, block_size):
    bar = _progress_bar(size, name) if progress else None
    out: _Columns | None = None
    prev_t = -np.inf
    num_backwards = 0
    width, height = _initial_sensor_size(sensor_size)
    try:
        for parsed, num_bytes, (width, height) in _parse_event_blocks(
                stream, name, sensor_size=sensor_size, block_size=block_size,
                on_bytes=bar.update if bar else None):
            if out is None:
                per_byte = parsed.num_rows / max(num_bytes, 1)
                estimate = int(size * per_byte * _CAPACITY_MARGIN) + 4096 if size else 1 << 20
                out = _Columns(max(estimate, parsed.num_rows))
            out.reserve(parsed.num_rows)
            start, stop = out.n, out.n + parsed.num_rows
            num_backwards += _store_events(parsed, [out.t, out.x, out.y, out.p], start, name, (width, height),
                                           prev_t, sort)
            out.n = stop
            if stop > start:
                prev_t = out.t[stop - 1] if not sort else max(prev_t, float(out.t[start:stop].max()))
    finally:
        if bar is not None:
            bar.close()
    if out is None or out.n == 0:
        raise InputError("no events", path=name)
    events = out.trim()
    if sort and num_backwards:
        events = _sort_events_by_time(events, name, num_backwards)
    return events, (width, height)


def _sort_events_by_time(events: EventArray, name, num_backwards: int) -> EventArray:
    """``events`` sorted stably by time (``sort=True`` of the readers), with a warning."""
    log.warning("%s: %d times went backwards; sorting %d events by time", name, num_backwards, len(events))
    order = np.argsort(events.t, kind="stable")
    columns = [events.t, events.x, events.y, events.p]
    del events
    for i in range(4):  # one column at a time: index + one new column at once
        columns[i] = columns[i][order]
    return EventArray(*columns)


def iter_events(
    path: str | os.PathLike | BinaryIO,
    *,
    sensor_size: tuple[int, int] | None = None,
    progress: bool = False,
    block_size: int = STREAM_BLOCK_SIZE,
) -> Iterator[tuple[EventArray, tuple[int, int]]]:
    """Read an ``events.txt`` incrementally: yield ``(events, (width, height))`` per block of
    lines, as soon as the block has been read, parsed and validated.

    ``path`` is an events.txt, a sequence folder or ``.zip`` (its events.txt), or an open binary
    stream, named in messages by its ``name`` (set it to ``"<stdin>"``). For a live stream (a
    pipe, stdin) pass it unbuffered, ``open(0, "rb", buffering=0, closefd=False)``, so that a
    read returns what has arrived: a block is handed on as soon as complete lines are in and
    nothing more is waiting (a consumer that falls behind gets larger blocks).

    The same grammar, validation and errors as :func:`read_events` (InputError naming the file,
    the 1-based line and the value; "no events" at the end of a stream that had none), except
    that times going backwards are always an error (sorting needs the whole file) and that
    ``sensor_size`` is the size of a stream without a ``width height`` first line: a header wins
    without a warning (compare the size yielded with the one expected). Each chunk's arrays are
    its own; memory is one block of ``block_size`` bytes besides them.

    A ROS 1 ``.bag`` is read whole first (:func:`eventpose.io.rosbag.read_bag_events`: its time
    origin needs all of it), then handed on in chunks of ``block_size // 26`` events; the bag's
    sensor size wins over ``sensor_size`` as a header does. An HDF5 file, or a sequence folder
    whose events are an events.h5 (no events.txt), is read chunk by chunk as the file is read
    (:func:`eventpose.io.hdf5.iter_hdf5_events`, chunks of ``block_size // 26`` events); its
    sensor size wins the same way.

    >>> import io
    >>> [(len(ev), size) for ev, size in iter_events(io.BytesIO(b"8 6\\n0.1 1 2 1\\n0.2 7 5 0\\n"))]
    [(2, (8, 6))]
    """
    from eventpose.io import hdf5, rosbag

    if rosbag.bag_kind(path):
        events, sensor = rosbag.read_bag_events(path, sensor_size=sensor_size, progress=progress,
                                                warn_sensor_size=False)
        step = max(block_size // 26, 1)
        for start in range(0, len(events), step):
            yield events.slice(start, start + step), sensor
        return
    h5_path = path if hdf5.is_hdf5_file(path) else hdf5.folder_events_file(path)
    if h5_path is not None:
        yield from hdf5.iter_hdf5_events(h5_path, sensor_size=sensor_size, progress=progress,
                                         chunk_events=max(block_size // 26, 1))
        return
    with _open_events_source(path) as (stream, name, size):
        bar = _progress_bar(size, name) if progress else None
        prev_t = -np.inf
        num_events = 0
        current: list = []  # the block being read and its sensor size, for the events before a bad line
        try:
            for parsed, _, sensor in _parse_event_blocks(stream, name, sensor_size=sensor_size, block_size=block_size,
                                                         on_bytes=bar.update if bar else None, eager=True,
                                                         warn_header=False, current=current):
                if parsed.num_rows == 0:
                    continue
                events = _block_events(parsed, name, sensor, prev_t)
                prev_t = events.t[-1]
                num_events += len(events)
                yield events, sensor
        except InputError as err:
            good = _events_before(*current, err, name, prev_t) if current else None
            if good is not None:
                yield good, current[1]  # a stream hands on every event before its bad line, then the error
            raise
        finally:
            if bar is not None:
                bar.close()
    if num_events == 0:
        raise InputError("no events", path=name)


def _block_events(parsed: text.ParsedBlock, name, sensor, prev_t) -> EventArray:
    """A parsed block's events in arrays of their own, validated (:func:`_store_events`)."""
    columns = [np.empty(parsed.num_rows, d) for d in (T_DTYPE, XY_DTYPE, XY_DTYPE, P_DTYPE)]
    _store_events(parsed, columns, 0, name, sensor, prev_t, False)
    return EventArray(*columns)


def _events_before(block: text.Block, sensor, err: InputError, name, prev_t) -> EventArray | None:
    """The valid events of ``block`` before its first bad line (``err`` names a bad one; an
    earlier one may turn up), or None when there are none."""
    while err.line is not None and err.line > block.first_line:
        data = bytes(block.data)
        end = 0
        for _ in range(err.line - block.first_line):  # just past the newline ending the line before
            end = data.index(b"\n", end) + 1
        try:
            parsed = text.parse_block(text.Block(block.data[:end], block.first_line, block.offset), EVENT_COLUMNS,
                                      path=name)
            return _block_events(parsed, name, sensor, prev_t) if parsed.num_rows else None
        except InputError as earlier:
            err = earlier
    return None


def _open_events_source(path):
    """:func:`_open_source` of an events file or stream, or of a sequence folder's or zip's
    events.txt."""
    if not hasattr(path, "readinto") and (Path(path).is_dir() or zips.is_zip(path)):
        source = SequenceSource.locate(path)
        if not source.has(EVENTS_FILE):
            raise InputError(f"missing {EVENTS_FILE}", path=path)
        return source.open(EVENTS_FILE)
    return _open_source(path)


def _initial_sensor_size(sensor_size) -> tuple[int, int]:
    return _check_sensor_size(sensor_size) if sensor_size is not None else (DEFAULT_WIDTH, DEFAULT_HEIGHT)


def _parse_event_blocks(stream, name, *, sensor_size, block_size, on_bytes=None, eager=False, warn_header=True,
                        current: list | None = None):
    """Yield ``(parsed block, bytes in it, (width, height))`` for each block of an events.txt
    stream, lines numbered across blocks; ``current`` is set to ``[block, (width, height)]`` (the
    block without its header) before the block is parsed. The sensor size is ``sensor_size`` (or 240 x 180) until
    the first data line, which, when it is ``width height``, sets it (and is not an event; with
    ``warn_header``, a warning says so when it differs from ``sensor_size``)."""
    width, height = _initial_sensor_size(sensor_size)
    line = 1  # the line number of the next block's first line
    header_pending = True  # no data line seen yet: the next one may be the header
    try_strict = True
    scratch = text.ParseScratch()
    for index, data in enumerate(text.iter_blocks(stream, path=name, block_size=block_size, on_bytes=on_bytes,
                                                  eager=eager)):
        block = text.Block(data, line, 0)
        if current is not None:
            current.clear()  # a bad header: no events before it in this block
        header = None
        if header_pending:
            block, header = _split_header(block, name)
            if header is not None:
                if warn_header and sensor_size is not None and tuple(header) != (width, height):
                    log.warning("%s: the header's sensor size %d x %d wins over the %d x %d asked for",
                                name, *header, width, height)
                width, height = header
        if current is not None:
            current[:] = [block, (width, height)]
        parsed = text.parse_block(block, EVENT_COLUMNS, path=name, try_strict=try_strict, scratch=scratch)
        # a stream's first block may hold only comments: the header can still come
        header_pending = header_pending and header is None and parsed.num_rows == 0
        try_strict = index == 0 or not parsed.cleaned  # a header comment alone does not stick
        line = block.first_line + parsed.num_lines
        yield parsed, len(data), (width, height)


def _store_events(parsed: text.ParsedBlock, outputs: list[np.ndarray], start: int, name, sensor_size,
                  prev_t, sort) -> int:
    """Copy a parsed block's events into ``outputs`` (t, x, y, p columns) at ``start``, validated
    (InputError at the first bad one) and with polarity 0/1 mapped to -1/+1; return how many
    times go backwards (only when ``sort``, else that is an error)."""
    width, height = sensor_size
    stop = start + parsed.num_rows
    if parsed.row_lines is None:  # fast path: dtypes are final, validate in place
        parsed.copy_into(outputs, start)
        cols = [a[start:stop] for a in outputs]
        num_backwards = _validate_events(cols, parsed, name, width, height, prev_t, sort)
    else:  # exact path: int64 / float64, validate before narrowing
        num_backwards = _validate_events(parsed.columns, parsed, name, width, height, prev_t, sort)
        parsed.copy_into(outputs, start)
    # polarity 0/1 or -1/+1 -> -1/+1
    p = outputs[3][start:stop]
    np.subtract(p, p == 0, out=p, casting="unsafe")
    return num_backwards


def _split_header(block: text.Block, name: str) -> tuple[text.Block, tuple[int, int] | None]:
    """The block without an optional ``width height`` first data line, and that size."""
    found = text.first_data_line(block.data)
    if found is None or len(found[1]) != 2:
        return block, None
    k, fields, end = found
    line = block.first_line + k
    if not all(f.isdigit() for f in fields):
        raise InputError("a first line of 2 fields must be the sensor size 'width height' in pixels",
                         path=name, line=line, value=" ".join(fields))
    header = _check_sensor_size(fields, path=name, line=line)
    return text.Block(block.data[end:], line + 1, block.offset + end), header


def _validate_events(cols, parsed: text.ParsedBlock, name, width, height, prev_t, sort) -> int:
    """Raise InputError at the first bad event of a block; return how many times go backwards
    (only when ``sort``, else that is an error too)."""
    t, x, y, p = cols
    if len(t) == 0:
        return 0

    def fail(mask_or_row, message, field):
        row = int(np.flatnonzero(mask_or_row)[0]) if isinstance(mask_or_row, np.ndarray) else mask_or_row
        line, fields = parsed.line_of_row(row)
        value = fields[field] if field < len(fields) else None
        raise InputError(message, path=name, line=line, value=value)

    lo, hi = t.min(), t.max()
    if not (np.isfinite(lo) and np.isfinite(hi)):
        fail(~np.isfinite(t), "time must be a finite number of seconds", 0)
    if x.min() < 0 or x.max() >= width:
        fail((x < 0) | (x >= width), f"pixel x (column) is outside the {width} x {height} sensor", 1)
    if y.min() < 0 or y.max() >= height:
        fail((y < 0) | (y >= height), f"pixel y (row) is outside the {width} x {height} sensor", 2)
    if p.min() < -1 or p.max() > 1:
        fail((p < -1) | (p > 1), "polarity must be 0/1 or -1/+1", 3)
    backwards = t[1:] < t[:-1]
    first_back = t[0] < prev_t
    if sort:
        return int(backwards.sum()) + int(first_back)
    if first_back:
        fail(0, f"time goes backwards from the previous event's {float(prev_t)!r} s "
                "(sort=True sorts events by time)", 0)
    if backwards.any():
        row = int(np.flatnonzero(backwards)[0]) + 1
        fail(row, f"time goes backwards from the previous event's {float(t[row - 1])!r} s "
                  "(sort=True sorts events by time)", 0)
    return 0


def _progress_bar(total, name):
    from tqdm import tqdm

    return tqdm(total=total, unit="B", unit_scale=True, unit_divisor=1024, desc=Path(name).name,
                file=sys.stderr, leave=False)


# ------------------------------------------------------------------------------ ground truth
def read_groundtruth(path: str | os.PathLike | BinaryIO) -> PoseArray:
    """Read a ``groundtruth.txt`` (``t px py pz qx qy qz qw`` per line) into a :class:`PoseArray`.

    Quaternions are normalised when their norm is within 1 % of one
    (:data:`eventpose.geometry.QUATERNION_NORM_TOLERANCE`) and canonicalised (qw >= 0), since
    mocap flips q / -q between samples. Raises InputError (file, line, value) for a bad line, a
    NaN or infinite value, a norm off by more than 1 %, times that are not strictly increasing, or
    a file with no poses.
    """
    with _open_source(path) as (stream, name, _):
        return _read_groundtruth_stream(stream, name)


def _read_groundtruth_stream(stream, name) -> PoseArray:
    parts: list[tuple[np.ndarray, text.ParsedBlock]] = []
    line = 1
    for data in text.iter_blocks(stream, path=name, block_size=4 << 20):
        parsed = text.parse_block(text.Block(data, line, 0), POSE_COLUMNS, path=name)
        line += parsed.num_lines
        table = np.column_stack(parsed.columns) if parsed.num_rows else np.zeros((0, 8))
        _validate_poses(table, parsed, name, parts[-1][0][-1, 0] if parts and len(parts[-1][0]) else None)
        parts.append((table, parsed))
    table = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 8))
    if len(table) == 0:
        raise InputError("no poses", path=name)
    q = geometry.canonicalize_quaternion(geometry.normalize_quaternion(table[:, 4:]))
    return PoseArray(np.ascontiguousarray(table[:, 0]), np.ascontiguousarray(table[:, 1:4]), np.ascontiguousarray(q))


def pose_time_problem(t: np.ndarray) -> tuple[int, str] | None:
    """The first problem of ground-truth times ``t`` (M,) s, as every ground-truth reader checks
    them: ``(row, message)`` for a time that is not finite or is past +-MAX_POSE_TIME_S (no
    difference of two times overflows then); None when all is well. (Their order is checked
    apart: it spans blocks.)"""
    bad = ~(np.abs(t) <= MAX_POSE_TIME_S)  # NaN too
    if not bad.any():
        return None
    row = int(np.flatnonzero(bad)[0])
    if not np.isfinite(t[row]):
        return row, "t must be a finite number"
    return row, f"t is past +-{MAX_POSE_TIME_S:g} s: no time in seconds"


def pose_value_problem(values: np.ndarray) -> tuple[int, int | None, str] | None:
    """The first problem of (N, 7) pose values ``px py pz qx qy qz qw``, as every ground-truth
    reader checks them: ``(row, column, message)`` for a value that is not finite or a position
    past +-MAX_POSITION_M, ``(row, None, message)`` for a quaternion whose norm is more than 1 %
    off; None when all is well."""
    finite = np.isfinite(values)
    if not finite.all():
        row, col = (int(v) for v in np.argwhere(~finite)[0])
        return row, col, f"{POSE_COLUMNS.names[col + 1]} must be a finite number"
    far = np.abs(values[:, :3]) > MAX_POSITION_M
    if far.any():
        row, col = (int(v) for v in np.argwhere(far)[0])
        return row, col, f"{POSE_COLUMNS.names[col + 1]} is past +-{MAX_POSITION_M:g} m: no position in metres"
    with np.errstate(over="ignore"):  # a huge component: an infinite norm, refused below
        norm = np.linalg.norm(values[:, 3:], axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > geometry.QUATERNION_NORM_TOLERANCE)
    if len(bad):
        row = int(bad[0])
        return row, None, f"quaternion norm {norm[row]:.6g} is off by more than {geometry.QUATERNION_NORM_TOLERANCE:.0%} from 1"
    return None


def _validate_poses(table: np.ndarray, parsed: text.ParsedBlock, name, prev_t) -> None:
    if len(table) == 0:
        return

    def fail(row, message, value_of):
        line, fields = parsed.line_of_row(int(row))
        raise InputError(message, path=name, line=line, value=value_of(fields))

    t = table[:, 0]
    time_problem = pose_time_problem(t)
    if time_problem is not None:
        fail(time_problem[0], time_problem[1], lambda f: f[0])
    problem = pose_value_problem(table[:, 1:])
    if problem is not None:
        row, col, message = problem
        fail(row, message, (lambda f: f[col + 1]) if col is not None else (lambda f: " ".join(f[4:])))
    if prev_t is not None and t[0] <= prev_t:
        fail(0, f"ground-truth times must be strictly increasing (previous pose at {prev_t!r} s)", lambda f: f[0])
    step = np.flatnonzero(t[1:] <= t[:-1])
    if len(step):
        row = int(step[0]) + 1
        fail(row, f"ground-truth times must be strictly increasing (previous pose at {float(t[row - 1])!r} s)",
             lambda f: f[0])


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


# ------------------------------------------------------------------------------- calibration
def read_calibration(path: str | os.PathLike | BinaryIO) -> Calibration:
    """Read a ``calib.txt``: one line ``fx fy cx cy [k1 [k2 [p1 [p2 [k3]]]]]`` in pixels; missing
    distortion terms are zeros. Comments and blank lines are allowed."""
    with _open_source(path) as (stream, name, _):
        raw = stream.read()
    values = None
    for k, line in enumerate(raw.split(b"\n"), start=1):
        line = line.strip()
        if not line or line.startswith(b"#"):
            continue
        if values is not None:
            raise InputError("calibration must be a single line 'fx fy cx cy k1 k2 p1 p2 k3'", path=name,
                             line=k, value=text.quote_value(line))
        fields = line.split()
        if not 4 <= len(fields) <= 9:
            raise InputError(f"calibration needs 4 to 9 numbers 'fx fy cx cy k1 k2 p1 p2 k3', got {len(fields)}",
                             path=name, line=k, value=text.quote_value(line))
        try:
            if any(b"_" in f for f in fields):
                raise ValueError(line)
            values = [float(f) for f in fields]
        except ValueError:
            raise InputError("calibration values must be numbers", path=name, line=k,
                             value=text.quote_value(line)) from None
        if not all(np.isfinite(values)):
            raise InputError("calibration values must be finite", path=name, line=k, value=text.quote_value(line))
    if values is None:
        raise InputError("no calibration line", path=name)
    distortion = tuple(values[4:]) + (0.0,) * (9 - len(values))
    return Calibration(*values[:4], distortion=distortion)


# --------------------------------------------------------------------------------- sequences
@dataclass(frozen=True)
class SequenceSource:
    """Where a sequence's files are: a folder, or a zip and the folder inside it ("" for top level).

    ``fingerprint`` (:func:`eventpose.io.cache.source_fingerprint`) is that of events.txt for a
    folder and of the zip for a zip: the cache key.
    """

    path: Path
    name: str
    zip_prefix: str | None = None  # None: a folder

    @classmethod
    def locate(cls, path: str | os.PathLike) -> "SequenceSource":
        path = Path(path)
        if path.is_dir():
            return cls(path, path.name or path.resolve().name)
        if not path.exists():
            raise InputError("no such sequence folder or .zip", path=path)
        if not zips.is_zip(path):
            raise InputError("a sequence must be a folder or a .zip of one, a ROS 1 .bag or an HDF5 file",
                             path=path)
        with zips.open_zip(path) as zf:
            names = [n for n in zf.namelist() if not n.startswith("__MACOSX/") and not n.endswith("/")]
        candidates = sorted({n[: -len(EVENTS_FILE)] for n in names
                             if n.endswith(EVENTS_FILE) and n[: -len(EVENTS_FILE)].count("/") <= 1
                             and (n == EVENTS_FILE or n.endswith("/" + EVENTS_FILE))})
        if not candidates:
            raise InputError(f"missing {EVENTS_FILE} (at the top level or in one folder)", path=path)
        if len(candidates) > 1:
            raise InputError(f"the zip holds more than one {EVENTS_FILE}", path=path,
                             value=", ".join(c + EVENTS_FILE for c in candidates))
        return cls(path, path.stem, candidates[0])

    @property
    def is_zip(self) -> bool:
        return self.zip_prefix is not None

    def display(self, member: str) -> str:
        return str(self.path / (self.zip_prefix or "") / member) if self.is_zip else str(self.path / member)

    def has(self, member: str) -> bool:
        if self.is_zip:
            with zips.open_zip(self.path) as zf:
                try:
                    zf.getinfo(self.zip_prefix + member)
                except KeyError:
                    return False
                return True
        return (self.path / member).is_file()

    @contextmanager
    def open(self, member: str) -> Iterator[tuple[BinaryIO, str, int | None]]:
        """(binary stream, name for messages, size in bytes) of one file of the sequence."""
        if not self.is_zip:
            with _open_source(self.path / member) as opened:
                yield opened
            return
        with zips.open_zip(self.path) as zf:
            name = self.zip_prefix + member
            with zips.open_member(zf, name, name=self.display(member)) as f:
                yield f, f.name, zips.member_size(zf.getinfo(name))

    def fingerprint(self) -> tuple[int, ...]:
        from eventpose.io.cache import source_fingerprint

        return source_fingerprint(self.cache_source)

    @property
    def cache_source(self) -> Path:
        """The file whose change invalidates the cache."""
        return self.path if self.is_zip else self.path / EVENTS_FILE


def read_sequence(
    path: str | os.PathLike,
    *,
    sensor_size: tuple[int, int] | None = None,
    sort: bool = False,
    use_cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
    require_groundtruth: bool = True,
    progress: bool = False,
) -> Sequence:
    """Read a sequence folder or ``.zip`` (files at its top level or inside one folder).

    Events come from the binary cache when it is fresh (see :mod:`eventpose.io.cache`; memory-
    mapped, read-only), else from events.txt, after which the cache is written. Ground truth is
    required unless ``require_groundtruth=False`` (event-only sequences, for streaming); calib.txt
    is optional. The name is the folder's name or the zip's stem. Raises InputError for a missing
    events.txt (always) or groundtruth.txt (when required) and for any bad line.

    A ROS 1 ``.bag`` is read by :func:`eventpose.io.rosbag.read_bag` with its default topics and
    time origin (the dataset's text files' zero), cached the same way. An HDF5 file is read by
    :func:`eventpose.io.hdf5.read_hdf5_sequence` (its ``poses`` dataset is the ground truth). A
    folder with an events.h5 (or events.hdf5) and no events.txt reads its events from that file
    (:func:`eventpose.io.hdf5.read_hdf5_events`); both are cached as events.txt is.
    """
    from eventpose.io import cache, hdf5, rosbag

    if rosbag.bag_kind(path):
        return rosbag.read_bag(path, sensor_size=sensor_size, sort=sort, use_cache=use_cache, cache_dir=cache_dir,
                               require_groundtruth=require_groundtruth, progress=progress)
    if hdf5.is_hdf5_file(path):
        return hdf5.read_hdf5_sequence(path, sensor_size=sensor_size, sort=sort, use_cache=use_cache,
                                       cache_dir=cache_dir, require_groundtruth=require_groundtruth,
                                       progress=progress)
    source = SequenceSource.locate(path)
    h5_events = None if source.is_zip else hdf5.folder_events_file(source.path)
    if h5_events is None and not source.has(EVENTS_FILE):
        also = "" if source.is_zip else f" (or {' or '.join(hdf5.EVENTS_FILES)})"
        raise InputError(f"missing {EVENTS_FILE}{also}", path=path)
    has_groundtruth = source.has(GROUNDTRUTH_FILE)
    if require_groundtruth and not has_groundtruth:
        raise InputError(f"missing {GROUNDTRUTH_FILE} (require_groundtruth=False reads events only)", path=path)

    options = cache.CacheOptions(sort=bool(sort), sensor_size=None if sensor_size is None else _check_sensor_size(sensor_size))
    loaded = None
    if use_cache and h5_events is None:
        loaded = cache.load_events(source.cache_source, options, cache_dir=cache_dir)
    if h5_events is not None:
        events, (width, height) = hdf5.read_hdf5_events_cached(h5_events, sensor_size=sensor_size, sort=sort,
                                                               use_cache=use_cache, cache_dir=cache_dir,
                                                               progress=progress)
    elif loaded is not None:
        events, (width, height) = loaded
    else:
        before = source.fingerprint()
        with source.open(EVENTS_FILE) as (stream, name, size):
            events, (width, height) = _read_events_stream(stream, name, size=size, sensor_size=sensor_size,
                                                          sort=sort, progress=progress,
                                                          block_size=text.DEFAULT_BLOCK_SIZE)
        if use_cache:
            if source.fingerprint() != before:
                log.warning("%s changed while it was read; not caching it", source.cache_source)
            else:
                cache.save_events(source.cache_source, events, (width, height), options,
                                  fingerprint=before, cache_dir=cache_dir)
    poses = None
    if has_groundtruth:
        with source.open(GROUNDTRUTH_FILE) as (stream, name, _):
            poses = _read_groundtruth_stream(stream, name)
    calibration = None
    if source.has(CALIBRATION_FILE):
        with source.open(CALIBRATION_FILE) as (stream, name, _):
            calibration = read_calibration(_Named(stream, name))
    return Sequence(source.name, events, poses, calibration, width, height, source.path)


class _Named:
    """A stream with a ``name`` for messages."""

    def __init__(self, stream, name) -> None:
        self._stream, self.name = stream, name

    def readinto(self, b):
        return self._stream.readinto(b)

    def read(self, n=-1):
        return self._stream.read(n)


# ------------------------------------------------------------------------------------ writing
WRITE_CHUNK_EVENTS = 1 << 20


def write_sequence(folder: str | os.PathLike, seq: Sequence, *, write_header: bool = False) -> Path:
    """Write ``seq`` in the Event Camera Dataset layout into ``folder`` (created if needed):
    events.txt (``t x y p``, t with 9 decimals, p as 0/1; a first line ``width height`` when
    ``write_header``), groundtruth.txt when it has poses, calib.txt when it has a calibration.
    Each file is written atomically (temporary file + rename). Returns the folder.

    Events are formatted in chunks of WRITE_CHUNK_EVENTS with vectorised pyarrow kernels
    (several million lines per second); memory beyond the events is one chunk's text.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ev = seq.events

    def event_pieces():
        if write_header:
            yield f"{seq.width} {seq.height}\n".encode()
        for start in range(0, len(ev), WRITE_CHUNK_EVENTS):
            stop = min(start + WRITE_CHUNK_EVENTS, len(ev))
            yield text.format_event_lines(ev.t[start:stop], ev.x[start:stop], ev.y[start:stop], ev.p[start:stop])

    text.write_atomic(folder / EVENTS_FILE, event_pieces())
    if seq.poses is not None:
        poses = seq.poses
        columns = [poses.t, *poses.position.T, *poses.quaternion.T]
        text.write_atomic(folder / GROUNDTRUTH_FILE, [text.format_float_lines(columns)])
    if seq.calibration is not None:
        c = seq.calibration
        line = " ".join(repr(float(v)) for v in (c.fx, c.fy, c.cx, c.cy, *c.distortion)) + "\n"
        text.write_atomic(folder / CALIBRATION_FILE, [line.encode()])
    return folder
