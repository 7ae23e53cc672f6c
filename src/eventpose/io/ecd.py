"""The Event Camera Dataset layout: a folder, or a ``.zip`` of one, holding

- ``events.txt``: ``t x y p`` per line (seconds, column, row, polarity 0/1 or -1/+1), optionally
  a first line ``width height`` that sets the sensor size;
- ``groundtruth.txt``: ``t px py pz qx qy qz qw`` per line (seconds, metres, unit quaternion);
- ``calib.txt`` (optional): ``fx fy cx cy k1 k2 p1 p2 k3`` (fewer distortion terms are zeros);
- anything else (images.txt, imu.txt, images/) is ignored.

Readers convert to the conventions of :mod:`eventpose.types` here, at the edge, and reject bad
input with :class:`eventpose.errors.InputError` naming the file, the 1-based line and the value.
The rules they share with the other formats (which sensor size wins, time order, the checks of
events and poses) are :mod:`eventpose.io.columns`'; the event cache is :mod:`eventpose.io.cache`'s.
Which reader a path goes to (this one, a ROS bag's, an HDF5 file's) is
:mod:`eventpose.io.sources`' to say.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
import pyarrow as pa

from eventpose.atomic import atomic_write_pieces
from eventpose.errors import InputError
from eventpose.io import cache, columns, text, zips
from eventpose.io.columns import ReadOptions
from eventpose.progress import progress_bar
from eventpose.types import Calibration, EventArray, PoseArray, Sequence

EVENTS_FILE = "events.txt"
GROUNDTRUTH_FILE = "groundtruth.txt"
CALIBRATION_FILE = "calib.txt"

_EVENT_FIELDS = ("t", "x", "y", "p")
EVENT_COLUMNS = text.ColumnSpec(_EVENT_FIELDS, (pa.float64(), pa.uint16(), pa.uint16(), pa.int8()))
POSE_COLUMNS = text.ColumnSpec(columns.POSE_FIELDS, (pa.float64(),) * 8)

#: output arrays are sized from the source size and the first block's bytes per event, times this
_CAPACITY_MARGIN = 1.15
#: the block size of :func:`iter_events`: a chunk of about 160,000 events at most
STREAM_BLOCK_SIZE = 4 << 20


# ------------------------------------------------------------------------------------ events
def read_text_events(
    path: str | os.PathLike | BinaryIO,
    options: ReadOptions = ReadOptions(),
    *,
    block_size: int = text.DEFAULT_BLOCK_SIZE,
) -> tuple[EventArray, tuple[int, int]]:
    """Read an ``events.txt`` (a file, or an open binary stream) into an :class:`EventArray` and
    the sensor size ``(width, height)``, with ``options``' ``sensor_size``, ``sort`` and
    ``progress``: :func:`eventpose.io.read_events` for text."""
    with _open_source(path) as (stream, name, size):
        return _read_events_stream(stream, name, options, size=size, block_size=block_size)


@contextmanager
def _open_source(path: str | os.PathLike | BinaryIO) -> Iterator[tuple[BinaryIO, str, int | None]]:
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


def _zip_read_as_text(path: str | os.PathLike) -> InputError:
    """The error for a zip given where a text file is read: the damage of a damaged one
    (:func:`eventpose.io.zips.open_zip`), else that it is a zip."""
    with zips.open_zip(path):
        pass
    return InputError("is a .zip, not a text file (give the .zip itself as the sequence)", path=path)


def _read_events_stream(stream: BinaryIO, name: str, options: ReadOptions, *, size: int | None,
                        block_size: int) -> tuple[EventArray, tuple[int, int]]:
    sort = options.sort
    asked = options.checked_sensor_size()
    bar = progress_bar(size, unit="B", unit_scale=True, desc=Path(name).name, enabled=options.progress)
    out: columns.EventColumns | None = None
    prev_t = -np.inf
    num_backwards = 0
    width, height = columns.choose_sensor_size(None, asked)
    try:
        for parsed, num_bytes, (width, height) in _parse_event_blocks(
                stream, name, asked=asked, block_size=block_size, on_bytes=bar.update if bar else None):
            if out is None:
                per_byte = parsed.num_rows / max(num_bytes, 1)
                estimate = int(size * per_byte * _CAPACITY_MARGIN) + 4096 if size else 1 << 20
                out = columns.EventColumns(max(estimate, parsed.num_rows))
            out.reserve(parsed.num_rows)
            start, stop = out.n, out.n + parsed.num_rows
            num_backwards += _store_events(parsed, [out.t, out.x, out.y, out.p], start, name, (width, height),
                                           prev_t, sort)
            out.n = stop
            prev_t = columns.last_time(out.t[start:stop], prev_t, sort=sort)
    finally:
        if bar is not None:
            bar.close()
    if out is None or out.n == 0:
        raise InputError("no events", path=name)
    events = out.trim()
    if sort and num_backwards:
        events = columns.sort_events_by_time(events, name, num_backwards)
    return events, (width, height)


def iter_text_events(
    path: str | os.PathLike | BinaryIO,
    options: ReadOptions = ReadOptions(),
    *,
    block_size: int = STREAM_BLOCK_SIZE,
) -> Iterator[tuple[EventArray, tuple[int, int]]]:
    """Read an ``events.txt`` (a file, a sequence folder's or zip's, an open binary stream)
    incrementally: yield ``(events, (width, height))`` per block of lines as soon as it has been
    read, parsed and validated, with ``options``' ``sensor_size`` and ``progress`` (never
    sorted): :func:`eventpose.io.iter_events` for text, which says how.

    >>> import io
    >>> [(len(ev), size) for ev, size in iter_text_events(io.BytesIO(b"8 6\\n0.1 1 2 1\\n0.2 7 5 0\\n"))]
    [(2, (8, 6))]
    """
    with _open_events_source(path) as (stream, name, size):
        asked = options.checked_sensor_size()
        bar = progress_bar(size, unit="B", unit_scale=True, desc=Path(name).name, enabled=options.progress)
        prev_t = -np.inf
        num_events = 0
        current: list = []  # the block being read and its sensor size, for the events before a bad line
        try:
            for parsed, _, sensor in _parse_event_blocks(stream, name, asked=asked, block_size=block_size,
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


def _block_events(parsed: text.ParsedBlock, name: str, sensor: tuple[int, int], prev_t: float) -> EventArray:
    """A parsed block's events in arrays of their own, validated (:func:`_store_events`)."""
    arrays = columns.empty_columns(parsed.num_rows)
    _store_events(parsed, arrays, 0, name, sensor, prev_t, False)
    return EventArray(*arrays)


def _events_before(block: text.Block, sensor: tuple[int, int], err: InputError, name: str,
                   prev_t: float) -> EventArray | None:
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


def _open_events_source(path: str | os.PathLike | BinaryIO):
    """:func:`_open_source` of an events file or stream, or of a sequence folder's or zip's
    events.txt."""
    if not hasattr(path, "readinto") and (Path(path).is_dir() or zips.is_zip(path)):
        source = SequenceSource.locate(path)
        if not source.has(EVENTS_FILE):
            raise InputError(f"missing {EVENTS_FILE}", path=path)
        return source.open(EVENTS_FILE)
    return _open_source(path)


def _parse_event_blocks(stream: BinaryIO, name: str, *, asked: tuple[int, int] | None, block_size: int,
                        on_bytes: Callable[[int], object] | None = None, eager: bool = False,
                        warn_header: bool = True, current: list | None = None
                        ) -> Iterator[tuple[text.ParsedBlock, int, tuple[int, int]]]:
    """Yield ``(parsed block, bytes in it, (width, height))`` for each block of an events.txt
    stream, lines numbered across blocks; ``current`` is set to ``[block, (width, height)]`` (the
    block without its header) before the block is parsed. The sensor size is the one ``asked``
    for (checked; None: 240 x 180) until the first data line, which, when it is ``width height``,
    sets it (and is not an event; with ``warn_header``, a warning says so when it differs from
    ``asked``: :func:`eventpose.io.columns.choose_sensor_size`)."""
    width, height = columns.choose_sensor_size(None, asked)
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
                width, height = columns.choose_sensor_size(header, asked, name=name, whose="the header's",
                                                           warn=warn_header)
        if current is not None:
            current[:] = [block, (width, height)]
        parsed = text.parse_block(block, EVENT_COLUMNS, path=name, try_strict=try_strict, scratch=scratch)
        # a stream's first block may hold only comments: the header can still come
        header_pending = header_pending and header is None and parsed.num_rows == 0
        try_strict = index == 0 or not parsed.cleaned  # a header comment alone does not stick
        line = block.first_line + parsed.num_lines
        yield parsed, len(data), (width, height)


def _store_events(parsed: text.ParsedBlock, outputs: list[np.ndarray], start: int, name: str,
                  sensor_size: tuple[int, int], prev_t: float, sort: bool) -> int:
    """Copy a parsed block's events into ``outputs`` (t, x, y, p columns) at ``start``, validated
    (InputError at the first bad one) and with polarity 0/1 mapped to -1/+1; return how many
    times go backwards (only when ``sort``, else that is an error)."""
    stop = start + parsed.num_rows
    if parsed.row_lines is None:  # fast path: dtypes are final, validate in place
        parsed.copy_into(outputs, start)
        cols = [a[start:stop] for a in outputs]
        num_backwards = _validate_events(cols, parsed, name, sensor_size, prev_t, sort)
    else:  # exact path: int64 / float64, validate before narrowing
        num_backwards = _validate_events(parsed.columns, parsed, name, sensor_size, prev_t, sort)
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
    header = columns.check_sensor_size(fields, path=name, line=line)
    return text.Block(block.data[end:], line + 1, block.offset + end), header


def _validate_events(cols: list[np.ndarray], parsed: text.ParsedBlock, name: str, sensor_size: tuple[int, int],
                     prev_t: float, sort: bool) -> int:
    """Raise InputError at the first bad event of a block (the rules of
    :mod:`eventpose.io.columns`, at its line and quoting its field); return how many times go
    backwards (only when ``sort``, else that is an error too)."""
    t, x, y, p = cols
    if len(t) == 0:
        return 0

    def fail(row, field, message):
        line, fields = parsed.line_of_row(row)
        k = _EVENT_FIELDS.index(field)
        raise InputError(message, path=name, line=line, value=fields[k] if k < len(fields) else None)

    lo, hi = t.min(), t.max()
    if not (np.isfinite(lo) and np.isfinite(hi)):
        fail(int(np.flatnonzero(~np.isfinite(t))[0]), "t", "time must be a finite number of seconds")
    columns.check_pixels(x, "x", sensor_size, fail)
    columns.check_pixels(y, "y", sensor_size, fail)
    columns.check_polarity(p, fail)
    return columns.check_time_order(t, prev_t, sort=sort, fail=fail)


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


def _read_groundtruth_stream(stream: BinaryIO, name: str) -> PoseArray:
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
    return columns.canonical_poses(table[:, 0], table[:, 1:4], table[:, 4:])


def _validate_poses(table: np.ndarray, parsed: text.ParsedBlock, name: str, prev_t: float | None) -> None:
    """:func:`eventpose.io.columns.check_poses` of a block's (N, 8) table, at its lines."""
    if len(table) == 0:
        return

    def fail(row, field, message):
        line, fields = parsed.line_of_row(int(row))
        value = " ".join(fields[4:]) if field is None else fields[columns.POSE_FIELDS.index(field)]
        raise InputError(message, path=name, line=line, value=value)

    columns.check_poses(table[:, 0], table[:, 1:], fail, prev_t=prev_t)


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

    ``cache_source`` is events.txt for a folder and the zip for a zip: the file whose
    fingerprint (:func:`eventpose.io.cache.source_fingerprint`) keys the cache.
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

    @property
    def cache_source(self) -> Path:
        """The file whose change invalidates the cache (its fingerprint is the key)."""
        return self.path if self.is_zip else self.path / EVENTS_FILE


def is_sequence_folder(path: str | os.PathLike | BinaryIO) -> bool:
    """Whether ``path`` is a folder holding an events.txt (a sequence folder, whatever else is
    in it); False for streams."""
    if hasattr(path, "readinto") or hasattr(path, "read"):
        return False
    return Path(path).is_dir() and (Path(path) / EVENTS_FILE).exists()


def read_ecd_sequence(
    path: str | os.PathLike,
    options: ReadOptions = ReadOptions(),
    *,
    events: Callable[[], tuple[EventArray, tuple[int, int]]] | None = None,
    other_event_files: tuple[str, ...] = (),
) -> Sequence:
    """Read a sequence folder or ``.zip`` (files at its top level or inside one folder) with
    ``options`` (:class:`~eventpose.io.columns.ReadOptions`).

    Events come from the binary cache when it is fresh (see :mod:`eventpose.io.cache`; memory-
    mapped, read-only), else from events.txt, after which the cache is written; ``events``, when
    given, reads them instead (a folder whose events are in another format; it names the
    ``other_event_files`` a folder may hold instead of events.txt, for the message when there
    is none). Ground truth is required unless ``require_groundtruth=False``; calib.txt is
    optional. The name is the folder's name or the zip's stem. Raises InputError for a missing
    events.txt (always) or groundtruth.txt (when required) and for any bad line.
    """
    source = SequenceSource.locate(path)
    if events is None and not source.has(EVENTS_FILE):
        also = "" if source.is_zip or not other_event_files else f" (or {' or '.join(other_event_files)})"
        raise InputError(f"missing {EVENTS_FILE}{also}", path=path)
    has_groundtruth = source.has(GROUNDTRUTH_FILE)
    if options.require_groundtruth and not has_groundtruth:
        raise InputError(f"missing {GROUNDTRUTH_FILE} ({columns.GROUNDTRUTH_HINT})", path=path)
    key = cache.CacheOptions(sort=bool(options.sort), sensor_size=options.checked_sensor_size())
    if events is not None:
        found, (width, height) = events()
    else:
        def read() -> cache.CacheEntry:
            with source.open(EVENTS_FILE) as (stream, name, size):
                return cache.CacheEntry(*_read_events_stream(stream, name, options, size=size,
                                                             block_size=text.DEFAULT_BLOCK_SIZE))

        entry = cache.read_through(source.cache_source, key, read, use_cache=options.use_cache,
                                   cache_dir=options.cache_dir)
        found, (width, height) = entry.events, entry.sensor_size
    poses = None
    if has_groundtruth:
        with source.open(GROUNDTRUTH_FILE) as (stream, name, _):
            poses = _read_groundtruth_stream(stream, name)
    calibration = None
    if source.has(CALIBRATION_FILE):
        with source.open(CALIBRATION_FILE) as (stream, name, _):
            calibration = read_calibration(_Named(stream, name))
    return Sequence(source.name, found, poses, calibration, width, height, source.path)


class _Named:
    """A stream with a ``name`` for messages."""

    def __init__(self, stream: BinaryIO, name: str) -> None:
        self._stream, self.name = stream, name

    def readinto(self, b: bytearray | memoryview) -> int:
        return self._stream.readinto(b)

    def read(self, n: int = -1) -> bytes:
        return self._stream.read(n)


# ------------------------------------------------------------------------------------ writing
WRITE_CHUNK_EVENTS = 1 << 20


def format_pose_lines(poses: PoseArray) -> bytes:
    """Poses as groundtruth.txt lines, ``t px py pz qx qy qz qw``: t (s) with 9 decimals, the
    rest in the shortest form that reads back exactly. The one writer of the pose format (the
    dataset's ground truth, evaluate's predictions, relocalize's stream).

    >>> format_pose_lines(PoseArray.from_array(np.array([0.5]), np.array([[1.0, 2, 3, 0, 0, 0, 1]])))
    b'0.500000000 1.0 2.0 3.0 0.0 0.0 0.0 1.0\\n'
    """
    return text.format_float_lines([poses.t, *poses.position.T, *poses.quaternion.T])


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

    atomic_write_pieces(folder / EVENTS_FILE, event_pieces())
    if seq.poses is not None:
        atomic_write_pieces(folder / GROUNDTRUTH_FILE, [format_pose_lines(seq.poses)])
    if seq.calibration is not None:
        c = seq.calibration
        line = " ".join(repr(float(v)) for v in (c.fx, c.fy, c.cx, c.cy, *c.distortion)) + "\n"
        atomic_write_pieces(folder / CALIBRATION_FILE, [line.encode()])
    return folder
