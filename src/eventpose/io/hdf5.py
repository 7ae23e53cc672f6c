"""HDF5 event files: the layouts researchers keep large recordings in, read in chunks with h5py,
and a writer to convert a sequence into one.

Layouts, detected from the file's structure (the first that fits, in this order):

- **columns**: 1-D datasets ``t``, ``x``, ``y``, ``p`` of one length in a group ``events``
  (DSEC's ``events/t`` ... with ``t_offset`` beside them; ``xs``/``ys``/``ts``/``ps`` as event_utils
  writes them are taken too), in ``CD/events``, or at the root;
- **compound**: a dataset ``events`` or ``CD/events`` of records with fields ``x``, ``y``, ``p``
  and ``t`` in any order (Prophesee's layout; their files are compressed with the ECF codec,
  which h5py reads only once Prophesee's ``hdf5_ecf`` plugin is on ``HDF5_PLUGIN_PATH``);
- **table**: a dataset ``events`` of shape (N, 4) whose attribute ``columns`` names the order of
  its columns (``"t x y p"``, events.txt's, or any other order of the four letters): without it
  the order is not guessed, it is an error that says how to name it;
- **MVSEC**: ``davis/left/events`` (else ``davis/right/events``), (N, 4) float64 ``x y t p`` (not
  events.txt's order: recognised from where it is), times in seconds as recorded, polarity -1/+1;
  the sensor is MVSEC's DAVIS 346, 346 x 260, unless ``sensor_size`` says otherwise;
- **M3ED**: ``prophesee/left`` (else ``prophesee/right``) columns ``x``, ``y`` uint16, ``t`` int64
  microseconds, ``p`` int8 0/1, recognised by that place together with the group's
  ``ms_map_idx`` (a group there without it is an error, not a guess); the sensor is
  ``prophesee/left/calib/resolution`` (width, height) when the file has it, else the EVK4's
  1280 x 720; the calibration is ``calib/intrinsics`` (fx fy cx cy) with ``distortion_coeffs``.

Times: a float ``t`` is in seconds, an integer one in microseconds (DSEC's and Prophesee's unit),
unless the dataset (or, for columns, their group) has an attribute ``units`` or ``time_unit``
(``s``, ``ms``, ``us``, ``ns``). A scalar ``t_offset`` (a dataset or attribute of the events'
group or of the root, in the same unit) is added first, as DSEC needs. Integers are added as
integers and divided once, so a time in whole ns or µs becomes the float64 nearest to it, the same
as the events.txt of those times with 9 decimals gives.

Sensor size: the attributes ``width`` and ``height``, or ``sensor_resolution`` (height, width,
as event_utils writes it), of the events' group or dataset or of a group above it up to the root;
else ``sensor_size``; else 240 x 180 (DAVIS240C, see DESIGN.md). DSEC files record none (their
sensor is 640 x 480): pass it (``--sensor-size 640 480``).

A file may also hold a sequence's ground truth, ``poses`` (M, 8) float ``t px py pz qx qy qz qw``
(seconds on the events' clock, metres, unit quaternion), validated as groundtruth.txt is, and
``calibration`` (4 to 9 floats ``fx fy cx cy k1 k2 p1 p2 k3``), as :func:`write_hdf5_events`
writes them; or MVSEC's ground truth (its ``*_gt.hdf5``): ``davis/left/pose`` (M, 4, 4) camera
poses as homogeneous matrices and ``davis/left/pose_ts`` (M,) seconds, each rotation checked
(orthonormal within 1 %, determinant +1, last row 0 0 0 1). :func:`read_hdf5_poses` reads
either alone (for ``--groundtruth``), or M3ED's (its ``*_pose_gt.h5`` or ``*_depth_gt.h5``):
``Cn_T_C0`` (M, 4, 4), the transform from the first camera frame C0 to the camera at ``ts``
(M,) int64 microseconds, on the events' clock; the pose is its inverse ``C0_T_Cn`` (the camera
in C0, as groundtruth.txt's camera-in-world), each checked as MVSEC's.

M3ED's layout follows its published build code (github.com/daniilidis-group/m3ed, commit
df739f2 of March 2025: ``build_system/bag_processing/rosbag2hdf5.py`` writes the events and
``ms_map_idx``, ``build_system/lidar_depth/fasterlio_gt.py`` the ``Cn_T_C0``/``ts`` pose file),
not a downloaded M3ED file: what a real file holds beyond that code (NaN poses where the lidar
odometry has none, calibration keys other than kalibr's, files of another version) is not
verified here. Its ``gt2evo.py`` writes the rotation of ``Cn_T_C0`` beside the translation of its
inverse; eventpose takes both from the inverse, one rigid transform.

Reading needs h5py (the ``formats`` extra, ``pip install 'eventpose[formats]'``), imported only when an HDF5
file is read. As sequences (an HDF5 file, or a folder's events.h5) the events are cached like
events.txt's (:mod:`eventpose.io.cache`): reading 20 M events took 0.25 s uncompressed and 0.8 s
with lzf (parsing their events.txt 0.85 s), reopening the cache 1 ms.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eventpose import geometry
from eventpose.atomic import atomic_path
from eventpose.errors import InputError, one_line, require_extra
from eventpose.io import cache, columns
from eventpose.io.columns import ReadOptions
from eventpose.progress import progress_bar
from eventpose.types import Calibration, EventArray, PoseArray, Sequence

log = logging.getLogger(__name__)

HDF5_SUFFIXES = (".h5", ".hdf5", ".he5", ".hdf")
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: the names a sequence folder's HDF5 events file may have (used when it has no events.txt)
EVENTS_FILES = ("events.h5", "events.hdf5")
POSES_DATASET = "poses"
CALIBRATION_DATASET = "calibration"

#: events read per h5py call by :func:`read_hdf5_events` (about 60 MB of raw columns)
READ_CHUNK_EVENTS = 1 << 22
#: rows of an (N, 4) table (MVSEC's) read per h5py call (8 MiB of float64), and checked at a time
#: (1 MiB: each column's passes find the rows still in the CPU's cache, where passes over a
#: whole chunk's strided columns went to memory each time)
TABLE_READ_EVENTS = 1 << 18
TABLE_BLOCK_EVENTS = 1 << 15
#: events per HDF5 chunk written by :func:`write_hdf5_events`
WRITE_CHUNK_EVENTS = 1 << 18
COMPRESSIONS = ("lzf", "gzip", "none")
DEFAULT_COMPRESSION = "lzf"

#: where the events may be, in the order they are looked for
EVENT_LOCATIONS = ("events", "CD/events", "/", "davis/left/events", "davis/right/events", "prophesee/left",
                   "prophesee/right")
#: MVSEC's event tables: where they are, their column order, the sensor (DAVIS 346)
MVSEC_LOCATIONS = ("davis/left/events", "davis/right/events")
MVSEC_COLUMNS = {"x": 0, "y": 1, "t": 2, "p": 3}
MVSEC_SENSOR_SIZE = (346, 260)
#: MVSEC's ground truth: camera poses (M, 4, 4) and their times (M,)
MVSEC_POSES = ("davis/left/pose", "davis/left/pose_ts")
#: M3ED's event groups, the index that marks them, its sensor (Prophesee EVK4 HD) and calibration
M3ED_LOCATIONS = ("prophesee/left", "prophesee/right")
M3ED_INDEX = "ms_map_idx"
M3ED_SENSOR_SIZE = (1280, 720)
M3ED_CALIBRATION = "calib"
#: M3ED's ground truth: C0 -> Cn transforms (M, 4, 4) and their times (M,) in microseconds
M3ED_POSES = ("Cn_T_C0", "ts")
#: how :func:`write_hdf5_events` stores times: "us" (DSEC's whole microseconds, rounded) or "exact"
WRITE_TIME_UNITS = ("us", "exact")
#: the attribute of an (N, 4) table that names its columns' order
TABLE_COLUMNS_ATTRIBUTE = "columns"
#: the names each column may have
COLUMN_NAMES = {
    "t": ("t", "ts", "timestamp", "timestamps"),
    "x": ("x", "xs"),
    "y": ("y", "ys"),
    "p": ("p", "ps", "polarity", "polarities"),
}
#: unit names -> units per second
TIME_UNITS = {
    "s": 1, "sec": 1, "second": 1, "seconds": 1,
    "ms": 1_000, "msec": 1_000, "millisecond": 1_000, "milliseconds": 1_000,
    "us": 1_000_000, "µs": 1_000_000, "usec": 1_000_000, "microsecond": 1_000_000, "microseconds": 1_000_000,
    "ns": 1_000_000_000, "nsec": 1_000_000_000, "nanosecond": 1_000_000_000, "nanoseconds": 1_000_000_000,
}
UNIT_ATTRIBUTES = ("units", "time_unit", "unit")
#: a file written holds at most this many ms_to_idx entries an event (plus a million): a longer
#: span is absurd times (a stamp in microseconds among seconds), not a recording
MAX_MS_INDEX_FACTOR = 64
_CACHE_VERSION = "hdf5-1"
_UNIT_NAMES = {1: "s", 1_000: "ms", 1_000_000: "us", 1_000_000_000: "ns"}


# ------------------------------------------------------------------------------------ public
def is_hdf5_file(path: str | os.PathLike | object) -> bool:
    """True for a path ending in .h5, .hdf5, .he5 or .hdf (whether or not it exists: reading it
    says what is wrong) and for a regular file that starts with the HDF5 signature. Streams,
    pipes and folders are never HDF5 files (nothing is read from them)."""
    if hasattr(path, "readinto") or hasattr(path, "read"):
        return False
    p = Path(path)
    if p.suffix.lower() in HDF5_SUFFIXES:
        return not p.is_dir()
    if not p.is_file():
        return False
    try:
        with open(p, "rb") as f:
            return f.read(len(HDF5_SIGNATURE)) == HDF5_SIGNATURE
    except OSError:
        return False


def read_hdf5_events(
    path: str | os.PathLike,
    *,
    sensor_size: tuple[int, int] | None = None,
    sort: bool = False,
    progress: bool = False,
    warn_sensor_size: bool = True,
) -> tuple[EventArray, tuple[int, int]]:
    """Read an HDF5 event file (any layout of the module doc) into an :class:`EventArray` (``t``
    float64 s, ``x``/``y`` uint16, ``p`` int8 ±1) and the sensor size ``(width, height)``.

    The sensor size is the file's (attributes), else ``sensor_size``, else 240 x 180; the file's
    wins over ``sensor_size`` with a warning unless ``warn_sensor_size=False``. Polarity may be
    bool, 0/1 or -1/+1. Times must not go backwards unless ``sort=True`` (a stable sort by time).
    ``progress`` shows a bar of the events read on stderr.

    Memory: the returned arrays (13 bytes per event) plus one chunk of READ_CHUNK_EVENTS raw
    events; no Python loop per event.

    Raises InputError naming the file, the dataset and the 0-based index of the first bad event
    with its value (``events/p[1234]: polarity must be 0/1 or -1/+1 (2)``): a polarity other than
    those, a time that is NaN or infinite or goes backwards, a pixel outside the sensor or not a
    whole number; also for a file that is missing, not HDF5, has no events in a known layout (the
    message lists its datasets) or none at all, a time unit it does not know, data compressed with
    a filter that is not installed, or h5py missing.

    >>> events, (width, height) = read_hdf5_events("zurich_city_04_a/events.h5",
    ...                                            sensor_size=(640, 480))  # doctest: +SKIP
    """
    h5py = _import_h5py(path)
    with _open_file(h5py, path) as f:
        return _read_all_events(f, path, ReadOptions(sensor_size=sensor_size, sort=sort, progress=progress),
                                warn_sensor_size=warn_sensor_size)


def _read_all_events(f, path: str | os.PathLike, options: ReadOptions, *, warn_sensor_size: bool) -> tuple[EventArray, tuple[int, int]]:
    sort = options.sort
    source = _find_events(f, path)
    reader = _ChunkReader(source, options.sensor_size, sort=sort, warn=warn_sensor_size)
    out = columns.EventColumns(source.num_events)
    bar = progress_bar(source.num_events, unit="ev", unit_scale=True, desc=Path(path).name, enabled=options.progress)
    try:
        for start in range(0, source.num_events, READ_CHUNK_EVENTS):
            stop = min(start + READ_CHUNK_EVENTS, source.num_events)
            reader.store(start, stop, [out.t, out.x, out.y, out.p], start)
            out.n = stop
            if bar is not None:
                bar.update(stop - start)
    finally:
        if bar is not None:
            bar.close()
    events = out.trim()
    if sort and reader.num_backwards:
        events = columns.sort_events_by_time(events, str(path), reader.num_backwards)
    return events, reader.sensor_size


def iter_hdf5_events(
    path: str | os.PathLike,
    *,
    sensor_size: tuple[int, int] | None = None,
    progress: bool = False,
    chunk_events: int = 1 << 17,
) -> Iterator[tuple[EventArray, tuple[int, int]]]:
    """Yield ``(events, (width, height))`` chunks of ``chunk_events`` events of an HDF5 event
    file as they are read: the same layouts, conversions, validation and errors as
    :func:`read_hdf5_events`, except that times going backwards are always an error and that the
    file's sensor size wins over ``sensor_size`` silently. Each chunk's arrays are its own."""
    if int(chunk_events) != chunk_events or chunk_events < 1:
        raise ValueError(f"chunk_events must be a positive integer ({chunk_events})")
    h5py = _import_h5py(path)
    with _open_file(h5py, path) as f:
        source = _find_events(f, path)
        reader = _ChunkReader(source, sensor_size, sort=False, warn=False)
        size = reader.sensor_size
        bar = progress_bar(source.num_events, unit="ev", unit_scale=True, desc=Path(path).name, enabled=progress)
        try:
            for start in range(0, source.num_events, int(chunk_events)):
                stop = min(start + int(chunk_events), source.num_events)
                arrays = columns.empty_columns(stop - start)
                reader.store(start, stop, arrays, 0)
                if bar is not None:
                    bar.update(stop - start)
                yield EventArray(*arrays), size
        finally:
            if bar is not None:
                bar.close()


def read_hdf5_sequence(path: str | os.PathLike, options: ReadOptions = ReadOptions()) -> Sequence:
    """An HDF5 file as a :class:`Sequence` named by its stem, read with ``options``
    (:class:`~eventpose.io.columns.ReadOptions`): its events (as :func:`read_hdf5_events` reads
    them, cached as a sequence folder's are: :func:`read_hdf5_events_cached`), its ``poses``
    dataset as the ground truth (normalised, canonical quaternions; InputError when there is
    none and ``require_groundtruth``), its ``calibration`` dataset."""
    h5py = _import_h5py(path)
    with _open_file(h5py, path) as f:
        poses = _read_poses(f, path)
        if poses is None and options.require_groundtruth:
            raise InputError(f"no ground truth: no dataset {POSES_DATASET} (M, 8) 't px py pz qx qy qz qw' "
                             f"({columns.GROUNDTRUTH_HINT}; MVSEC keeps its poses in its *_gt.hdf5, M3ED in its "
                             "*_pose_gt.h5)", path=path)
        calibration = _read_calibration(f, path)
    events, (width, height) = read_hdf5_events_cached(path, options)
    return Sequence(Path(path).stem, events, poses, calibration, width, height, Path(path))


@dataclass(frozen=True)
class _Hdf5CacheOptions(cache.CacheOptions):
    """The cache key of an HDF5 file's events: :class:`~eventpose.io.cache.CacheOptions`' plus the
    file's name (HDF5 files, and a folder's events.txt, share their folder's cache folder)."""

    file_name: str = ""

    @property
    def key(self) -> str:
        return f"{cache.key_part(self.file_name)}-{super().key}-{_CACHE_VERSION}"


def read_hdf5_events_cached(
    path: str | os.PathLike,
    options: ReadOptions = ReadOptions(),
) -> tuple[EventArray, tuple[int, int]]:
    """:func:`read_hdf5_events` through the event cache (:func:`eventpose.io.cache.read_through`,
    keyed by the file's fingerprint, its name and ``sort``/``sensor_size``; ``use_cache``,
    ``cache_dir`` of ``options``), as sequences read them: reopening memory-maps the columns in
    a millisecond, where reading 20 M events takes 0.25 s (uncompressed) to 0.8 s (lzf)."""
    path = Path(path)
    key = _Hdf5CacheOptions(sort=bool(options.sort), sensor_size=options.checked_sensor_size(), file_name=path.name)

    def read() -> cache.CacheEntry:
        return cache.CacheEntry(*read_hdf5_events(path, sensor_size=options.sensor_size, sort=options.sort,
                                                  progress=options.progress))

    entry = cache.read_through(path, key, read, use_cache=options.use_cache, cache_dir=options.cache_dir)
    return entry.events, entry.sensor_size


def write_hdf5_events(
    path: str | os.PathLike,
    events: EventArray,
    sensor_size: tuple[int, int],
    *,
    poses: PoseArray | None = None,
    calibration: Calibration | None = None,
    compression: str = DEFAULT_COMPRESSION,
    progress: bool = False,
    time_unit: str = "us",
) -> Path:
    """Write ``events`` into an HDF5 file in DSEC's layout, atomically (temporary file + rename):

    - ``events/t`` int64 from ``t_offset`` (int64, root). With ``time_unit`` "us" (the default)
      in whole microseconds, DSEC's unit, which its readers assume (they ignore ``units``): times
      finer than a microsecond are rounded to the nearest (a recording's are whole microseconds
      already; a simulation's are not). With "exact": whole microseconds when every time is one,
      else nanoseconds when every time is one, else ``events/t`` is float64 seconds, so reading
      the file gives back exactly the same float64 times. The ``units`` attribute (``us``,
      ``ns``, ``s``) says which.
    - ``events/x``, ``events/y`` uint16, ``events/p`` uint8 0/1;
    - ``ms_to_idx`` uint64 (integer times): entry k is the index of the first event at or after
      k ms from ``t_offset``, as DSEC has it;
    - root attributes ``width`` and ``height`` (``sensor_size`` = (width, height));
    - ``poses`` (M, 8) and ``calibration`` (9,) float64 when given (see the module doc).

    Columns are chunked (WRITE_CHUNK_EVENTS events) and compressed with ``compression``, each
    with the shuffle filter: ``lzf`` (the default: 4.9 bytes per event for 20 M events of random
    pixels, against none's 13 and events.txt's 22, read at about 25 M events/s), ``gzip`` (level
    1: a little smaller, half as fast to write) or ``none`` (read at about 80 M events/s).
    Raises InputError for events outside the sensor, ValueError for an unknown compression. Returns the path.
    """
    h5py = _import_h5py(path)
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
    width, height = columns.check_sensor_size(sensor_size)
    n = len(events)
    x_max, y_max = (int(events.x.max()), int(events.y.max())) if n else (0, 0)
    if x_max >= width or y_max >= height:
        raise InputError(f"events up to pixel ({x_max}, {y_max}) do not fit the {width} x {height} sensor")
    if time_unit not in WRITE_TIME_UNITS:
        raise ValueError(f"time_unit must be one of {', '.join(WRITE_TIME_UNITS)}, got {time_unit!r}")
    per_second, offset = _time_encoding(events.t)
    if time_unit == "us" and per_second != 1_000_000:
        if n and not max(-float(events.t.min()), float(events.t.max())) * 1e6 < 2.0 ** 53:
            raise InputError(f"event times up to {max(-float(events.t.min()), float(events.t.max())):.6g} s do not fit "
                             "whole microseconds in an int64 exactly; use time_unit 'exact' (--time-unit exact)")
        per_second, offset = 1_000_000, int(_to_ticks(events.t[:1], 1_000_000)[0]) if n else 0
    unit = _UNIT_NAMES[per_second or 1]
    filters = {"lzf": {"compression": "lzf", "shuffle": True},
               "gzip": {"compression": "gzip", "compression_opts": 1, "shuffle": True},
               "none": {}}[compression]
    chunk = min(WRITE_CHUNK_EVENTS, max(n, 1))
    if per_second is not None and n and (float(events.t[-1]) - float(events.t[0])) * 1000 > MAX_MS_INDEX_FACTOR * n + 1e6:
        raise InputError(f"events of {n} span {float(events.t[-1]) - float(events.t[0]):.6g} s "
                         f"(from {float(events.t[0])!r} to {float(events.t[-1])!r}): their ms_to_idx would need more "
                         f"than {MAX_MS_INDEX_FACTOR} entries an event; are the times in seconds?")
    ms_index = _MsIndex(events.t, per_second, offset) if per_second is not None else None
    bar = progress_bar(n, unit="ev", unit_scale=True, desc=Path(path).name, enabled=progress)
    try:
        with atomic_path(path) as tmp, _RoomCheckedFile(tmp) as sink, h5py.File(sink, "w") as f:
            f.attrs["width"] = width
            f.attrs["height"] = height
            f.attrs["created_by"] = "eventpose"
            group = f.create_group("events")
            t_dtype = np.float64 if per_second is None else np.int64
            datasets = {name: group.create_dataset(name, shape=(n,), dtype=dtype, chunks=(chunk,), **filters)
                        for name, dtype in (("t", t_dtype), ("x", np.uint16), ("y", np.uint16), ("p", np.uint8))}
            datasets["t"].attrs["units"] = unit
            f.create_dataset("t_offset", data=np.int64(offset))
            for start in range(0, n, WRITE_CHUNK_EVENTS):
                stop = min(start + WRITE_CHUNK_EVENTS, n)
                t = events.t[start:stop]
                if per_second is not None:
                    t = _to_ticks(t, per_second) - offset
                    ms_index.add(t, start)
                datasets["t"][start:stop] = t
                datasets["x"][start:stop] = events.x[start:stop]
                datasets["y"][start:stop] = events.y[start:stop]
                datasets["p"][start:stop] = (events.p[start:stop] > 0).view(np.uint8)
                if bar is not None:
                    bar.update(stop - start)
            if ms_index is not None:
                f.create_dataset("ms_to_idx", data=ms_index.finish(n))
            if poses is not None:
                table = np.column_stack([poses.t, poses.position, poses.quaternion]).astype(np.float64)
                f.create_dataset(POSES_DATASET, data=table).attrs["columns"] = "t px py pz qx qy qz qw"
            if calibration is not None:
                c = calibration
                f.create_dataset(CALIBRATION_DATASET, data=np.array([c.fx, c.fy, c.cx, c.cy, *c.distortion],
                                                                    dtype=np.float64))
    finally:
        if bar is not None:
            bar.close()
    return Path(path)


class _RoomCheckedFile:
    """The file HDF5 writes into, through h5py's file-object driver, that takes a full disk in
    its stride: the first write that finds no room (ENOSPC, EFBIG past ``ulimit -f``, EDQUOT)
    is kept, later writes are dropped and reads of what was not written give zeros, so HDF5
    finishes and closes without seeing the failure; leaving the ``with`` then raises that
    OSError, naming the file, and :func:`~eventpose.atomic.atomic_path` says there was no room
    and removes the temporary file. (Told of a failed write, HDF5 1.14 leaves its objects half
    closed, and freeing them later crashes the process: SIGSEGV or SIGBUS.)"""

    def __init__(self, path: Path) -> None:
        self._path = path
        self._file = open(path, "w+b", buffering=0)  # closed by __exit__
        self.failed: OSError | None = None

    def __enter__(self) -> _RoomCheckedFile:
        return self

    def __exit__(self, kind, value, tb) -> None:
        self._file.close()
        if self.failed is not None:
            err = self.failed
            raise OSError(err.errno, err.strerror, str(self._path)) from err

    def _room(self, call, *args):
        try:
            return call(*args)
        except OSError as err:
            from eventpose.atomic import FULL_ERRNOS

            if err.errno not in FULL_ERRNOS:
                raise
            self.failed = err
            return None

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while self.failed is None and done < len(view):
            written = self._room(self._file.write, view[done:])
            done += written or 0
        return len(view)

    def readinto(self, buffer) -> int:
        view = memoryview(buffer).cast("B")
        n = self._file.readinto(view) or 0
        if self.failed is not None:
            view[n:] = bytes(len(view) - n)
            return len(view)
        return n

    def read(self, size: int = -1) -> bytes:
        if size is None or size < 0:
            return self._file.read()
        buffer = bytearray(size)
        return bytes(buffer[: self.readinto(buffer)])

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return self._file.seek(offset, whence)

    def tell(self) -> int:
        return self._file.tell()

    def truncate(self, size: int | None = None) -> int:
        if self.failed is None:
            self._room(self._file.truncate, size)
        return self._file.tell() if size is None else size

    def flush(self) -> None:
        if self.failed is None:
            self._room(self._file.flush)


# ---------------------------------------------------------------------------- opening, layout
def events_time_unit(path: str | os.PathLike) -> str:
    """The unit the times of an HDF5 event file are in, as :func:`read_hdf5_events` takes them
    (``s``, ``ms``, ``us`` or ``ns``; see the module doc)."""
    h5py = _import_h5py(path)
    with _open_file(h5py, path) as f:
        return _UNIT_NAMES[_find_events(f, path).per_second]


def _import_h5py(path: str | os.PathLike):
    return require_extra("h5py", "formats", "reading HDF5 files", path=path)


@contextmanager
def _open_file(h5py, path):
    """``h5py.File(path, "r")``, with one-line InputErrors for what can go wrong opening it."""
    path = Path(path)
    if path.is_dir():
        raise InputError("is a folder, not an HDF5 file", path=path)
    if not path.exists():
        raise InputError("no such file", path=path)
    if not h5py.is_hdf5(path):
        raise InputError("not an HDF5 file (no HDF5 signature)", path=path)
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise InputError(f"cannot open the HDF5 file ({one_line(err)})", path=path) from None
    with f:
        yield f


@dataclass
class _EventSource:
    """Where a file's events are: ``kind`` "columns" (one dataset per field), "compound" (one
    dataset of records) or "table" (one (N, 4) dataset); ``fields`` maps t/x/y/p to the column's
    dataset (columns), record field name (compound) or column index (table)."""

    path: Path
    kind: str
    obj: object  # the group (columns) or dataset
    fields: dict
    num_events: int
    per_second: int  # time units per second
    t_offset: int | float
    default_size: tuple[int, int] | None = None  # the layout's sensor when the file records none (MVSEC's)
    recorded_size: tuple[int, int] | None = None  # a size the layout records outside attributes (M3ED's)

    def dataset(self, field):
        return self.obj[self.fields[field]] if self.kind == "columns" else self.obj

    def where(self, field: str, index: int) -> str:
        """``events/p[12]``, ``CD/events[12].p``, ``events[12, 3]``: for messages."""
        if self.kind == "columns":
            return f"{_name(self.dataset(field))}[{index}]"
        if self.kind == "compound":
            return f"{_name(self.obj)}[{index}].{self.fields[field]}"
        return f"{_name(self.obj)}[{index}, {self.fields[field]}]"


def _name(obj) -> str:
    return obj.name.lstrip("/") or "/"


def _find_events(f, path) -> _EventSource:
    h5py = sys.modules["h5py"]
    for location in EVENT_LOCATIONS:
        obj = f.get(location)
        if obj is None:
            continue
        if isinstance(obj, h5py.Group):
            found = _column_fields(obj)
            if found is None:
                continue
            lengths = {field: obj[name].shape for field, name in found.items()}
            if len(set(lengths.values())) != 1 or len(next(iter(lengths.values()))) != 1:
                shapes = ", ".join(f"{_name(obj[found[k]])} {v}" for k, v in lengths.items())
                raise InputError(f"the event columns must be 1-D and of one length ({shapes})", path=path)
            n = lengths["t"][0]
            t = obj[found["t"]]
            source = _EventSource(Path(path), "columns", obj, found, n, 0, 0)
            if location in M3ED_LOCATIONS:
                _m3ed_source(source, path)
            _check_numeric(source, path)
            source.per_second = _time_unit(path, t, [t, obj])
            source.t_offset = _t_offset(path, [obj, f])
            return _nonempty(source, path)
        if isinstance(obj, h5py.Dataset) and obj.dtype.names:
            found = _record_fields(obj.dtype.names)
            if found is None or len(obj.shape) != 1:
                continue
            source = _EventSource(Path(path), "compound", obj, found, obj.shape[0], 0, 0)
            _check_numeric(source, path)
            source.per_second = _time_unit(path, obj, [obj], is_int=obj.dtype[found["t"]].kind in "iu")
            source.t_offset = _t_offset(path, [obj.parent, f])
            return _nonempty(source, path)
        if (isinstance(obj, h5py.Dataset) and location in ("events", *MVSEC_LOCATIONS) and len(obj.shape) == 2
                and obj.shape[1] == 4 and obj.dtype.kind in "iuf"):
            mvsec = location in MVSEC_LOCATIONS
            order = _table_columns(obj, path, default=MVSEC_COLUMNS if mvsec else None)
            source = _EventSource(Path(path), "table", obj, order, obj.shape[0], 0, 0,
                                  MVSEC_SENSOR_SIZE if mvsec else None)
            source.per_second = _time_unit(path, obj, [obj])
            source.t_offset = _t_offset(path, [f])
            return _nonempty(source, path)
    raise InputError("no events found: expected 1-D datasets t, x, y, p in a group events or CD/events or at the "
                     "root, a dataset events or CD/events of records with fields t, x, y, p, an (N, 4) dataset "
                     f"events with an attribute columns, MVSEC's davis/left/events or M3ED's prophesee/left; the file has "
                     f"{_listing(f)}",
                     path=path)


def _m3ed_source(source: _EventSource, path) -> None:
    """Mark an M3ED event group (``prophesee/left``): InputError unless it has its 1-D integer
    ``ms_map_idx`` (the layout is recognised, never assumed); its sensor is the calibration's
    ``resolution`` (width, height), else M3ED_SENSOR_SIZE."""
    group = source.obj
    index = group.get(M3ED_INDEX)
    if index is None or not hasattr(index, "dtype") or index.ndim != 1 or index.dtype.kind not in "iu":
        raise InputError(f"{_name(group)} holds event columns where M3ED keeps them but no 1-D integer "
                         f"{M3ED_INDEX}: not M3ED's layout (move the columns to a group events)", path=path,
                         value=f"{_name(group)}: " + ", ".join(sorted(group.keys())))
    source.default_size = M3ED_SENSOR_SIZE
    resolution = group.get(f"{M3ED_CALIBRATION}/resolution")
    if resolution is not None:
        where = f"{path}: {_name(resolution)} (width, height)"
        h5py = sys.modules["h5py"]
        value = np.ravel(resolution[()]) if isinstance(resolution, h5py.Dataset) else np.zeros(0)
        if len(value) != 2:
            raise InputError("must be two values (width, height)", path=where, value=list(value))
        source.recorded_size = columns.check_sensor_size(tuple(value.tolist()), path=where)


def _table_columns(ds, path, *, default: dict | None) -> dict:
    """Which column of an (N, 4) table is t, x, y and p: its ``columns`` attribute (the four
    letters in some order, spaces or commas between), else ``default`` (a layout known by its
    place: MVSEC's x y t p); InputError when neither says (the order is never guessed)."""
    if TABLE_COLUMNS_ATTRIBUTE not in ds.attrs:
        if default is not None:
            return dict(default)
        raise InputError(f"{_name(ds)} is an (N, 4) table that does not say the order of its columns: name it in "
                         f"an attribute {TABLE_COLUMNS_ATTRIBUTE}, 't x y p' for events.txt's order or 'x y t p' "
                         f"for MVSEC's (h5py: f['{_name(ds)}'].attrs['{TABLE_COLUMNS_ATTRIBUTE}'] = 't x y p')",
                         path=path, value=f"{ds.dtype}, {ds.shape}")
    value = ds.attrs[TABLE_COLUMNS_ATTRIBUTE]
    items = ([_attr_text(v) for v in np.ravel(value)] if np.ndim(value) and np.size(value) > 1
             else _attr_text(value).replace(",", " ").split())
    names = [v.lower() for v in items]
    if sorted(names) != ["p", "t", "x", "y"]:
        raise InputError(f"{_name(ds)}: attribute {TABLE_COLUMNS_ATTRIBUTE} must name the four columns t, x, y, p "
                         "in their order", path=path, value=" ".join(items))
    return {name: k for k, name in enumerate(names)}


def _nonempty(source: _EventSource, path) -> _EventSource:
    if source.num_events == 0:
        raise InputError(f"no events ({_name(source.dataset('t'))} is empty)", path=path)
    return source


def _column_fields(group) -> dict | None:
    h5py = sys.modules["h5py"]
    found = {}
    for field, names in COLUMN_NAMES.items():
        name = next((n for n in names if isinstance(group.get(n), h5py.Dataset)), None)
        if name is None:
            return None
        found[field] = name
    return found


def _record_fields(names) -> dict | None:
    found = {}
    for field, aliases in COLUMN_NAMES.items():
        name = next((n for n in aliases if n in names), None)
        if name is None:
            return None
        found[field] = name
    return found


def _check_numeric(source: _EventSource, path) -> None:
    for field in "txyp":
        dtype = source.dataset(field).dtype
        if source.kind == "compound":
            dtype = dtype[source.fields[field]]
        if dtype.kind not in "iufb" or (field == "t" and dtype.kind == "b"):
            label = (_name(source.dataset(field)) if source.kind == "columns"
                     else f"{_name(source.obj)}.{source.fields[field]}")
            raise InputError(f"{label} must hold numbers", path=path, value=str(dtype))


def _listing(f, limit: int = 12) -> str:
    h5py = sys.modules["h5py"]
    items = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            items.append(f"{name} ({obj.dtype}, {obj.shape})")

    f.visititems(visit)
    if not items:
        return "no datasets"
    more = f" and {len(items) - limit} more" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more


def _attr_text(value) -> str:
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, (bytes, np.bytes_)):
        value = value.decode("utf-8", "replace")
    return str(value).strip()


def _time_unit(path, t_obj, owners, *, is_int: bool | None = None) -> int:
    """Units per second of the times: the first ``units``/``time_unit``/``unit`` attribute of
    ``owners``, else seconds for floats and microseconds for integers."""
    for owner in owners:
        for attr in UNIT_ATTRIBUTES:
            if attr in owner.attrs:
                text = _attr_text(owner.attrs[attr])
                unit = TIME_UNITS.get(text.lower()) or TIME_UNITS.get(text)
                if unit is None:
                    raise InputError(f"{_name(owner)}: unknown time unit in attribute {attr} "
                                     f"(known: s, ms, us, ns)", path=path, value=text)
                return unit
    if is_int is None:
        is_int = t_obj.dtype.kind in "iu"
    return 1_000_000 if is_int else 1


def _t_offset(path, owners) -> int | float:
    """The ``t_offset`` scalar (a dataset or an attribute) of the first of ``owners`` that has
    one, else 0."""
    h5py = sys.modules["h5py"]
    for owner in owners:
        value = None
        item = owner.get("t_offset") if isinstance(owner, h5py.Group) else None
        if isinstance(item, h5py.Dataset):
            value = item[()]
        elif "t_offset" in owner.attrs:
            value = owner.attrs["t_offset"]
        if value is None:
            continue
        value = np.asarray(value)
        if value.size != 1 or value.dtype.kind not in "iuf":
            raise InputError("t_offset must be one number", path=path, value=value.tolist())
        value = value.reshape(()).item()
        if isinstance(value, float) and not np.isfinite(value):
            raise InputError("t_offset must be finite", path=path, value=value)
        return value
    return 0


def _declared_sensor_size(source: _EventSource) -> tuple[int, int] | None:
    """The sensor size the file records (see the module doc), or None. An attribute that is
    there but cannot be read as a size (one of width and height alone, a value that is no whole
    number of pixels, a sensor_resolution of other than two values, one h5py cannot read) is an
    InputError naming the file, the attribute and the value: never silently passed over."""
    obj = source.obj
    owners = [obj]
    while obj.name != "/":
        obj = obj.parent
        owners.append(obj)
    for owner in owners:
        attrs = owner.attrs
        where = "root attributes" if owner.name == "/" else f"{_name(owner)} attributes"
        present = [name for name in ("width", "height") if name in attrs]
        if len(present) == 1:
            other = "height" if present[0] == "width" else "width"
            raise InputError(f"{where}: {present[0]} without {other}: a sensor size needs both", path=source.path,
                             value=_size_attribute(source.path, owner, present[0], where))
        if present:
            width, height = (_size_attribute(source.path, owner, name, where) for name in ("width", "height"))
            return columns.check_sensor_size((width, height), path=f"{source.path}: {where} width, height")
        if "sensor_resolution" in attrs:
            value = _size_attribute(source.path, owner, "sensor_resolution", where)
            value = value if isinstance(value, list) else [value]
            if len(value) != 2:
                raise InputError(f"{where}: sensor_resolution must be two values (height, width)", path=source.path,
                                 value=value)
            return columns.check_sensor_size((value[1], value[0]),
                                             path=f"{source.path}: {where} sensor_resolution (height, width)")
    return None


def _size_attribute(path, owner, name: str, where: str):
    """The value of a sensor-size attribute: a scalar, or a list for an array; InputError when
    h5py cannot read it."""
    try:
        value = owner.attrs[name]
    except (OSError, TypeError, ValueError) as err:  # a type h5py cannot convert
        raise InputError(f"{where}: {name} cannot be read", path=path, value=one_line(err)) from None
    if isinstance(value, sys.modules["h5py"].Empty):
        raise InputError(f"{where}: {name} is empty", path=path)
    return _scalar(value)


def _scalar(value):
    value = np.asarray(value)
    return value.reshape(()).item() if value.size == 1 else value.ravel().tolist()


# ------------------------------------------------------------------------------------ reading
class _ChunkReader:
    """Reads ranges of events of a source into output columns: converted, validated, with the
    time order checked across calls (in increasing ranges). The sensor size is the file's, else
    ``sensor_size``, else 240 x 180; ``warn``: say so when the file's differs from the one asked."""

    def __init__(self, source: _EventSource, sensor_size: tuple[int, int] | None, *, sort: bool, warn: bool) -> None:
        self.source, self.sort = source, sort
        asked = None if sensor_size is None else columns.check_sensor_size(sensor_size)
        declared = _declared_sensor_size(source) or source.recorded_size
        self.declared = declared is not None or (asked is None and source.default_size is not None)
        self.sensor_size = columns.choose_sensor_size(declared, asked or source.default_size, name=source.path,
                                                      whose="the file's", warn=warn)
        self.prev_t = -np.inf
        self.num_backwards = 0
        self._scratch: dict[str, np.ndarray] = {}

    def _read(self, start: int, stop: int) -> dict:
        """Raw columns of events ``start:stop``: views of scratch buffers that the next call
        overwrites (h5py reads into them directly: fresh arrays per chunk cost page faults that
        take longer than the read)."""
        s = self.source
        try:
            if s.kind == "columns":
                return {field: self._read_dataset(s.dataset(field), field, start, stop) for field in "txyp"}
            block = self._read_dataset(s.obj, "block", start, stop)
        except OSError as err:
            raise self._read_error(err) from None
        if s.kind == "compound":
            return {field: block[name] for field, name in s.fields.items()}
        return {field: block[:, col] for field, col in s.fields.items()}

    def _buffer(self, key: str, shape: tuple, dtype) -> np.ndarray:
        buffer = self._scratch.get(key)
        if buffer is None or len(buffer) < shape[0] or buffer.dtype != dtype:
            buffer = self._scratch[key] = np.empty(shape, dtype)
        return buffer[:shape[0]]

    def _read_dataset(self, ds, key: str, start: int, stop: int) -> np.ndarray:
        buffer = self._buffer(key, (stop - start, *ds.shape[1:]), ds.dtype)
        ds.read_direct(buffer, np.s_[start:stop], np.s_[0:stop - start])
        return buffer

    def _read_error(self, err: OSError) -> InputError:
        h5py = sys.modules["h5py"]
        for field in "txyp":
            ds = self.source.dataset(field)
            plist = ds.id.get_create_plist()
            for i in range(plist.get_nfilters()):
                code, _, _, name = plist.get_filter(i)
                if not h5py.h5z.filter_avail(code):
                    label = name.decode("ascii", "replace") if name else "?"
                    hint = (" (Prophesee's ECF codec: their hdf5_ecf plugin, found through HDF5_PLUGIN_PATH)"
                            if code == 0x8ECF else " (install its plugin and point HDF5_PLUGIN_PATH at it)")
                    return InputError(f"{_name(ds)} is compressed with HDF5 filter {code} ({label}), which is not "
                                      f"installed here{hint}", path=self.source.path)
        return InputError(f"cannot read {_name(self.source.obj)} ({one_line(err)})", path=self.source.path)

    def store(self, start: int, stop: int, outputs: list[np.ndarray], at: int) -> None:
        """Events ``start:stop`` into ``outputs`` (t, x, y, p columns) from index ``at``."""
        if self.source.kind == "table" and self._store_table(start, stop, outputs, at):
            return
        raw = self._read(start, stop)
        n = stop - start
        out_t, out_x, out_y, out_p = (a[at:at + n] for a in outputs)
        self._store_time(raw["t"], out_t, start)
        for field, out in (("x", out_x), ("y", out_y)):
            self._store_pixel(field, raw[field], out, start)
        self._store_polarity(raw["p"], out_p, start)
        self._check_order(out_t, start)

    def _store_table(self, start: int, stop: int, outputs: list[np.ndarray], at: int) -> bool:
        """The fast path of an (N, 4) table: TABLE_READ_EVENTS rows read contiguously at a time
        into one scratch block, whose columns, TABLE_BLOCK_EVENTS rows at a time (still in the
        CPU's cache), are each copied out once contiguous, converted once into their output and
        checked against it (:meth:`_pixels_fit`, :meth:`_polarity_fits`), the times' order looked
        at as they are stored. False (outputs partly written, no state changed) at the first block
        with anything wrong: :meth:`store` then reads the range again, checks it field by field
        and names the first bad event with its usual message. Times going backwards (or ``sort``)
        are left to :meth:`_check_order` over the whole range, after every other check, as
        :meth:`store` does."""
        s = self.source
        n = stop - start
        out_t, out_x, out_y, out_p = (a[at:at + n] for a in outputs)
        t, x, y, p = (s.fields[field] for field in "txyp")
        backwards, prev = False, self.prev_t
        with np.errstate(invalid="ignore"):  # casts of what is not a pixel or polarity: rejected after
            for first in range(0, n, TABLE_READ_EVENTS):
                last = min(first + TABLE_READ_EVENTS, n)
                table = self._buffer("table", (last - first, 4), s.obj.dtype)
                try:
                    s.obj.read_direct(table, np.s_[start + first:start + last], np.s_[0:last - first])
                except OSError as err:
                    raise self._read_error(err) from None
                for begin in range(first, last, TABLE_BLOCK_EVENTS):
                    end = min(begin + TABLE_BLOCK_EVENTS, last)
                    block, times = table[begin - first:end - first], out_t[begin:end]
                    try:
                        self._store_time(block[:, t], times, start + begin)
                    except InputError:
                        return False
                    if not (self._pixels_fit("x", block[:, x], out_x[begin:end])
                            and self._pixels_fit("y", block[:, y], out_y[begin:end])
                            and self._polarity_fits(block[:, p], out_p[begin:end])):
                        return False
                    if not backwards:
                        order = self._buffer("order", (end - begin - 1,), np.bool_)
                        backwards = bool(times[0] < prev or np.less(times[1:], times[:-1], out=order).any())
                        prev = times[-1]
        if backwards or self.sort or not n:
            self._check_order(out_t, start)
        else:  # what _check_order leaves when no time goes back
            self.prev_t = float(out_t[-1])
        return True

    def _contiguous(self, raw: np.ndarray) -> np.ndarray:
        """A column of the table's block copied into a contiguous scratch buffer (a copy
        and contiguous passes over it are faster than the passes over the strided column)."""
        column = self._buffer("column", raw.shape, raw.dtype)
        np.copyto(column, raw)
        return column

    def _pixels_fit(self, field: str, raw: np.ndarray, out: np.ndarray) -> bool:
        """``raw`` pixels (any numbers) into ``out`` (uint16) in one cast; True when each is a whole
        number inside the sensor: the cast gives back the value itself (NaN, infinities, fractions,
        negatives and values past uint16 never do: numpy's invalid-cast warning is the caller's to
        silence) and is below the sensor's side."""
        limit = self.sensor_size[0 if field == "x" else 1]
        raw = self._contiguous(raw)
        np.copyto(out, raw, casting="unsafe")
        same = self._buffer("same", raw.shape, np.bool_)
        np.equal(out, raw, out=same)
        return bool(same.all()) and int(out.max()) < limit

    def _polarity_fits(self, raw: np.ndarray, out: np.ndarray) -> bool:
        """``raw`` polarities (any numbers) into ``out`` as -1/+1; True when each is -1, 0 or 1 (a
        cast to int8 that gives back the value itself, between -1 and 1)."""
        raw = self._contiguous(raw)
        q = self._buffer("polarity", raw.shape, np.int8)
        np.copyto(q, raw, casting="unsafe")
        same = self._buffer("same", raw.shape, np.bool_)
        np.equal(q, raw, out=same)
        if not (same.all() and int(q.min()) >= -1 and int(q.max()) <= 1):
            return False
        columns.signed_polarity(q, out)
        return True

    def _fail(self, field: str, index: int, message: str, value) -> None:
        raise InputError(f"{self.source.where(field, index)}: {message}", path=self.source.path, value=value)

    def _store_time(self, raw: np.ndarray, out: np.ndarray, start: int) -> None:
        s = self.source
        if raw.dtype.kind in "iu" and isinstance(s.t_offset, int):
            if raw.dtype == np.uint64 and int(raw.max()) > np.iinfo(np.int64).max:
                j = int(np.argmax(raw))
                self._fail("t", start + j, "time is too large for int64", int(raw[j]))
            ticks = raw  # a scratch buffer: changed in place
            if raw.dtype != np.int64:
                ticks = self._buffer("ticks", raw.shape, np.int64)
                np.copyto(ticks, raw, casting="unsafe")
            if s.t_offset:
                self._check_offset_fits(ticks, start)
                np.add(ticks, s.t_offset, out=ticks)
            if s.per_second == 1:
                np.copyto(out, ticks, casting="unsafe")
            else:
                np.divide(ticks, s.per_second, out=out)
        else:
            np.copyto(out, raw, casting="unsafe")
            if s.t_offset:
                out += s.t_offset
            if s.per_second != 1:
                out /= s.per_second
            if not np.isfinite(out).all():
                j = int(np.flatnonzero(~np.isfinite(out))[0])
                self._fail("t", start + j, "time must be a finite number", repr(float(raw[j])))

    def _check_offset_fits(self, ticks: np.ndarray, start: int) -> None:
        """InputError when a time plus the integer ``t_offset`` leaves int64 (numpy would wrap)."""
        low, high = np.iinfo(np.int64).min, np.iinfo(np.int64).max
        offset = int(self.source.t_offset)
        if not low <= offset <= high:
            raise InputError("t_offset is too large for int64", path=self.source.path, value=offset)
        j = int(np.argmax(ticks)) if offset > 0 else int(np.argmin(ticks))
        if not low <= int(ticks[j]) + offset <= high:
            self._fail("t", start + j, f"time + t_offset ({offset}) overflows int64", int(ticks[j]))

    def _failing(self, start: int, value_of) -> columns.Fail:
        """The ``fail(index, field, message)`` of :mod:`eventpose.io.columns` for the chunk from
        event ``start``: ``dataset[i]`` and ``value_of(index)``."""
        def fail(j, field, message):
            self._fail(field, start + j, message, value_of(j))
        return fail

    def _store_pixel(self, field: str, raw: np.ndarray, out: np.ndarray, start: int) -> None:
        if len(raw) == 0:
            return
        if raw.dtype.kind == "f":
            low, high = raw.min(), raw.max()
            if not (np.isfinite(low) and np.isfinite(high)) or np.any(raw != np.floor(raw)):
                bad = ~np.isfinite(raw) | (raw != np.floor(raw))
                j = int(np.flatnonzero(bad)[0])
                self._fail(field, start + j, f"{columns.PIXEL_LABELS[field]} must be a whole number",
                           repr(float(raw[j])))
        hint = "" if self.declared else "; the file records no sensor size: pass --sensor-size WIDTH HEIGHT"
        columns.check_pixels(raw, field, self.sensor_size, self._failing(start, lambda j: _number(raw[j])), hint=hint)
        np.copyto(out, raw, casting="unsafe")

    def _store_polarity(self, raw: np.ndarray, out: np.ndarray, start: int) -> None:
        fail = self._failing(start, lambda j: _number(raw[j]))
        if raw.dtype.kind == "f":
            bad = ~np.isin(raw, (-1.0, 0.0, 1.0))
            if bad.any():
                fail(int(np.flatnonzero(bad)[0]), "p", "polarity must be 0/1 or -1/+1")
        elif raw.dtype.kind != "b":
            columns.check_polarity(raw, fail)
        columns.signed_polarity(raw, out)

    def _check_order(self, t: np.ndarray, start: int) -> None:
        fail = self._failing(start, lambda j: f"{float(t[j])!r} s")
        self.num_backwards += columns.check_time_order(t, self.prev_t, sort=self.sort, fail=fail)
        self.prev_t = float(columns.last_time(t, self.prev_t, sort=self.sort))


def _number(value: np.generic) -> int | float | bool:
    """A pixel's or polarity's value for a message: an int when it is a whole number."""
    value = value.item()
    return int(value) if isinstance(value, float) and value.is_integer() else value


# ------------------------------------------------------------------------- poses, calibration
def read_hdf5_poses(path: str | os.PathLike) -> PoseArray:
    """The ground truth of an HDF5 file alone: its ``poses`` dataset, MVSEC's
    ``davis/left/pose`` and ``pose_ts`` (its ``*_gt.hdf5``) or M3ED's ``Cn_T_C0`` and ``ts`` (its
    ``*_pose_gt.h5``), validated (see the module doc), normalised and canonical. InputError
    naming the file when it has none."""
    h5py = _import_h5py(path)
    with _open_file(h5py, path) as f:
        poses = _read_poses(f, path)
        if poses is None:
            raise InputError(f"no ground truth: no dataset {POSES_DATASET} (M, 8) 't px py pz qx qy qz qw' nor "
                             f"MVSEC's {MVSEC_POSES[0]} (M, 4, 4) with {MVSEC_POSES[1]} nor M3ED's {M3ED_POSES[0]} "
                             f"with {M3ED_POSES[1]}; the file has {_listing(f)}",
                             path=path)
    return poses


def _read_poses(f, path) -> PoseArray | None:
    """The ``poses`` dataset (M, 8) validated as :func:`eventpose.io.read_groundtruth` validates
    groundtruth.txt, normalised and canonical (else MVSEC's, :func:`_read_mvsec_poses`); None
    when the file has none."""
    ds = f.get(POSES_DATASET)
    if ds is None:
        return _read_mvsec_poses(f, path)
    if not hasattr(ds, "dtype") or len(ds.shape) != 2 or ds.shape[1] != 8 or ds.dtype.kind not in "iuf":
        raise InputError(f"{POSES_DATASET} must be an (M, 8) array of numbers 't px py pz qx qy qz qw'", path=path,
                         value=getattr(ds, "shape", "a group"))
    table = ds[()].astype(np.float64)
    if len(table) == 0:
        raise InputError(f"no poses ({POSES_DATASET} is empty)", path=path)

    def fail(row, field, message):
        if field is None:
            where, value = f"{POSES_DATASET}[{row}]", " ".join(repr(float(v)) for v in table[row, 4:])
        else:
            col = columns.POSE_FIELDS.index(field)
            where, value = f"{POSES_DATASET}[{row}, {col}]", repr(float(table[row, col]))
        raise InputError(f"{where}: {message}", path=path, value=value)

    columns.check_poses(table[:, 0], table[:, 1:], fail)
    return columns.canonical_poses(table[:, 0], table[:, 1:4], table[:, 4:])


#: how far a pose matrix's rotation may be from orthonormal (max |R^T R - I|), as quaternions' 1 %
_ROTATION_TOLERANCE = 0.01


def _read_mvsec_poses(f, path) -> PoseArray | None:
    """MVSEC's ``davis/left/pose`` (M, 4, 4) camera-to-world matrices at ``pose_ts`` (M,)
    seconds (:func:`_read_matrix_poses`), else M3ED's (:func:`_read_m3ed_poses`); None when the
    file has neither."""
    poses = _read_matrix_poses(f, path, MVSEC_POSES, layout="MVSEC's", per_second=None, inverse=False)
    return poses if poses is not None else _read_m3ed_poses(f, path)


def _read_m3ed_poses(f, path) -> PoseArray | None:
    """M3ED's ``Cn_T_C0`` (M, 4, 4) at ``ts`` (M,) integer microseconds: the camera's pose is
    each matrix's inverse (see the module doc); None when the file has no ``Cn_T_C0`` (a ``ts``
    alone is another layout's: event_utils' root columns)."""
    if M3ED_POSES[0] not in f:
        return None
    return _read_matrix_poses(f, path, M3ED_POSES, layout="M3ED's", per_second=1_000_000, inverse=True)


def _read_matrix_poses(f, path, names: tuple[str, str], *, layout: str, per_second: int | None,
                       inverse: bool) -> PoseArray | None:
    """Poses from homogeneous matrices: ``names`` = (the (M, 4, 4) dataset, its (M,) times),
    times in seconds (``per_second`` None: floats as they are) or integer ticks of
    ``per_second``; each matrix a rigid transform (last row 0 0 0 1, rotation orthonormal within
    1 % with determinant +1), inverted first with ``inverse``, then checked as groundtruth.txt
    is; None when the file has neither dataset."""
    h5py = sys.modules["h5py"]
    pose_name, ts_name = names
    ds, ts = f.get(pose_name), f.get(ts_name)
    if ds is None and ts is None:
        return None
    if not isinstance(ds, h5py.Dataset) or not isinstance(ts, h5py.Dataset):
        raise InputError(f"{layout} ground truth needs both {pose_name} and {ts_name}", path=path,
                         value=_listing(f))
    if ds.ndim != 3 or ds.shape[1:] != (4, 4) or ds.dtype.kind not in "iuf":
        raise InputError(f"{pose_name} must be (M, 4, 4) numbers: homogeneous camera poses", path=path,
                         value=f"{ds.dtype}, {ds.shape}")
    kinds = "iuf" if per_second is None else "iu"
    if ts.shape != (ds.shape[0],) or ts.dtype.kind not in kinds:
        what = "numbers" if per_second is None else f"integers ({_UNIT_NAMES[per_second]})"
        raise InputError(f"{ts_name} must be (M,) {what}, one time per pose of {pose_name} {ds.shape}", path=path,
                         value=f"{ts.dtype}, {ts.shape}")
    matrices = ds[()].astype(np.float64)
    t = ts[()].astype(np.float64) if per_second is None else ts[()].astype(np.int64) / per_second
    if len(t) == 0:
        raise InputError(f"no poses ({pose_name} is empty)", path=path)
    finite = np.isfinite(matrices).all(axis=(1, 2))
    if not finite.all():
        row = int(np.flatnonzero(~finite)[0])
        raise InputError(f"{pose_name}[{row}]: a value is not finite", path=path, value=matrices[row].tolist())
    rotation = matrices[:, :3, :3]
    off = np.abs(np.einsum("nji,njk->nik", rotation, rotation) - np.eye(3)).max(axis=(1, 2))
    bad = (off > _ROTATION_TOLERANCE) | (np.linalg.det(rotation) < 0) | (
        np.abs(matrices[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > 1e-9)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(f"{pose_name}[{row}]: not a rigid transform (rotation orthonormal within "
                         f"{_ROTATION_TOLERANCE:.0%}, determinant +1, last row 0 0 0 1)", path=path,
                         value=matrices[row].round(6).tolist())
    if inverse:  # a rigid transform's inverse: R^T, -R^T p
        rotation = np.swapaxes(rotation, 1, 2)
        translation = -np.einsum("nij,nj->ni", rotation, matrices[:, :3, 3])
    else:
        translation = matrices[:, :3, 3]
    q = geometry.matrix_to_quaternion(rotation)
    values = np.column_stack([translation, q])

    def fail(row, field, message):
        name = ts_name if field == "t" else pose_name
        raise InputError(f"{name}[{row}]: {message}", path=path,
                         value=repr(float(t[row])) if field == "t" else matrices[row].round(6).tolist())

    columns.check_poses(t, values, fail)
    return columns.canonical_poses(t, values[:, :3], values[:, 3:])


def _read_calibration(f, path) -> Calibration | None:
    """The ``calibration`` dataset (see the module doc), else M3ED's
    (:func:`_read_m3ed_calibration`), else None."""
    ds = f.get(CALIBRATION_DATASET)
    if ds is None:
        return _read_m3ed_calibration(f, path)
    values = np.asarray(ds[()] if hasattr(ds, "dtype") else [], dtype=np.float64).ravel() \
        if getattr(ds, "dtype", np.dtype("O")).kind in "iuf" else np.zeros(0)
    if not 4 <= len(values) <= 9 or not np.isfinite(values).all():
        raise InputError(f"{CALIBRATION_DATASET} must be 4 to 9 finite numbers 'fx fy cx cy k1 k2 p1 p2 k3'",
                         path=path, value=values.tolist() if len(values) <= 9 else f"{len(values)} values")
    v = values.tolist()
    return Calibration(*v[:4], distortion=tuple(v[4:]) + (0.0,) * (9 - len(v)))


#: kalibr's names of the plumb-bob (radial-tangential) model, whose k1 k2 p1 p2 calib.txt keeps
_RADTAN_MODELS = ("radtan", "plumb_bob", "radial-tangential")


def _read_m3ed_calibration(f, path) -> Calibration | None:
    """M3ED's ``prophesee/left/calib`` (else right's; kalibr's camchain keys): ``intrinsics``
    fx fy cx cy, and ``distortion_coeffs`` k1 k2 p1 p2 when ``distortion_model`` is radtan; any
    other model (equidistant) keeps the intrinsics alone, with a warning. None when the file has
    no such group. InputError naming the dataset for intrinsics that are not 4 finite numbers."""
    h5py = sys.modules["h5py"]
    group = next((f[g] for g in (f"{loc}/{M3ED_CALIBRATION}" for loc in M3ED_LOCATIONS)
                  if isinstance(f.get(g), h5py.Group)), None)
    if group is None or not isinstance(group.get("intrinsics"), h5py.Dataset):
        return None
    intrinsics = np.ravel(group["intrinsics"][()]).astype(np.float64) if group["intrinsics"].dtype.kind in "iuf" \
        else np.zeros(0)
    if len(intrinsics) != 4 or not np.isfinite(intrinsics).all():
        raise InputError(f"{_name(group['intrinsics'])} must be 4 finite numbers 'fx fy cx cy'", path=path,
                         value=intrinsics.tolist())
    model = _attr_text(group["distortion_model"][()]) if "distortion_model" in group else ""
    coeffs = group.get("distortion_coeffs")
    distortion = np.ravel(coeffs[()]).astype(np.float64) if isinstance(coeffs, h5py.Dataset) else np.zeros(0)
    if model.lower() not in _RADTAN_MODELS or len(distortion) not in (4, 5) or not np.isfinite(distortion).all():
        if len(distortion):
            log.warning("%s: %s's distortion model %r (%d coefficients) is not radtan: its intrinsics are kept, its "
                        "distortion is not", path, _name(group), model, len(distortion))
        distortion = np.zeros(0)
    values = distortion.tolist() + [0.0] * (5 - len(distortion))
    return Calibration(*intrinsics.tolist(), distortion=tuple(values))


# ------------------------------------------------------------------------------------ writing
def _to_ticks(t: np.ndarray, per_second: int) -> np.ndarray:
    return np.rint(t * per_second).astype(np.int64)


def _time_encoding(t: np.ndarray) -> tuple[int | None, int]:
    """(units per second, t_offset in those units) that give ``t`` back exactly: whole µs if
    every time is one, else whole ns, else (None, 0): float64 seconds."""
    if len(t) == 0:
        return 1_000_000, 0
    largest = max(-float(t.min()), float(t.max()))
    for per_second in (1_000_000, 1_000_000_000):
        if not largest * per_second < 2.0 ** 53:  # also NaN
            continue
        offset = int(_to_ticks(t[:1], per_second)[0])
        exact = True
        for start in range(0, len(t), WRITE_CHUNK_EVENTS * 4):
            chunk = t[start:start + WRITE_CHUNK_EVENTS * 4]
            ticks = _to_ticks(chunk, per_second)
            if not np.array_equal(ticks / per_second, chunk):  # what the reader computes
                exact = False
                break
        if exact:
            return per_second, offset
    return None, 0


class _MsIndex:
    """DSEC's ``ms_to_idx``, built chunk by chunk as the times are written: entry k is the index
    of the first event at or after k ms from t_offset (n past the last event)."""

    def __init__(self, t: np.ndarray, per_second: int, offset: int) -> None:
        self.step = per_second // 1000
        last = int(_to_ticks(t[-1:], per_second)[0]) - offset if len(t) else 0
        self.edges = np.arange(0, max(last, 0) // self.step + 1, dtype=np.int64) * self.step
        self.index = np.empty(len(self.edges), dtype=np.uint64)
        self.done = 0  # edges filled

    def add(self, ticks: np.ndarray, start: int) -> None:
        """The ticks (from t_offset) of events ``start:start + len(ticks)``, in order."""
        if len(ticks) == 0:
            return
        upto = int(np.searchsorted(self.edges, ticks[-1], side="right"))  # edges whose first event is here
        if upto > self.done:
            self.index[self.done:upto] = np.searchsorted(ticks, self.edges[self.done:upto], side="left") + start
            self.done = upto

    def finish(self, n: int) -> np.ndarray:
        self.index[self.done:] = n
        return self.index


# ---------------------------------------------------------------------------------- helpers
