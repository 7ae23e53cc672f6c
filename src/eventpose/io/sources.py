"""Where events come from: the one module that knows every format and picks the reader.

- a folder or ``.zip`` in the Event Camera Dataset layout, an ``events.txt`` or a stream of one:
  :mod:`eventpose.io.ecd`; a folder whose events are an ``events.h5`` (no events.txt) reads them
  with :mod:`eventpose.io.hdf5` and the rest of the folder as a sequence folder;
- a ROS 1 ``.bag`` or a ROS 2 bag (a folder with metadata.yaml, a .db3 or an .mcap):
  :mod:`eventpose.io.rosbag`;
- an HDF5 file: :mod:`eventpose.io.hdf5`;
- a camera's own file, aedat4, Prophesee RAW or DAT: :mod:`eventpose.io.camera` (through faery).

The readers share their rules (:mod:`eventpose.io.columns`) and the event cache
(:mod:`eventpose.io.cache`) and know nothing of each other. :func:`read_sequence`,
:func:`read_events`, :func:`iter_events`, :func:`iter_event_chunks` and :func:`convert_to_hdf5`
take the same keyword options as ever; a sequence reader gets them as one
:class:`~eventpose.io.columns.ReadOptions`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np

from eventpose.atomic import atomic_folder, check_output, refuse_link_loop
from eventpose.errors import InputError
from eventpose.io import camera, ecd, hdf5, rosbag, text, zips
from eventpose.io.columns import ReadOptions
from eventpose.types import EventArray, PoseArray, Sequence

log = logging.getLogger(__name__)

#: bytes of events.txt per event, about: chunks of a whole source are ``block_size // 26`` events
_TEXT_BYTES_PER_EVENT = 26
#: the sources that are one file, by suffix: a zip of a sequence folder, a ROS 1 bag, a ROS 2 bag's
#: storage file, an HDF5 file, a camera's file (a folder is a source by what it holds)
FILE_SOURCE_SUFFIXES = (zips.ZIP_SUFFIX, rosbag.ROS1_SUFFIX, *rosbag.ROS2_STORAGE_SUFFIXES, *hdf5.HDF5_SUFFIXES,
                        *camera.KINDS)


def _is_bag(path: str | os.PathLike | BinaryIO) -> bool:
    """A ROS bag, 1 or 2 (:func:`eventpose.io.rosbag.bag_kind`), unless it is a sequence folder
    that also holds a metadata.yaml."""
    kind = rosbag.bag_kind(path)
    return kind is not None and not (kind == "ros2" and ecd.is_sequence_folder(path))


def _folder_hdf5_events(path: str | os.PathLike | BinaryIO) -> Path | None:
    """A sequence folder's ``events.h5`` (or ``events.hdf5``) when it has no events.txt, else None
    (also for anything that is not a folder: a zip's events come from its events.txt)."""
    if hasattr(path, "readinto") or hasattr(path, "read") or not Path(path).is_dir() or ecd.is_sequence_folder(path):
        return None
    return next((Path(path) / name for name in hdf5.EVENTS_FILES if (Path(path) / name).is_file()), None)


def source_name(path: str | os.PathLike) -> str:
    """A sequence's name from its path, as the readers name it: a file source's stem, anything
    else's (a folder's, a ROS 2 bag folder's) name.

    >>> source_name("data/shapes_rotation.bag"), source_name("data/shapes_rotation"), source_name("a/b.aedat4")
    ('shapes_rotation', 'shapes_rotation', 'b')
    """
    p = Path(path)
    return p.stem if p.suffix.lower() in FILE_SOURCE_SUFFIXES and not p.is_dir() else p.name


def find_source(folder: str | os.PathLike, name: str) -> Path | None:
    """The source named ``name`` in ``folder``, None when there is none: ``folder/name`` when it is
    a sequence folder (an events.txt, or an events.h5 without one) or a ROS 2 bag folder, else
    the first ``folder/name<suffix>`` that exists, in :data:`FILE_SOURCE_SUFFIXES`' order."""
    path = Path(folder) / name
    if path.is_dir() and (ecd.is_sequence_folder(path) or _folder_hdf5_events(path) is not None or _is_bag(path)):
        return path
    return next((p for p in (Path(folder) / f"{name}{suffix}" for suffix in FILE_SOURCE_SUFFIXES) if p.exists()), None)


# -------------------------------------------------------------------------------- sequences
def read_sequence(
    path: str | os.PathLike,
    *,
    sensor_size: tuple[int, int] | None = None,
    sort: bool = False,
    use_cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
    require_groundtruth: bool = True,
    progress: bool = False,
    groundtruth: str | os.PathLike | None = None,
    groundtruth_topic: str | None = None,
) -> Sequence:
    """Read a sequence folder or ``.zip`` (files at its top level or inside one folder), a ROS 1
    ``.bag``, a ROS 2 bag (folder, .db3 or .mcap) or an HDF5 file.

    ``groundtruth`` names a separate ground-truth file (:func:`pair_groundtruth`): a TUM
    trajectory, ``t px py pz qx qy qz qw`` per line as groundtruth.txt has them, on the events'
    clock, an HDF5 file's poses (MVSEC's, M3ED's) or a ROS bag's pose topic (``groundtruth_topic``
    names it; absolute stamps). Its poses replace any the source holds, and the source need not
    hold any.

    Events come from the binary cache when it is fresh (see :mod:`eventpose.io.cache`; memory-
    mapped, read-only), else from events.txt, after which the cache is written. Ground truth is
    required unless ``require_groundtruth=False`` (event-only sequences, for streaming); calib.txt
    is optional. The name is the folder's name or the zip's stem. Raises InputError for a missing
    events.txt (always) or groundtruth.txt (when required) and for any bad line.

    A ROS bag (1 or 2) is read by :func:`eventpose.io.rosbag.read_bag` with its default topics and
    time origin (the dataset's text files' zero), cached the same way. An HDF5 file is read by
    :func:`eventpose.io.hdf5.read_hdf5_sequence` (its ``poses`` dataset is the ground truth). A
    folder with an events.h5 (or events.hdf5) and no events.txt reads its events from that file
    (:func:`eventpose.io.hdf5.read_hdf5_events`); both are cached as events.txt is.
    """
    _check_groundtruth_topic(groundtruth, groundtruth_topic)
    options = ReadOptions(sensor_size=sensor_size, sort=sort, use_cache=use_cache, cache_dir=cache_dir,
                          require_groundtruth=require_groundtruth and groundtruth is None, progress=progress)
    seq = _read_source(path, options)
    return seq if groundtruth is None else pair_groundtruth(seq, groundtruth, pose_topic=groundtruth_topic)


def _check_groundtruth_topic(groundtruth, groundtruth_topic: str | None) -> None:
    """A pose topic names a topic of a ground-truth bag: ValueError when there is no such file."""
    if groundtruth_topic is not None and groundtruth is None:
        raise ValueError(f"groundtruth_topic ({groundtruth_topic!r}) names a topic of a groundtruth bag; none given")


def _read_source(path: str | os.PathLike, options: ReadOptions) -> Sequence:
    """The sequence at ``path`` from the reader of its format."""
    refuse_link_loop(path)
    if _is_bag(path):
        return rosbag.read_bag_sequence(path, options)
    if hdf5.is_hdf5_file(path):
        return hdf5.read_hdf5_sequence(path, options)
    if camera.is_camera_file(path):
        return camera.read_camera_sequence(path, options)
    h5_events = _folder_hdf5_events(path)
    if h5_events is not None:
        return ecd.read_ecd_sequence(path, options, events=lambda: hdf5.read_hdf5_events_cached(h5_events, options))
    _refuse_bag_without_metadata(path)
    return ecd.read_ecd_sequence(path, options, other_event_files=hdf5.EVENTS_FILES)


def _refuse_bag_without_metadata(path: str | os.PathLike | BinaryIO) -> None:
    """InputError for a folder that holds a ROS 2 bag's storage files (.db3, .mcap) but neither
    its metadata.yaml nor an events.txt: it is a bag that lost its metadata, not a sequence
    folder missing its events.txt."""
    if hasattr(path, "read") or hasattr(path, "readinto") or not Path(path).is_dir() or ecd.is_sequence_folder(path):
        return
    storage = sorted(p.name for p in Path(path).iterdir() if p.suffix.lower() in rosbag.ROS2_STORAGE_SUFFIXES)
    if storage:
        raise InputError(f"a ROS 2 bag folder without its metadata.yaml (it holds {', '.join(storage[:3])}"
                         f"{', ...' if len(storage) > 3 else ''}): give the storage file itself, or put the "
                         "bag's metadata.yaml back", path=path)


def read_poses(groundtruth: str | os.PathLike, *, pose_topic: str | None = None) -> PoseArray:
    """The poses of a ground-truth file alone, by its format: a ROS 1 or 2 bag's pose topic
    (:func:`eventpose.io.rosbag.read_bag_poses`, ``pose_topic`` or the bag readers' choice;
    absolute stamps), an HDF5 file's (:func:`eventpose.io.hdf5.read_hdf5_poses`: a ``poses``
    dataset, MVSEC's ``davis/left/pose`` of its ``*_gt.hdf5``, M3ED's ``Cn_T_C0`` of its
    ``*_pose_gt.h5``), else a TUM trajectory or groundtruth.txt
    (:func:`eventpose.io.ecd.read_groundtruth`). ``pose_topic`` for anything but a bag is an
    InputError."""
    if _is_bag(groundtruth):
        return rosbag.read_bag_poses(groundtruth, pose_topic=pose_topic)
    if pose_topic is not None:
        raise InputError("a pose topic applies to a ROS bag only", path=groundtruth, value=pose_topic)
    if hdf5.is_hdf5_file(groundtruth):
        return hdf5.read_hdf5_poses(groundtruth)
    return ecd.read_groundtruth(groundtruth)


def pair_groundtruth(seq: Sequence, groundtruth: str | os.PathLike, *, pose_topic: str | None = None) -> Sequence:
    """``seq`` with the poses of the file ``groundtruth`` (:func:`read_poses`: a TUM trajectory
    or groundtruth.txt, an HDF5 file's poses, a ROS bag's pose topic, ``pose_topic`` naming it)
    instead of its own, with ``groundtruth_path`` and ``groundtruth_topic`` (``pose_topic``)
    set. The times must be on the events' clock (seconds); no shift is guessed. InputError
    naming the file when its poses and the events do not overlap in time (another clock: a TUM
    file of absolute stamps beside events from zero, or a bag's absolute stamps beside a RAW
    file's camera clock, say)."""
    poses = read_poses(groundtruth, pose_topic=pose_topic)
    events = seq.events
    if len(events) and (poses.t[-1] < events.t[0] or poses.t[0] > events.t[-1]):
        clock = "; a bag's poses keep its absolute ROS stamps" if _is_bag(groundtruth) else ""
        raise InputError(f"the ground truth spans {float(poses.t[0])!r} to {float(poses.t[-1])!r} s and the events of {seq.name} "
                         f"{float(events.t[0])!r} to {float(events.t[-1])!r} s: no overlap (are both in seconds on "
                         f"one clock?{clock})", path=groundtruth)
    if seq.poses is not None:
        log.warning("%s: its own ground truth (%d poses) is replaced by %s's (%d poses)", seq.path or seq.name,
                    len(seq.poses), groundtruth, len(poses))
    return dataclasses.replace(seq, poses=poses, groundtruth_path=Path(groundtruth), groundtruth_topic=pose_topic)


# ----------------------------------------------------------------------------------- events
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
    if _is_bag(path):
        return rosbag.read_bag_events(path, sensor_size=sensor_size, sort=sort, progress=progress)
    if hdf5.is_hdf5_file(path):
        return hdf5.read_hdf5_events(path, sensor_size=sensor_size, sort=sort, progress=progress)
    options = ReadOptions(sensor_size=sensor_size, sort=sort, progress=progress)
    if camera.is_camera_file(path):
        return camera.read_camera_events(path, options)
    return ecd.read_text_events(path, options, block_size=block_size)


def iter_events(
    path: str | os.PathLike | BinaryIO,
    *,
    sensor_size: tuple[int, int] | None = None,
    progress: bool = False,
    block_size: int = ecd.STREAM_BLOCK_SIZE,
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
    chunk_events = max(block_size // _TEXT_BYTES_PER_EVENT, 1)
    if _is_bag(path):
        events, sensor = rosbag.read_bag_events(path, sensor_size=sensor_size, progress=progress,
                                                warn_sensor_size=False)
        for start in range(0, len(events), chunk_events):
            yield events.slice(start, start + chunk_events), sensor
        return
    if camera.is_camera_file(path):  # packet by packet, as faery decodes them
        yield from camera.iter_camera_events(path, sensor_size=sensor_size, progress=progress)
        return
    h5_path = path if hdf5.is_hdf5_file(path) else _folder_hdf5_events(path)
    if h5_path is not None:
        yield from hdf5.iter_hdf5_events(h5_path, sensor_size=sensor_size, progress=progress,
                                         chunk_events=chunk_events)
        return
    yield from ecd.iter_text_events(path, ReadOptions(sensor_size=sensor_size, progress=progress),
                                    block_size=block_size)


def iter_event_chunks(source: str | os.PathLike, *, sensor_size: tuple[int, int] | None = None,
                      sort: bool = False, use_cache: bool = True, progress: bool = False,
                      chunk_events: int = 1 << 18) -> Iterator[tuple[EventArray, tuple[int, int]]]:
    """``(events, (width, height))`` chunks of ``source`` as they are read: ``"-"`` is stdin
    (read as it arrives: a chunk as soon as complete lines are in; messages call it
    ``<stdin>``), a sequence folder or ``.zip`` gives its events.txt, anything else is an
    events.txt. Validation and messages are :func:`iter_events`'. With ``sort`` (times that go
    backwards are sorted, not an error) the whole source is read first, as :func:`read_events` /
    :func:`read_sequence` do (with the event cache unless ``use_cache`` is off), then handed on
    in chunks of ``chunk_events``. ``sensor_size`` (width, height) applies when the source has
    no ``width height`` first line. A ROS 1 ``.bag`` is read whole first, as a sequence is (with
    the cache; its own sensor size wins), then handed on in chunks."""
    stream = None
    if os.fspath(source) == "-":
        stream = open(sys.stdin.fileno(), "rb", buffering=0, closefd=False)  # unbuffered: a read returns what came
        stream.name = "<stdin>"
        _enlarge_pipe(stream.fileno())
    try:
        if stream is None:
            _refuse_bag_without_metadata(source)
        is_bag = stream is None and _is_bag(source)
        if not sort and not is_bag:
            yield from iter_events(stream or source, sensor_size=sensor_size, progress=progress)
            return
        if stream is not None or not (Path(source).is_dir() or zips.is_zip(source) or is_bag):
            events, size = read_events(stream or source, sensor_size=sensor_size, sort=True, progress=progress)
        else:
            seq = read_sequence(source, sensor_size=sensor_size, sort=sort, use_cache=use_cache,
                                require_groundtruth=False, progress=progress)
            events, size = seq.events, (seq.width, seq.height)
        for start in range(0, len(events), chunk_events):
            yield events.slice(start, start + chunk_events), size
    finally:
        if stream is not None:
            stream.close()


def _enlarge_pipe(fd: int, size: int = 1 << 20) -> None:
    """Let a pipe hold ``size`` bytes (Linux; 64 KiB by default) where it is one: a relocalizer
    that falls behind then reads more at a time, so it predicts in larger, faster batches."""
    import fcntl
    import stat

    try:
        if stat.S_ISFIFO(os.fstat(fd).st_mode) and hasattr(fcntl, "F_SETPIPE_SZ"):
            fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, size)
    except OSError:  # over /proc/sys/fs/pipe-max-size, or not allowed: keep the pipe as it is
        pass


# ------------------------------------------------------------------------------- converting
class Conversion(NamedTuple):
    """What :func:`convert_to_hdf5` or :func:`convert_to_text` wrote (``path``: the file or
    folder)."""

    path: Path
    num_events: int
    num_poses: int
    width: int
    height: int
    time_unit: str
    size_bytes: int


def convert_to_hdf5(
    source: str | os.PathLike,
    out: str | os.PathLike,
    *,
    sensor_size: tuple[int, int] | None = None,
    sort: bool = False,
    use_cache: bool = True,
    compression: str = hdf5.DEFAULT_COMPRESSION,
    progress: bool = False,
    groundtruth: str | os.PathLike | None = None,
    groundtruth_topic: str | None = None,
    force: bool = False,
    time_unit: str = "us",
) -> Conversion:
    """Write the events of ``source`` into the HDF5 file ``out``
    (:func:`eventpose.io.hdf5.write_hdf5_events`; ``time_unit`` "us", DSEC's whole microseconds, or
    "exact").

    ``source`` is a sequence (a folder, a .zip, a ROS .bag or an HDF5 file, read by
    :func:`read_sequence` without requiring ground truth; its poses and calibration are written
    too) or an events file (events.txt, read by :func:`read_events`); ``groundtruth``, a
    separate ground-truth file whose poses are written instead (:func:`pair_groundtruth`;
    ``groundtruth_topic``, the pose topic of a ground-truth bag). An ``out`` that exists is an
    InputError before anything is read, unless ``force``
    (:func:`eventpose.atomic.check_output`); the whole source is read before ``out`` is
    written. ``out`` that is the source (or the ground-truth file) itself, or a folder that holds
    it, is an InputError, ``force`` or not (:func:`check_not_source`).
    """
    check_not_source(out, source, groundtruth)
    check_output(out, force=force, kind="file")
    seq = read_event_source(source, sensor_size=sensor_size, sort=sort, use_cache=use_cache, progress=progress,
                            groundtruth=groundtruth, groundtruth_topic=groundtruth_topic)
    path = hdf5.write_hdf5_events(out, seq.events, (seq.width, seq.height), poses=seq.poses,
                                  calibration=seq.calibration, compression=compression, progress=progress,
                                  time_unit=time_unit)
    return Conversion(path, len(seq.events), 0 if seq.poses is None else len(seq.poses), seq.width, seq.height,
                      hdf5.events_time_unit(path), os.path.getsize(path))


#: the decimals of the times in the text layout's events.txt and groundtruth.txt
TEXT_TIME_DECIMALS = 9


def convert(source: str | os.PathLike, out: str | os.PathLike, **options) -> Conversion:
    """:func:`convert_to_hdf5` when ``out`` ends in .h5/.hdf5/.he5/.hdf, else
    :func:`convert_to_text` (``out`` a folder); ``options`` are theirs (``compression`` is
    HDF5's alone)."""
    if Path(out).suffix.lower() in hdf5.HDF5_SUFFIXES:
        return convert_to_hdf5(source, out, **options)
    if options.pop("compression", hdf5.DEFAULT_COMPRESSION) != hdf5.DEFAULT_COMPRESSION:
        raise InputError("--compression applies to HDF5 output (an .h5 file) only", path=out)
    if options.pop("time_unit", "us") != "us":
        raise InputError("--time-unit applies to HDF5 output (an .h5 file) only", path=out)
    return convert_to_text(source, out, **options)


def convert_to_text(
    source: str | os.PathLike,
    out: str | os.PathLike,
    *,
    sensor_size: tuple[int, int] | None = None,
    sort: bool = False,
    use_cache: bool = True,
    progress: bool = False,
    groundtruth: str | os.PathLike | None = None,
    groundtruth_topic: str | None = None,
    force: bool = False,
) -> Conversion:
    """Write ``source`` (as :func:`convert_to_hdf5` reads it) into the folder ``out`` in the
    Event Camera Dataset's text layout (:func:`eventpose.io.ecd.write_sequence`): events.txt
    with a ``width height`` first line (so the sensor size comes back), groundtruth.txt when
    there are poses, calib.txt when there is a calibration.

    Exact: reading ``out`` gives back the same float64 times, pixels, polarities, poses and
    calibration. events.txt and groundtruth.txt hold times with 9 decimals, so a time that no
    9-decimal number gives back (float seconds finer than a nanosecond) is an InputError naming
    the first (convert to HDF5 instead, which keeps any float64).

    ``out`` appears whole when complete (:func:`eventpose.atomic.atomic_folder`); one that holds
    anything already is an InputError before anything is read, unless ``force``, which replaces
    it whole (nothing of it is left to be read back as this sequence's). ``out`` that is the
    source or holds it is an InputError, ``force`` or not (:func:`check_not_source`)."""
    out = Path(out)
    check_not_source(out, source, groundtruth)
    if out.exists() and not out.is_dir():
        raise InputError("--out must be a folder (the text layout) or an .h5 file (HDF5)", path=out)
    check_output(out, force=force)
    seq = read_event_source(source, sensor_size=sensor_size, sort=sort, use_cache=use_cache, progress=progress,
                            groundtruth=groundtruth, groundtruth_topic=groundtruth_topic)
    _check_text_exact(seq.events.t, source, "event")
    if seq.poses is not None:
        _check_text_exact(seq.poses.t, groundtruth or source, "pose")
    files = {ecd.EVENTS_FILE: True, ecd.GROUNDTRUTH_FILE: seq.poses is not None,
             ecd.CALIBRATION_FILE: seq.calibration is not None}
    with atomic_folder(out, force=force) as tmp:
        ecd.write_sequence(tmp, seq, write_header=True)
    size = sum(os.path.getsize(out / name) for name, written in files.items() if written)
    return Conversion(out, len(seq.events), 0 if seq.poses is None else len(seq.poses), seq.width, seq.height,
                      f"s, {TEXT_TIME_DECIMALS} decimals", size)


def check_not_source(out: str | os.PathLike, *sources: str | os.PathLike | None) -> None:
    """Refuse an output ``out`` that would write onto what it is made from: InputError naming
    ``out`` when it is one of ``sources`` (the same file or folder, through links too) or a
    folder that holds one (replacing it whole would remove the source). Checked before anything
    is read, ``--force`` or not; an output inside a source folder is fine (nothing of the
    source is written)."""
    refuse_link_loop(out, *sources)
    target = Path(os.path.abspath(out))
    resolved = target.resolve()
    for source in sources:
        if source is None or os.fspath(source) == "-":
            continue
        src = Path(os.path.abspath(source)).resolve()
        same = resolved == src
        if not same and target.exists() and src.exists():
            with contextlib.suppress(OSError):
                same = os.path.samefile(target, src)
        if same:
            raise InputError("is the conversion's own source: write it elsewhere (--force does not apply)",
                             path=out)
        if resolved in src.parents:
            raise InputError("holds the conversion's source, which writing it would replace: write it elsewhere "
                             "(--force does not apply)", path=out, value=os.fspath(source))


def _check_text_exact(t, source, what: str, chunk: int = 1 << 22) -> None:
    """InputError at the first time of ``t`` that its text (9 decimals) does not give back:
    each is written as its writer writes it (events: :func:`eventpose.io.text.format_nanoseconds`;
    poses: :func:`eventpose.io.text.format_float_lines`) and parsed again, correctly rounded as
    the readers parse it."""
    import pyarrow as pa
    import pyarrow.compute as pc

    for start in range(0, len(t), chunk):
        part = np.asarray(t[start:start + chunk], dtype=np.float64)
        if what == "event":
            written = text.format_nanoseconds(text.time_nanoseconds(part))
            back = pc.cast(written, pa.float64()).to_numpy(zero_copy_only=False)
        else:
            back = np.array([float(f"{v:.{TEXT_TIME_DECIMALS}f}") for v in part.tolist()])
        bad = back != part
        if bad.any():
            j = start + int(np.flatnonzero(bad)[0])
            raise InputError(f"{what} {j} has a time that {TEXT_TIME_DECIMALS} decimals do not give back exactly "
                             "(finer than a nanosecond): convert to HDF5 (--out FILE.h5 --time-unit exact), which keeps it",
                             path=source, value=repr(float(t[j])))


def read_event_source(source: str | os.PathLike, *, sensor_size: tuple[int, int] | None = None, sort: bool = False,
                      use_cache: bool = True, progress: bool = False, groundtruth: str | os.PathLike | None = None,
                      groundtruth_topic: str | None = None) -> Sequence:
    """Any source of events as a :class:`Sequence`, its ground truth optional (what the commands
    that need no poses read: inspect, images, convert): a sequence source (a folder, a .zip, a
    bag, an HDF5 or camera file) read by :func:`read_sequence` without requiring ground truth,
    an events file (events.txt) as a sequence of its events alone (named by its stem); then
    paired with ``groundtruth`` (its pose topic ``groundtruth_topic``) when given."""
    _check_groundtruth_topic(groundtruth, groundtruth_topic)
    source_path = Path(source)
    if (source_path.is_dir() or hdf5.is_hdf5_file(source_path) or _is_bag(source_path) or zips.is_zip(source_path)
            or camera.is_camera_file(source_path)):
        seq = read_sequence(source_path, sensor_size=sensor_size, sort=sort, use_cache=use_cache,
                            require_groundtruth=False, progress=progress)
    else:
        events, (width, height) = read_events(source_path, sensor_size=sensor_size, sort=sort, progress=progress)
        seq = Sequence(source_path.stem, events, None, None, width, height, source_path)
    return seq if groundtruth is None else pair_groundtruth(seq, groundtruth, pose_topic=groundtruth_topic)
