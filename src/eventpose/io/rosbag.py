"""ROS bags of event cameras: the Event Camera Dataset's ``.bag`` files, recordings made with the
rpg_dvs_ros driver (ROS 1) and ROS 2 bags of the same messages, read into a
:class:`~eventpose.types.Sequence`.

ROS 1 bags (format 2.0, what ``rosbag record`` writes) and ROS 2 bags (a folder with
metadata.yaml, or its .db3 or .mcap file alone; sqlite3 or MCAP storage, what ``ros2 bag record``
writes) are read with the same topic choices and the same checks; ROS 2 messages are CDR
(:mod:`eventpose.io.cdr` parses the event arrays). Reading needs the pure-Python ``rosbags``
(the ``formats`` extra, ``pip install 'eventpose[formats]'``), imported only when a bag is read.

Topics (each can be named instead):

- events: the first topic of type ``dvs_msgs/EventArray`` (else of another ``*/EventArray`` with
  the same kind of layout, such as ``prophesee_event_msgs`` or ``dv_ros_msgs``);
- ground truth: ``/optitrack/davis`` when it is a pose, else the first ``geometry_msgs/PoseStamped``
  topic, else the first ``PoseWithCovarianceStamped``, ``nav_msgs/Odometry`` or
  ``TransformStamped`` one; its header stamp is the pose's time;
- calibration: ``<events namespace>/camera_info`` (``/dvs/camera_info``), else the first
  ``sensor_msgs/CameraInfo``: K and the first five of D (k1 k2 p1 p2 k3), as calib.txt has them;
- images, IMU: used only for the time origin; everything else is ignored.

A bag of poses alone (mocap recorded apart from the events) gives its ground truth through
:func:`read_bag_poses` (``--groundtruth mocap.bag``): the same topic choice, absolute stamps.

Speed: event messages are not deserialized into objects. Each one is parsed from its serialized
bytes with numpy, following a layout compiled from the message definition stored in the bag
(for ``dvs_msgs/EventArray``: Header, uint32 height, uint32 width, then a uint32 count and packed
13-byte events ``uint16 x, uint16 y, uint32 sec, uint32 nsec, uint8 polarity``), straight into
preallocated columns. The events are cached like a sequence folder's (:mod:`eventpose.io.cache`),
together with the poses and the calibration, so a second read only memory-maps them (a ROS 2
bag folder is keyed by its one storage file; one split over several files is not cached).

Time origin: the dataset's text files were written from these bags by rpg_dvs_ros's
``extract_davis_bag_files.py --reset_time``, which subtracts the earliest of: the first event's
stamp of each event message and the header stamps of the images, IMU samples and depth maps
(not of the ground truth). ``time_origin="dataset"`` (the default) does the same, taking the
``sensor_msgs/Image`` and ``sensor_msgs/Imu`` topics under the events topic's namespace
(``/dvs/``), so that a bag and the dataset's txt files of a sequence give the same times. This
rests on the script and on one published check (rpg_dvs_ros issue 79: the script run on
slider_depth.bag writes events from 0.003811000 s, the first line of the dataset's
slider_depth/events.txt), not on a comparison of every sequence here. ``"first_event"`` starts at
the first event, ``"absolute"`` keeps the ROS stamps (seconds since 1970; float64 resolves them
to about 0.2 µs). Relative times are exact: nanoseconds are subtracted as integers, then divided
once, which gives the same float64 as the txt's 9 decimals.

Sensor size: the event messages' ``width`` and ``height`` (else the CameraInfo's), which win over
``sensor_size`` as an events.txt's ``width height`` line does; ``sensor_size`` (else 240 x 180)
applies when the bag gives none.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import sqlite3
import struct
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eventpose.errors import InputError, one_line, require_extra
from eventpose.io import cache, cdr, columns
from eventpose.io.columns import ReadOptions
from eventpose.progress import progress_bar
from eventpose.types import Calibration, EventArray, PoseArray, Sequence

log = logging.getLogger(__name__)

ROS1_MAGIC = b"#ROSBAG V2.0\n"
EVENT_ARRAY_TYPE = "dvs_msgs/msg/EventArray"
#: pose types -> whether a string (child_frame_id) stands between the header and the 7 numbers
POSE_TYPES = {
    "geometry_msgs/msg/PoseStamped": False,
    "geometry_msgs/msg/PoseWithCovarianceStamped": False,
    "nav_msgs/msg/Odometry": True,
    "geometry_msgs/msg/TransformStamped": True,
}
PREFERRED_POSE_TOPIC = "/optitrack/davis"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
#: besides the events, the types whose header stamps set the dataset's time origin
ORIGIN_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/Imu")
TIME_ORIGINS = ("dataset", "first_event", "absolute")

#: rpg_dvs_ros's definitions, for a bag that stores none
DVS_EVENT_MSG = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
DVS_EVENT_ARRAY_MSG = ("std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"
                       "================================================================================\n"
                       "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
                       "================================================================================\n"
                       "MSG: dvs_msgs/Event\n" + DVS_EVENT_MSG)
#: the same, as a ROS 2 port of the driver declares them (ROS 2's Header has no seq)
DVS_EVENT_ARRAY_MSG_ROS2 = ("std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"
                            "================================================================================\n"
                            "MSG: dvs_msgs/Event\nuint16 x\nuint16 y\nbuiltin_interfaces/Time ts\nbool polarity\n")
#: a ROS 1 bag's file
ROS1_SUFFIX = ".bag"
#: a ROS 2 bag's storage files
ROS2_STORAGE_SUFFIXES = (".db3", ".mcap")

_NS = 1_000_000_000
_CACHE_VERSION = "rosbag-2"  # 2: the poses and calibration inside the cache entry
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<II")  # sec, nsec after a header's uint32 seq
_POSE = struct.Struct("<7d")
# rosbags' parse-tree node kinds (rosbags.interfaces.Nodetype, an IntEnum)
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4
_HEADER = "std_msgs/msg/Header"
_TIME = "builtin_interfaces/msg/Time"
_DURATION = "builtin_interfaces/msg/Duration"
#: ROS base type -> (struct code, numpy dtype)
_FIXED = {
    "bool": ("B", "u1"), "byte": ("B", "u1"), "char": ("B", "u1"), "int8": ("b", "i1"), "uint8": ("B", "u1"),
    "int16": ("h", "<i2"), "uint16": ("H", "<u2"), "int32": ("i", "<i4"), "uint32": ("I", "<u4"),
    "int64": ("q", "<i8"), "uint64": ("Q", "<u8"), "float32": ("f", "<f4"), "float64": ("d", "<f8"),
}


# ------------------------------------------------------------------------------------ public
def bag_kind(path: str | os.PathLike | object) -> str | None:
    """``"ros1"`` for a ``.bag`` (or any file that starts like a ROS 1 bag), ``"ros2"`` for a
    ROS 2 bag (a folder with metadata.yaml, a .db3 or .mcap), else None. Streams and pipes are
    never bags (nothing is read from them). (A sequence folder that also holds a metadata.yaml
    is a sequence: :mod:`eventpose.io.sources` decides.)"""
    if hasattr(path, "readinto") or hasattr(path, "read"):
        return None
    p = Path(path)
    if p.is_dir():
        return "ros2" if (p / "metadata.yaml").is_file() else None
    suffix = p.suffix.lower()
    if suffix in ROS2_STORAGE_SUFFIXES:
        return "ros2"
    if suffix == ROS1_SUFFIX:
        return "ros1"
    if not p.is_file():
        return None
    try:
        with open(p, "rb") as f:
            return "ros1" if f.read(len(ROS1_MAGIC)) == ROS1_MAGIC else None
    except OSError:
        return None


def read_bag(
    path: str | os.PathLike,
    *,
    events_topic: str | None = None,
    pose_topic: str | None = None,
    camera_info_topic: str | None = None,
    sensor_size: tuple[int, int] | None = None,
    time_origin: str = "dataset",
    sort: bool = False,
    use_cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
    require_groundtruth: bool = True,
    progress: bool = False,
) -> Sequence:
    """Read a ROS 1 or ROS 2 bag into a :class:`Sequence` named by the bag's stem (a ROS 2
    bag: its folder, or its .db3 or .mcap file).

    Events: ``t`` float64 s from ``time_origin`` (see the module doc: by default the same times
    as the dataset's txt files), ``x``/``y`` uint16, ``p`` int8 ±1 (the message's bool polarity).
    Poses: the ground-truth topic's header stamps on the same clock, positions in metres,
    quaternions (qx, qy, qz, qw) normalised and canonical (qw >= 0). Calibration from CameraInfo
    when the bag has one with a non-zero K.

    Times must not go backwards, within or across messages, unless ``sort=True`` (which sorts the
    events stably by time); ground-truth stamps must be strictly increasing. The events, poses and
    calibration are cached (``use_cache``, ``cache_dir``: as :func:`eventpose.io.read_sequence`),
    keyed by the bag's fingerprint (size, mtime, inode, sampled content) and by the options that change them.

    Raises InputError naming the bag and, where it applies, the topic, the 1-based message number
    on that topic, the event in it and the value: a pixel outside the sensor, a time going
    backwards, a quaternion more than 1 % off unit, a truncated message; also for no event topic
    (listing the bag's topics), no ground-truth topic when ``require_groundtruth``, a topic named
    that is missing or of another type, an empty or damaged bag, or rosbags missing.

    >>> seq = read_bag("shapes_6dof.bag")                       # doctest: +SKIP
    >>> seq.shape, seq.calibration is not None                 # doctest: +SKIP
    ((180, 240), True)
    """
    options = ReadOptions(sensor_size=sensor_size, sort=sort, use_cache=use_cache, cache_dir=cache_dir,
                          require_groundtruth=require_groundtruth, progress=progress)
    return read_bag_sequence(path, options, events_topic=events_topic, pose_topic=pose_topic,
                             camera_info_topic=camera_info_topic, time_origin=time_origin)


def read_bag_sequence(
    path: str | os.PathLike,
    options: ReadOptions = ReadOptions(),
    *,
    events_topic: str | None = None,
    pose_topic: str | None = None,
    camera_info_topic: str | None = None,
    time_origin: str = "dataset",
) -> Sequence:
    """:func:`read_bag` with the reading options in one :class:`~eventpose.io.columns.ReadOptions`
    (as :func:`eventpose.io.read_sequence` reads a bag: default topics and time origin); the
    events, poses and calibration go through :func:`eventpose.io.cache.read_through`."""
    path = Path(path)
    _check_time_origin(time_origin)
    options = dataclasses.replace(options, sensor_size=options.checked_sensor_size())
    topics = (events_topic, pose_topic, camera_info_topic)
    key = _BagCacheOptions(sort=bool(options.sort), sensor_size=options.sensor_size, bag_name=path.name,
                           topics=topics, time_origin=time_origin)

    def read() -> cache.CacheEntry:
        return _read(path, options=options, events_topic=events_topic, pose_topic=pose_topic,
                     camera_info_topic=camera_info_topic, time_origin=time_origin, poses=True, warn_sensor_size=True)

    source = _cache_source(path)
    entry = cache.read_through(source or path, key, read, use_cache=options.use_cache and source is not None,
                               cache_dir=options.cache_dir,
                               accept=lambda e: e.poses is not None or not options.require_groundtruth)
    width, height = entry.sensor_size
    return Sequence(path.stem, entry.events, entry.poses, entry.calibration, width, height, path)


def read_bag_events(
    path: str | os.PathLike,
    *,
    events_topic: str | None = None,
    sensor_size: tuple[int, int] | None = None,
    time_origin: str = "dataset",
    sort: bool = False,
    progress: bool = False,
    warn_sensor_size: bool = True,
) -> tuple[EventArray, tuple[int, int]]:
    """The events of a ROS bag and the sensor size ``(width, height)``, as :func:`read_bag`
    reads them (same topics, time origin, validation and errors), without the ground truth,
    calibration or cache. ``warn_sensor_size=False`` lets the bag's size win silently."""
    _check_time_origin(time_origin)
    options = ReadOptions(sensor_size=None if sensor_size is None else columns.check_sensor_size(sensor_size),
                          sort=sort, progress=progress, require_groundtruth=False)
    contents = _read(Path(path), options=options, events_topic=events_topic, pose_topic=None, camera_info_topic=None,
                     time_origin=time_origin, poses=False, warn_sensor_size=warn_sensor_size)
    return contents.events, contents.sensor_size


def read_bag_poses(path: str | os.PathLike, *, pose_topic: str | None = None) -> PoseArray:
    """The ground truth of a ROS 1 or ROS 2 bag alone, for a recording whose events come from
    elsewhere (``--groundtruth mocap.bag`` beside an aedat4 or RAW file): the pose topic chosen
    as :func:`read_bag` chooses it (``pose_topic``, else ``/optitrack/davis``, else the first
    PoseStamped, PoseWithCovarianceStamped, Odometry or TransformStamped topic), validated and
    canonical as :func:`read_bag`'s poses. The bag need hold no events (none are read).

    Times: the header stamps in absolute seconds (since 1970, as ROS stamps them; float64
    resolves them to about 0.2 µs). The time origins of :func:`read_bag` need the bag's events,
    so none is applied: the poses pair with events on the same absolute clock (a DV aedat4's,
    a bag's read with ``time_origin="absolute"``).

    Raises InputError naming the bag: no pose topic (listing the bag's topics), a topic named
    that is missing or no pose, no poses on it, a truncated message (the topic and the 1-based
    message number), a quaternion more than 1 % off unit, stamps not strictly increasing, a
    damaged bag, or rosbags missing.
    """
    path = Path(path)
    dialect = _import_rosbags(path, ros2=bag_kind(path) == "ros2")
    with _open_bag(path, dialect) as reader:
        topics = _Topics(reader, path)
        topic = _choose_pose(topics, pose_topic, True, hint="--groundtruth needs one")
        connections = topics.by_topic[topic]
        for conn in connections:
            _check_standard(conn, dialect, path)
        child = POSE_TYPES[topics.kind_of[topic]]
        stamps, values = [], []
        count = _MessageCount(topic)
        with _bag_errors(path, dialect, count):
            for conn, _, data in _library_messages(reader, connections):
                count.add(conn.topic)
                stamp, value = _parse_pose(data, child, cdr=dialect.ros2)
                stamps.append(stamp)
                values.append(value)
    poses = _pose_array(path, topic, stamps, values, None, None)
    if poses is None:
        raise InputError(f"no poses on {topic}", path=path)
    log.info("%s: %d poses on %s (absolute stamps)", path, len(poses), topic)
    return poses


def _check_time_origin(time_origin: str) -> None:
    if time_origin not in TIME_ORIGINS:
        raise ValueError(f"time_origin must be one of {', '.join(TIME_ORIGINS)}, got {time_origin!r}")


# ------------------------------------------------------------------------------ the layout
class _Unsupported(Exception):
    """A message definition the fast parser cannot follow (the reason)."""


class _BadMessage(Exception):
    """A message whose bytes do not fit its definition (what is wrong)."""


@dataclass(frozen=True)
class EventLayout:
    """Where the fields of a serialized event-array message are, compiled from its definition.

    ``prefix``: what comes before the events, in order: ``("header",)`` (uint32 seq, time stamp,
    string frame_id), ``("string",)``, ``("skip", nbytes)``, ``("field", name, struct)``; then
    a uint32 count and ``count`` packed records of ``record`` (a numpy structured dtype, no
    padding, as ROS 1 serializes). ``time`` names the record's (seconds, nanoseconds) fields, or
    one field of integer nanoseconds (``nsec`` None).
    """

    msgtype: str
    prefix: tuple
    record: np.dtype
    x: str
    y: str
    polarity: str
    sec: str
    nsec: str | None
    cdr: cdr.CdrEventLayout | None = None  # a ROS 2 message's layout (then ``prefix`` is its ops)

    def parse(self, data: bytes | memoryview) -> tuple[np.ndarray | dict, int, int]:
        """``(records (count,), width, height)`` of one message's bytes; width and height are 0
        where the type has none. The records are a read-only view of ``data`` (a ROS 2 one: a
        dict of columns, :meth:`eventpose.io.cdr.CdrEventLayout.parse`)."""
        if self.cdr is not None:
            try:
                return self.cdr.parse(data)
            except cdr.BadCdrMessage as err:
                raise _BadMessage(str(err)) from None
        off, width, height = 0, 0, 0
        try:
            for op in self.prefix:
                kind = op[0]
                if kind == "header":
                    (length,) = _U32.unpack_from(data, off + 12)
                    off += 16 + length
                elif kind == "string":
                    (length,) = _U32.unpack_from(data, off)
                    off += 4 + length
                elif kind == "skip":
                    off += op[1]
                else:
                    (value,) = op[2].unpack_from(data, off)
                    off += op[2].size
                    if op[1] == "width":
                        width = int(value)
                    elif op[1] == "height":
                        height = int(value)
            (count,) = _U32.unpack_from(data, off)
        except struct.error:
            raise _BadMessage(f"truncated before its events ({len(data)} bytes)") from None
        off += 4
        end = off + count * self.record.itemsize
        if end > len(data):
            raise _BadMessage(f"{count} events need {end} bytes, the message has {len(data)}")
        return np.frombuffer(data, self.record, count, off), width, height


def compile_event_layout(types: dict, msgtype: str, *, ros2: bool = False) -> EventLayout:
    """The :class:`EventLayout` of ``msgtype`` from parse trees (``{name: (constants, fields)}``,
    as ``rosbags.typesys.get_types_from_msg`` gives for a bag's stored definition). Supported:
    fixed-size fields, strings and a std_msgs/Header before one sequence of events whose fields
    are all fixed-size, with x, y, a polarity and a time stamp (``time`` or integer nanoseconds).
    ``ros2``: the message is ROS 2's (its Header has no seq; CDR serialization). Raises
    _Unsupported otherwise."""
    if msgtype not in types:
        raise _Unsupported(f"no definition of {_ros1_name(msgtype)}")
    prefix = []
    for name, (kind, info) in types[msgtype][1]:
        if kind == _SEQUENCE:
            (element_kind, element), _ = info
            if element_kind != _NAME or element not in types:
                raise _Unsupported(f"the sequence {name} does not hold messages")
            return _compile_record(types, msgtype, tuple(prefix), element, ros2)
        if kind == _NAME and info == _HEADER:
            header = types.get(_HEADER)
            expected = _ROS2_HEADER if ros2 else [("seq", (_BASE, ("uint32", 0))), *_ROS2_HEADER]
            if header is not None and [(n, d) for n, d in header[1]] != expected:
                raise _Unsupported(f"its std_msgs/Header is not ROS {2 if ros2 else 1}'s "
                                   f"({', '.join(n for n, _ in expected)})")
            prefix.append(("header",))
        elif kind == _NAME and info in (_TIME, _DURATION):
            prefix.append(("skip", 8, 4))
        elif kind == _BASE and info[0] == "string":
            prefix.append(("string",))
        elif kind == _BASE and info[0] in _FIXED:
            prefix.append(("field", name, struct.Struct("<" + _FIXED[info[0]][0])))
        elif kind == _ARRAY and info[0][0] == _BASE and info[0][1][0] in _FIXED:
            size = np.dtype(_FIXED[info[0][1][0]][1]).itemsize
            prefix.append(("skip", size * info[1], size))
        else:
            raise _Unsupported(f"the field {name} before the events is not a fixed-size value, string or header")
    raise _Unsupported("no sequence of events")


_ROS2_HEADER = [("stamp", (_NAME, _TIME)), ("frame_id", (_BASE, ("string", 0)))]


def _compile_record(types, msgtype, prefix, element, ros2: bool) -> EventLayout:
    names, formats, time = [], [], None
    for name, (kind, info) in types[element][1]:
        if kind == _BASE and info[0] in _FIXED:
            names.append(name)
            formats.append(_FIXED[info[0]][1])
        elif kind == _NAME and info in (_TIME, _DURATION):
            names += [f"{name}.sec", f"{name}.nsec"]
            formats += ["<u4" if info == _TIME and not ros2 else "<i4", "<u4"]  # ROS 2's sec is int32
            if info == _TIME and time is None:
                time = (f"{name}.sec", f"{name}.nsec")
        else:
            raise _Unsupported(f"the event field {name} is not a fixed-size value or a time")
    record = np.dtype({"names": names, "formats": formats})
    if time is None:
        stamp = next((n for n in ("ts", "time", "t", "timestamp") if n in names
                      and record[n].kind in "iu" and record[n].itemsize == 8), None)
        if stamp is None:
            raise _Unsupported("the events have no time stamp (a time, or nanoseconds in a 64-bit integer)")
        time = (stamp, None)
    polarity = next((n for n in ("polarity", "p", "pol") if n in names), None)
    for field, label in (("x", "x"), ("y", "y"), (polarity, "polarity")):
        if field is None or record[field].kind not in "biu":
            raise _Unsupported(f"the events have no integer or bool {label}")
    layout = cdr.CdrEventLayout(prefix, tuple(zip(names, formats))) if ros2 else None
    return EventLayout(msgtype, prefix, record, "x", "y", polarity, time[0], time[1], layout)


# ---------------------------------------------------------------------------- reading a bag
@dataclass(frozen=True)
class _Plan:
    events_topic: str
    layout: EventLayout
    event_ids: frozenset
    pose_topic: str | None
    pose_child: bool
    pose_ids: frozenset
    origin_ids: frozenset
    connections: tuple  # all the connections the main pass reads
    camera_info: object  # a connection, or None


@dataclass(frozen=True)
class _Dialect:
    """What differs between a ROS 1 and a ROS 2 bag: the reader, its error, the typestore of the
    standard messages, how a stored definition is parsed and a message deserialized."""

    ros2: bool
    reader: type
    reader_error: type
    store: object
    get_types_from_msg: object
    get_types_from_idl: object

    @property
    def label(self) -> str:
        return "ROS 2" if self.ros2 else "ROS 1"

    def types_of(self, definition: str, msgtype: str, *, idl: bool = False) -> dict:
        return (self.get_types_from_idl(definition) if idl else self.get_types_from_msg(definition, msgtype))

    def deserialize(self, data, msgtype: str):
        return (self.store.deserialize_cdr(data, msgtype) if self.ros2
                else self.store.deserialize_ros1(data, msgtype))


def _import_rosbags(path: Path, *, ros2: bool = False) -> _Dialect:
    bags = require_extra("rosbags.rosbag2" if ros2 else "rosbags.rosbag1", "formats", "reading ROS bags", path=path)
    typesys = require_extra("rosbags.typesys", "formats", "reading ROS bags", path=path)
    store = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE if ros2 else typesys.Stores.ROS1_NOETIC)
    return _Dialect(ros2, bags.Reader, bags.ReaderError, store, typesys.get_types_from_msg, typesys.get_types_from_idl)


#: what a damaged bag raises from inside rosbags besides its ReaderError (sqlite3's for a
#: damaged .db3; the MCAP reader's struct, zstd and lz4 errors are among these or ValueError)
_DAMAGE = (struct.error, AssertionError, EOFError, KeyError, IndexError, OSError, RuntimeError, sqlite3.Error)


class _Damaged(Exception):
    """A failure inside rosbags while it read a bag's records: the bag is damaged or truncated
    (a flipped length field gives an OverflowError or a MemoryError, a cut MCAP chunk a
    SerdeError, a cut .db3 apsw's CorruptError); ``str()`` is ``rosbags: <its reason>``."""

    def __init__(self, err: BaseException) -> None:
        super().__init__(f"rosbags: {one_line(err)}")


def _library_messages(reader, connections):
    """``reader.messages(connections=...)``, whose every failure inside rosbags (anything but a
    PermissionError, which the CLI reports as such) is a :class:`_Damaged`: the reading
    boundary, so that the parsing of eventpose's own, between two messages, is not covered."""
    messages = iter(reader.messages(connections=connections))
    try:
        while True:
            try:
                item = next(messages)
            except StopIteration:
                return
            except PermissionError:
                raise
            except Exception as err:  # rosbags' own reading of a damaged file: any type at all
                raise _Damaged(err) from err
            yield item
    finally:
        close = getattr(messages, "close", None)
        if close is not None:
            with contextlib.suppress(Exception):
                close()


@contextmanager
def _open_bag(path: Path, dialect: _Dialect):
    if path.is_dir() and not dialect.ros2:
        raise InputError("is a folder, not a ROS 1 bag", path=path)
    if not path.exists():
        raise InputError("no such file", path=path)
    try:
        reader = dialect.reader(path)
        reader.open()
    except PermissionError:
        raise
    except Exception as err:  # rosbags' reading of the header, index or metadata: any type when damaged
        raise InputError(f"not a readable {dialect.label} bag: damaged, truncated or not a bag "
                         f"(rosbags: {one_line(err)})", path=path) from None
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):  # a damaged file's close must not hide what reading it said
            reader.close()


def _read(path: Path, *, options: ReadOptions, events_topic: str | None, pose_topic: str | None,
          camera_info_topic: str | None, time_origin: str, poses: bool, warn_sensor_size: bool) -> cache.CacheEntry:
    """The events (and with ``poses``, the ground truth and calibration) of the bag ``path``;
    ``options``' sensor size is checked already."""
    dialect = _import_rosbags(path, ros2=bag_kind(path) == "ros2")
    require_poses = options.require_groundtruth
    with _open_bag(path, dialect) as reader:
        plan = _plan(reader, path, dialect, events_topic=events_topic, pose_topic=pose_topic,
                     camera_info_topic=camera_info_topic, poses=poses, require_poses=require_poses,
                     sensor_origin=time_origin == "dataset")
        calibration, info_size = None, None
        if plan.camera_info is not None:
            calibration, info_size = _read_camera_info(reader, plan.camera_info, dialect, path)
        reading = _EventReading(path, plan, options.sensor_size, info_size, options.sort, warn_sensor_size)
        pose_ns, pose_values = [], []
        origin_ns = None
        count = _MessageCount(plan.events_topic)
        bar = progress_bar(sum(c.msgcount for c in plan.connections), unit="msg", unit_scale=True, desc=path.name,
                           enabled=options.progress)
        try:
            with _bag_errors(path, dialect, count):
                for conn, _, data in _library_messages(reader, plan.connections):
                    if bar is not None:
                        bar.update(1)
                    count.add(conn.topic)
                    if conn.id in plan.event_ids:
                        reading.add(data)
                    elif conn.id in plan.pose_ids:
                        stamp, values = _parse_pose(data, plan.pose_child, cdr=dialect.ros2)
                        pose_ns.append(stamp)
                        pose_values.append(values)
                    else:  # a sensor header stamp, for the dataset's origin (at byte 4 in both:
                        # after ROS 1's seq, after ROS 2's encapsulation header)
                        sec, nsec = _unpack(_STAMP, data, 4)
                        stamp = sec * _NS + nsec
                        origin_ns = stamp if origin_ns is None else min(origin_ns, stamp)
        finally:
            if bar is not None:
                bar.close()
    events, size, base_sec, first_ns = reading.finish()
    origin = {"dataset": first_ns if origin_ns is None else min(first_ns, origin_ns),
              "first_event": first_ns, "absolute": None}[time_origin]
    _to_seconds(events.t, base_sec, origin)
    log.info("%s: %d events on %s, time origin %s", path, len(events), plan.events_topic,
             "absolute" if origin is None else f"{_stamp_text(origin)} s")
    if options.sort and reading.num_backwards:
        events = columns.sort_events_by_time(events, f"{path}: {plan.events_topic}", reading.num_backwards)
    pose_array = None
    if poses and plan.pose_topic is not None:
        pose_array = _pose_array(path, plan.pose_topic, pose_ns, pose_values, base_sec, origin)
        if pose_array is None and require_poses:
            raise InputError(f"no poses on {plan.pose_topic} ({columns.GROUNDTRUTH_HINT})", path=path)
    return cache.CacheEntry(events, size, pose_array, calibration)


class _MessageCount:
    """The messages read so far on each topic, and the topic of the last: where a bag went
    wrong, for the messages of :func:`_bag_errors`."""

    def __init__(self, topic: str) -> None:
        self.topic = topic
        self.numbers: dict[str, int] = {}

    def add(self, topic: str) -> None:
        self.topic = topic
        self.numbers[topic] = self.numbers.get(topic, 0) + 1

    @property
    def here(self) -> int:
        return self.numbers.get(self.topic, 0)


@contextmanager
def _bag_errors(path: Path, dialect: _Dialect, count: _MessageCount):
    """One-line InputErrors for what reading a bag's messages raises: a message that does not fit
    its layout (``topic message n: what``), a damaged bag (after which message of which topic)."""
    try:
        yield
    except _BadMessage as err:
        raise InputError(f"{count.topic} message {count.here}: {err}", path=path) from None
    except InputError:
        raise
    except _Damaged as err:
        raise InputError(f"damaged or truncated {dialect.label} bag after message {count.here} of {count.topic} "
                         f"({sum(count.numbers.values())} messages read; {err})", path=path) from None
    except (dialect.reader_error, *_DAMAGE, ValueError) as err:
        raise InputError(f"damaged or truncated {dialect.label} bag after message {count.here} of {count.topic} "
                         f"({sum(count.numbers.values())} messages read; rosbags: {one_line(err)})",
                         path=path) from None


def _unpack(layout: struct.Struct, data, offset: int) -> tuple:
    """``layout.unpack_from(data, offset)``; a message too short for it is a _BadMessage."""
    try:
        return layout.unpack_from(data, offset)
    except struct.error:
        raise _BadMessage(f"truncated ({len(data)} bytes)") from None


def _plan(reader, path: Path, dialect: _Dialect, *, events_topic: str | None, pose_topic: str | None,
          camera_info_topic: str | None, poses: bool, require_poses: bool, sensor_origin: bool) -> _Plan:
    """Choose the topics (see the module doc: :func:`_choose_events`, :func:`_choose_pose`,
    :func:`_choose_camera_info`) and compile the events' layout; with ``sensor_origin``, also
    read the image and IMU stamps of the dataset's time origin."""
    topics = _Topics(reader, path)
    events_topic, layout = _choose_events(topics, events_topic, dialect)
    chosen_pose = _choose_pose(topics, pose_topic, require_poses) if poses else None
    if chosen_pose is not None:
        for c in topics.by_topic[chosen_pose]:
            _check_standard(c, dialect, path)
    namespace = events_topic.rsplit("/", 1)[0] + "/"
    info = _choose_camera_info(topics, camera_info_topic, namespace, events_only=not poses)
    if info is not None and poses:
        _check_standard(info, dialect, path)
    # the dataset's time origin: sensor messages under the events' namespace
    origin = [c for t, conns in topics.by_topic.items() if sensor_origin and t.startswith(namespace)
              and topics.kind_of[t] in ORIGIN_TYPES for c in conns]
    event_conns = topics.by_topic[events_topic]
    pose_conns = topics.by_topic[chosen_pose] if chosen_pose is not None else []
    return _Plan(events_topic, layout, frozenset(c.id for c in event_conns), chosen_pose,
                 POSE_TYPES.get(topics.kind_of.get(chosen_pose), False), frozenset(c.id for c in pose_conns),
                 frozenset(c.id for c in origin), tuple(event_conns + pose_conns + origin), info)


class _Topics:
    """A bag's topics: their connections and message types, and the errors that name them."""

    def __init__(self, reader, path: Path) -> None:
        self.path = path
        self.by_topic: dict[str, list] = {}
        for conn in reader.connections:
            self.by_topic.setdefault(conn.topic, []).append(conn)
        self.kind_of = {topic: conns[0].msgtype for topic, conns in self.by_topic.items()}

    def listing(self) -> str:
        return ", ".join(f"{t} ({_ros1_name(m)})" for t, m in sorted(self.kind_of.items())) or "no topics"

    def named(self, topic: str) -> str:
        """``topic``, which the caller named: InputError when the bag has none, or it has
        messages of several types."""
        if topic not in self.by_topic:
            raise InputError(f"no topic {topic}; the bag has {self.listing()}", path=self.path)
        if len({c.msgtype for c in self.by_topic[topic]}) > 1:
            raise InputError(f"the topic {topic} has messages of several types", path=self.path,
                             value=", ".join(sorted({_ros1_name(c.msgtype) for c in self.by_topic[topic]})))
        return topic

    def of_type(self, msgtype: str) -> list[str]:
        return [t for t, m in self.kind_of.items() if m == msgtype]


def _choose_events(topics: _Topics, events_topic: str | None, dialect: _Dialect) -> tuple[str, EventLayout]:
    """The events topic (``events_topic``, else the first ``dvs_msgs/EventArray`` one, else the
    first of another ``*/EventArray``) and the layout compiled from its stored definition."""
    path = topics.path
    if events_topic is not None:
        topics.named(events_topic)
    else:
        candidates = (topics.of_type(EVENT_ARRAY_TYPE)
                      or [t for t, m in topics.kind_of.items() if m.endswith("/msg/EventArray")])
        if not candidates:
            raise InputError(f"no event topic ({_ros1_name(EVENT_ARRAY_TYPE)}); the bag has {topics.listing()}",
                             path=path)
        events_topic = candidates[0]
    conn = topics.by_topic[events_topic][0]
    definition = _definition(conn)
    if not definition.strip() and conn.msgtype == EVENT_ARRAY_TYPE:
        definition = DVS_EVENT_ARRAY_MSG_ROS2 if dialect.ros2 else DVS_EVENT_ARRAY_MSG
    try:
        types = dialect.types_of(definition, conn.msgtype, idl=_is_idl(conn))
        layout = compile_event_layout(types, conn.msgtype, ros2=dialect.ros2)
    except _Unsupported as err:
        raise InputError(f"{events_topic} ({_ros1_name(conn.msgtype)}) is not an event array eventpose can read: "
                         f"{err}", path=path) from None
    except Exception as err:  # rosbags' parser on a definition it cannot parse
        raise InputError(f"{events_topic}: cannot parse the message definition stored in the bag "
                         f"({one_line(err)})", path=path) from None
    return events_topic, layout


def _choose_pose(topics: _Topics, pose_topic: str | None, require_poses: bool, *,
                 hint: str = columns.GROUNDTRUTH_HINT) -> str | None:
    """The ground-truth topic: ``pose_topic`` (which must be a pose), else PREFERRED_POSE_TOPIC
    when it is a pose, else the first topic of the first of POSE_TYPES the bag has; None when
    there is none (InputError when ``require_poses``, ``hint`` in its brackets)."""
    path = topics.path
    if pose_topic is not None:
        topics.named(pose_topic)
        if topics.kind_of[pose_topic] not in POSE_TYPES:
            raise InputError(f"the topic {pose_topic} is {_ros1_name(topics.kind_of[pose_topic])}, not a pose ("
                             + ", ".join(map(_ros1_name, POSE_TYPES)) + ")", path=path)
        return pose_topic
    pose_like = [t for t, m in topics.kind_of.items() if m in POSE_TYPES]
    ranked = sorted(pose_like, key=lambda t: (t != PREFERRED_POSE_TOPIC, list(POSE_TYPES).index(topics.kind_of[t])))
    if not ranked and require_poses:
        raise InputError("no ground-truth topic (" + ", ".join(map(_ros1_name, POSE_TYPES))
                         + f"; {hint}); the bag has {topics.listing()}", path=path)
    return ranked[0] if ranked else None


def _choose_camera_info(topics: _Topics, camera_info_topic: str | None, namespace: str, *,
                        events_only: bool) -> object | None:
    """The CameraInfo connection: ``camera_info_topic`` (which must be one), else
    ``<namespace>camera_info``, else the first CameraInfo topic; None when there is none. With
    ``events_only`` (no calibration is read, but the sensor size may still come from it) the
    first CameraInfo topic."""
    if events_only:
        infos = topics.of_type(CAMERA_INFO_TYPE)
        return topics.by_topic[infos[0]][0] if infos else None
    if camera_info_topic is not None:
        topics.named(camera_info_topic)
        if topics.kind_of[camera_info_topic] != CAMERA_INFO_TYPE:
            raise InputError(f"the topic {camera_info_topic} is {_ros1_name(topics.kind_of[camera_info_topic])}, "
                             f"not {_ros1_name(CAMERA_INFO_TYPE)}", path=topics.path)
        return topics.by_topic[camera_info_topic][0]
    infos = sorted(topics.of_type(CAMERA_INFO_TYPE), key=lambda t: t != namespace + "camera_info")
    return topics.by_topic[infos[0]][0] if infos else None


def _definition(conn) -> str:
    msgdef = conn.msgdef
    return getattr(msgdef, "data", msgdef) or ""


def _is_idl(conn) -> bool:
    """Whether a ROS 2 connection stores its definition as IDL (else .msg text)."""
    return getattr(getattr(conn.msgdef, "format", None), "name", "") == "IDL"


def _check_standard(conn, dialect: _Dialect, path) -> None:
    """InputError unless ``conn``'s stored definition is the standard ROS 1 (or 2) one (empty:
    trusted), which the fixed layouts of the pose and CameraInfo parsers assume."""
    store = dialect.store
    definition = _definition(conn)
    if not definition.strip():
        return
    try:
        types = dialect.types_of(definition, conn.msgtype, idl=_is_idl(conn))
    except Exception as err:
        raise InputError(f"{conn.topic}: cannot parse the message definition stored in the bag "
                         f"({one_line(err)})", path=path) from None
    known = getattr(store, "fielddefs", None) or store.FIELDDEFS  # rosbags 0.10 spells it FIELDDEFS
    for name, (_, fields) in types.items():
        have = known.get(name)
        if have is not None and [(n.lower(), d) for n, d in have[1]] != [(n.lower(), d) for n, d in fields]:
            raise InputError(f"{conn.topic}: the bag's {_ros1_name(name)} is not the standard {dialect.label} "
                             "message", path=path)


class _EventReading:
    """The events of one topic, message by message: validated, stored in growing columns with
    times as float64 integer nanoseconds from ``base_sec`` whole seconds (exact below 2**53 ns,
    104 days), turned into seconds by :func:`_to_seconds` at the end."""

    def __init__(self, path: Path, plan: _Plan, sensor_size: tuple[int, int] | None,
                 info_size: tuple[int, int] | None, sort: bool, warn_sensor_size: bool) -> None:
        self.path, self.topic, self.layout = path, plan.events_topic, plan.layout
        self.asked, self.info_size, self.sort, self.warn = sensor_size, info_size, sort, warn_sensor_size
        self.size: tuple[int, int] | None = None
        self.declared: tuple[int, int] | None = None
        self.num_messages = 0
        self.num_backwards = 0
        self.base_sec: int | None = None
        self.first_ns: int | None = None  # the smallest first-event stamp of a message
        self.prev = -np.inf  # the last event's time, ns from base
        capacity = max(_bag_size(path) // plan.layout.record.itemsize, 1) + 1024  # an upper bound, unless compressed
        try:
            self.columns = columns.EventColumns(capacity, populate=False)
        except MemoryError:
            self.columns = columns.EventColumns(1 << 22, populate=False)

    def _sensor(self, width: int, height: int) -> tuple[int, int]:
        if self.size is None:
            declared = (width, height) if width > 0 and height > 0 else self.info_size
            if declared is not None:
                declared = columns.check_sensor_size(declared, path=self.path)
            self.declared = declared
            self.size = columns.choose_sensor_size(declared, self.asked, name=self.path, whose="the bag's",
                                                   warn=self.warn)
        elif width > 0 and height > 0 and self.declared is not None and (width, height) != self.declared:
            raise _BadMessage(f"says the sensor is {width} x {height}, earlier messages {self.declared[0]} x "
                              f"{self.declared[1]}")
        return self.size

    def add(self, data: bytes | memoryview) -> None:
        self.num_messages += 1
        layout = self.layout
        records, width, height = layout.parse(data)
        width, height = self._sensor(width, height)
        n = len(records[layout.x])
        if n == 0:
            return
        x, y, polarity = records[layout.x], records[layout.y], records[layout.polarity]
        pixels = {"x": x, "y": y}
        fail = self._failing(lambda j, field: int(pixels[field][j]))
        columns.check_pixels(x, "x", (width, height), fail)
        columns.check_pixels(y, "y", (width, height), fail)
        if layout.nsec is not None:
            ns = records[layout.sec].astype(np.int64)
            if self.base_sec is None:
                self.base_sec = int(ns[0])
            ns -= self.base_sec
            ns *= _NS
            ns += records[layout.nsec]
        else:
            ns = records[layout.sec].astype(np.int64)
            if self.base_sec is None:
                self.base_sec = int(ns[0]) // _NS
            ns -= self.base_sec * _NS
        first = self.base_sec * _NS + int(ns[0])
        self.first_ns = first if self.first_ns is None else min(self.first_ns, first)
        self._check_order(ns)
        out = self.columns
        out.reserve(n)
        start, stop = out.n, out.n + n
        out.t[start:stop] = ns
        out.x[start:stop] = x
        out.y[start:stop] = y
        columns.signed_polarity(polarity, out.p[start:stop])
        out.n = stop
        self.prev = columns.last_time(ns, self.prev, sort=self.sort)

    def _check_order(self, ns: np.ndarray) -> None:
        def stamp(v) -> str:
            return _stamp_text(self.base_sec * _NS + int(v))

        self.num_backwards += columns.check_time_order(ns, self.prev, sort=self.sort, stamp=stamp,
                                                       fail=self._failing(lambda j, field: stamp(ns[j])))

    def _failing(self, value_of) -> columns.Fail:
        """The ``fail(index, field, message)`` of :mod:`eventpose.io.columns` for the message
        being read: "topic message n, event j" and ``value_of(index, field)``."""
        def fail(j, field, message):
            raise InputError(f"{self.topic} message {self.num_messages}, event {j + 1}: {message}", path=self.path,
                             value=value_of(j, field))
        return fail

    def finish(self) -> tuple[EventArray, tuple[int, int], int, int]:
        """(events, sensor size, base whole seconds, first-event stamp ns); InputError if none."""
        if self.columns.n == 0:
            raise InputError(f"no events on {self.topic} ({self.num_messages} messages)", path=self.path)
        return self.columns.trim(), self.size, self.base_sec, self.first_ns


def _to_seconds(t: np.ndarray, base_sec: int, origin_ns: int | None) -> np.ndarray:
    """In place: float64 integer nanoseconds from ``base_sec`` -> seconds from ``origin_ns``
    (exact subtraction, one correctly rounded division), or absolute seconds when None."""
    if origin_ns is None:
        t /= _NS
        t += base_sec
    else:
        t -= float(origin_ns - base_sec * _NS)
        t /= _NS
    return t


def _parse_pose(data: bytes | memoryview, child: bool, *, cdr: bool = False) -> tuple[int, tuple]:
    """(stamp ns, (px, py, pz, qx, qy, qz, qw)) of a serialized pose message: a header, a string
    for the types that have a child_frame_id, then seven float64. ROS 1: a header of seq, stamp
    and frame_id, nothing aligned. ``cdr`` (ROS 2): a 4-byte encapsulation header, then a
    header of stamp and frame_id, strings aligned to 4 and the floats to 8 from byte 4. A
    message too short for it is a _BadMessage."""
    sec, nsec = _unpack(_STAMP, data, 4)
    (length,) = _unpack(_U32, data, 12)
    off = 16 + length
    if child:
        if cdr:
            off += -(off - 4) % 4
        (length,) = _unpack(_U32, data, off)
        off += 4 + length
    if cdr:
        if bytes(data[:2]) not in _CDR_LE:
            raise _BadMessage("is not little-endian CDR")
        off += -(off - 4) % 8
    return sec * _NS + nsec, _unpack(_POSE, data, off)


_CDR_LE = cdr.CDR_LE


def _pose_array(path: Path, topic: str, stamps: list[int], values: list[tuple], base_sec: int | None,
                origin: int | None) -> PoseArray | None:
    """The ground truth, validated as :func:`eventpose.io.read_groundtruth` does it (finite,
    quaternion norm within 1 %, strictly increasing stamps), normalised and canonical."""
    if not stamps:
        return None
    ns = np.array(stamps, dtype=np.int64)
    table = np.array(values, dtype=np.float64).reshape(-1, 7)

    def fail(row, field, message):
        if field is None:
            value = " ".join(repr(float(v)) for v in table[row, 3:])
        elif field == "t":
            value = _stamp_text(int(ns[row]))
        else:
            value = table[row, columns.POSE_FIELDS.index(field) - 1]
        raise InputError(f"{topic} message {row + 1}: {message}", path=path, value=value)

    columns.check_poses(ns, table, fail, stamp=lambda v: _stamp_text(int(v)))
    base = base_sec if base_sec is not None else int(ns[0]) // _NS
    t = _to_seconds((ns - base * _NS).astype(np.float64), base, origin)
    return columns.canonical_poses(t, table[:, :3], table[:, 3:])


def _read_camera_info(reader, conn, dialect: _Dialect, path) -> tuple[Calibration | None, tuple[int, int] | None]:
    """(calibration or None when K is all zeros, (width, height) or None) of the first message."""
    messages = _library_messages(reader, [conn])
    try:
        _, _, data = next(messages)
        msg = dialect.deserialize(data, CAMERA_INFO_TYPE)
    except StopIteration:
        return None, None
    except PermissionError:
        raise
    except Exception as err:  # rosbags' reading or deserializing of a damaged record (_Damaged, SerdeError, ...)
        reason = str(err) if isinstance(err, _Damaged) else f"rosbags: {one_line(err)}"
        raise InputError(f"damaged or truncated {dialect.label} bag: {conn.topic} message 1 is unreadable ({reason})",
                         path=path) from None
    finally:
        messages.close()
    size = (int(msg.width), int(msg.height)) if msg.width > 0 and msg.height > 0 else None
    k = np.asarray(msg.K if hasattr(msg, "K") else msg.k, dtype=np.float64)  # ROS 2 spells them k, d
    if not np.any(k):
        return None, size
    d = [float(v) for v in np.asarray(msg.D if hasattr(msg, "D") else msg.d, dtype=np.float64)]
    if len(d) > 5 or msg.distortion_model not in ("plumb_bob", "rational_polynomial", ""):
        log.warning("%s: %s's distortion model %r (%d coefficients) is kept as its first five", path, conn.topic,
                    msg.distortion_model, len(d))
    distortion = tuple(d[:5]) + (0.0,) * (5 - min(len(d), 5))
    return Calibration(float(k[0]), float(k[4]), float(k[2]), float(k[5]), distortion=distortion), size


# ------------------------------------------------------------------------------------ cache
@dataclass(frozen=True)
class _BagCacheOptions(cache.CacheOptions):
    """The cache key of a bag: the options of :class:`~eventpose.io.cache.CacheOptions` plus the
    bag's name (bags share their folder's cache folder) and the options only bags have."""

    bag_name: str = ""
    topics: tuple = (None, None, None)
    time_origin: str = "dataset"

    @property
    def key(self) -> str:
        digest = hashlib.sha1(json.dumps([_CACHE_VERSION, list(self.topics), self.time_origin]).encode()).hexdigest()
        return f"{cache.key_part(self.bag_name)}-{super().key}-{digest[:10]}"


# ---------------------------------------------------------------------------------- helpers
def _storage_files(path: Path) -> list[Path]:
    """A ROS 2 bag folder's storage files (.db3, .mcap), else ``[path]``."""
    if not path.is_dir():
        return [path]
    return sorted(p for p in path.iterdir() if p.suffix.lower() in ROS2_STORAGE_SUFFIXES and p.is_file())


def _cache_source(path: Path) -> Path | None:
    """The file whose fingerprint keys a bag's cache entry: the bag, or a ROS 2 bag folder's one
    storage file; None (not cached) for a folder split over several."""
    files = _storage_files(path)
    if len(files) != 1:
        log.info("%s: %d storage files; its events are not cached", path, len(files))
        return None
    return files[0]


def _bag_size(path: Path) -> int:
    """Bytes of a bag's storage (0 when it cannot be read)."""
    try:
        return sum(os.stat(p).st_size for p in _storage_files(path))
    except OSError:
        return 0


def _ros1_name(msgtype: str | None) -> str:
    """``dvs_msgs/msg/EventArray`` -> ``dvs_msgs/EventArray``, as ROS 1 tools write it."""
    return (msgtype or "?").replace("/msg/", "/")


def _stamp_text(ns: int) -> str:
    sign = "-" if ns < 0 else ""
    ns = abs(int(ns))
    return f"{sign}{ns // _NS}.{ns % _NS:09d}"


