"""ROS 2 bags (sqlite3 and MCAP): written here with rosbags' own rosbag2 Writer and CDR
serializer, message types registered from their .msg definitions, read back by eventpose."""

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("rosbags")

from conftest import expect_input_error as expect  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from eventpose.cli import main  # noqa: E402
from eventpose.errors import InputError  # noqa: E402
from eventpose.io import cache, cdr, read_events, read_sequence  # noqa: E402
from eventpose.types import Calibration  # noqa: E402

NS = 1_000_000_000
BASE_SEC = 1700000000
# the ROS 2 port of rpg_dvs_ros (dvs_msgs), as its .msg files declare them
EVENT_MSG = "uint16 x\nuint16 y\nbuiltin_interfaces/Time ts\nbool polarity\n"
EVENT_ARRAY_MSG = "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"
K = (199.0923, 0.0, 132.1920, 0.0, 198.8288, 110.7126, 0.0, 0.0, 1.0)
D = (-0.368436, 0.150947, -0.000296, -0.000759, 0.0)
PLUGINS = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}


@pytest.fixture(autouse=True)
def no_env(monkeypatch, tmp_path):
    monkeypatch.delenv(cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


def make_store():
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(EVENT_MSG, "dvs_msgs/msg/Event"))
    types.update(get_types_from_msg(EVENT_ARRAY_MSG, "dvs_msgs/msg/EventArray"))
    store.register(types)
    return store


STORE = make_store()


def stamp(ns: int):
    return STORE.types["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)


def header(ns: int, frame_id: str = "davis"):
    return STORE.types["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame_id)


class Recording:
    """What a test bag holds; ``ns`` are nanoseconds from BASE_SEC. Messages of 1 to 7 events
    (every start phase of the CDR layout) and a longer one."""

    def __init__(self, seed=0):
        rng = np.random.default_rng(seed)
        sizes = [1, 2, 3, 4, 5, 7, 400, 0, 33]
        n = sum(sizes)
        self.event_ns = np.sort(rng.integers(5_000_000, 1_005_000_000, n))
        self.x = rng.integers(0, 346, n).astype(np.uint16)
        self.y = rng.integers(0, 260, n).astype(np.uint16)
        self.p = rng.integers(0, 2, n).astype(bool)
        self.splits = np.split(np.arange(n), np.cumsum(sizes)[:-1])
        self.pose_ns = 3_000_000 + 5_000_000 * np.arange(201)
        q = rng.normal(size=(201, 4))
        self.quaternion = q / np.linalg.norm(q, axis=1, keepdims=True)
        self.position = rng.normal(size=(201, 3))


def messages_of(rec, *, pose_type="geometry_msgs/msg/PoseStamped", frame_ids=("davis", "world")):
    g = STORE.types
    Event = g["dvs_msgs/msg/Event"]
    out = []
    for index in rec.splits:
        events = [Event(x=int(rec.x[i]), y=int(rec.y[i]), ts=stamp(BASE_SEC * NS + int(rec.event_ns[i])),
                        polarity=bool(rec.p[i])) for i in index]
        first = BASE_SEC * NS + (int(rec.event_ns[index[0]]) if len(index) else 0)
        msg = g["dvs_msgs/msg/EventArray"](header=header(first, frame_ids[0]), height=260, width=346, events=events)
        out.append(("/dvs/events", "dvs_msgs/msg/EventArray", first, msg))
    for ns, pos, q in zip(rec.pose_ns, rec.position, rec.quaternion):
        t = BASE_SEC * NS + int(ns)
        pose = g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](*map(float, pos)),
                                           orientation=g["geometry_msgs/msg/Quaternion"](*map(float, q)))
        if pose_type == "geometry_msgs/msg/PoseStamped":
            msg = g[pose_type](header=header(t, frame_ids[1]), pose=pose)
        else:  # nav_msgs/Odometry: a child_frame_id string before the pose
            cov = g["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
            zero = g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
            twist = g["geometry_msgs/msg/TwistWithCovariance"](
                twist=g["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36))
            msg = g[pose_type](header=header(t, frame_ids[1]), child_frame_id="body_x", pose=cov, twist=twist)
        out.append(("/optitrack/davis", pose_type, t, msg))
    info = g["sensor_msgs/msg/CameraInfo"](
        header=header(BASE_SEC * NS + 4_000_000), height=260, width=346, distortion_model="plumb_bob",
        d=np.array(D), k=np.array(K), r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
        roi=g["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    out.append(("/dvs/camera_info", "sensor_msgs/msg/CameraInfo", BASE_SEC * NS + 4_000_000, info))
    return out


def write_bag2(path, messages, storage="sqlite3"):
    """A ROS 2 bag folder written by rosbags' Writer (version 9); returns the folder."""
    with Writer(path, version=9, storage_plugin=PLUGINS[storage]) as writer:
        connections = {}
        for topic, msgtype, time_ns, msg in sorted(messages, key=lambda m: m[2]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=STORE)
            writer.write(connections[topic], time_ns, bytes(STORE.serialize_cdr(msg, msgtype)))
    return path


@pytest.fixture(scope="module")
def recording():
    return Recording()


@pytest.fixture(scope="module", params=["sqlite3", "mcap"])
def bag2(request, tmp_path_factory, recording):
    return write_bag2(tmp_path_factory.mktemp("bags2") / f"shapes_{request.param}", messages_of(recording),
                      request.param)


def _storage_file(folder):
    return next(p for p in folder.iterdir() if p.suffix in (".db3", ".mcap"))


def expected_t(ns, origin_ns=4_000_000):
    return (np.asarray(ns, dtype=np.int64) - origin_ns) / 1e9


def test_a_ros2_bag_reads_as_written(bag2, recording):
    rec = recording
    seq = read_sequence(bag2, use_cache=False)
    assert seq.name == bag2.name and (seq.width, seq.height) == (346, 260)
    ev = seq.events
    # origin: the earliest first-event stamp of a message (5 ms or later) or sensor stamp; the
    # CameraInfo is no sensor stamp: the first event
    np.testing.assert_array_equal(ev.t, (rec.event_ns - rec.event_ns[0]) / 1e9)
    np.testing.assert_array_equal(ev.x, rec.x)
    np.testing.assert_array_equal(ev.y, rec.y)
    np.testing.assert_array_equal(ev.p, np.where(rec.p, 1, -1))
    np.testing.assert_array_equal(seq.poses.t, (rec.pose_ns - rec.event_ns[0]) / 1e9)
    np.testing.assert_array_equal(seq.poses.position, rec.position)
    q = rec.quaternion * np.where(rec.quaternion[:, 3:] < 0, -1.0, 1.0)
    np.testing.assert_allclose(seq.poses.quaternion, q, rtol=0, atol=1e-15)
    assert seq.calibration == Calibration(K[0], K[4], K[2], K[5], distortion=D)
    # the storage file alone reads the same
    alone = read_sequence(_storage_file(bag2), use_cache=False)
    np.testing.assert_array_equal(alone.events.t, ev.t)


def test_frame_id_lengths_and_odometry_shift_the_cdr_alignment(tmp_path, recording):
    """Strings of every length mod 4 before the events and the pose: the fields after them move."""
    for k, frames in enumerate([("a", "ab"), ("abc", "abcd"), ("abcde", "")]):
        bag = write_bag2(tmp_path / f"b{k}", messages_of(recording, pose_type="nav_msgs/msg/Odometry",
                                                         frame_ids=frames), "mcap")
        seq = read_sequence(bag, use_cache=False)
        np.testing.assert_array_equal(seq.events.x, recording.x)
        np.testing.assert_array_equal(seq.poses.position, recording.position)


def test_cached_like_a_ros1_bag(bag2, recording, monkeypatch):
    first = read_sequence(bag2)
    assert list((bag2 / ".eventpose-cache").glob("*.json"))
    from eventpose.io import rosbag

    monkeypatch.setattr(rosbag, "_read", lambda *a, **k: pytest.fail("read again"))
    again = read_sequence(bag2)
    np.testing.assert_array_equal(again.events.t, first.events.t)
    np.testing.assert_array_equal(again.poses.t, first.poses.t)


def test_events_only_and_cli(bag2, capsys):
    events, size = read_events(bag2)
    assert size == (346, 260) and len(events) == sum(Recording().splits[i].size for i in range(9))
    assert main(["inspect", str(bag2), "--json", "--no-cache"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["num_poses"] == 201 and info["width"] == 346


# ------------------------------------------------------------------------------- damage
@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_truncated_or_corrupted_storage_is_one_line_exit_2(tmp_path, recording, storage, capsys):
    bag = write_bag2(tmp_path / "bag", messages_of(recording), storage)
    data = _storage_file(bag).read_bytes()
    for k, damaged in enumerate([data[: len(data) // 2], data[:64] + bytes(len(data) - 64)]):
        folder = tmp_path / f"damaged{k}"
        shutil.copytree(bag, folder)
        _storage_file(folder).write_bytes(damaged)
        assert main(["inspect", str(folder), "--no-cache"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"eventpose: error: {folder}"), err
        assert "bag" in err[0] or "message" in err[0], err


def _damaged_copy(bag, folder, data):
    shutil.copytree(bag, folder)
    _storage_file(folder).write_bytes(data)
    return folder


def test_rosbags_own_failures_on_a_damaged_bag_are_one_line(tmp_path, recording, capsys):
    """What rosbags raises itself inside a damaged file (an OverflowError from a flipped MCAP
    record length, apsw's CorruptError from a .db3 cut near its end) is an InputError naming the
    bag and quoting rosbags, at the CLI one line and exit 2, not a traceback."""
    mcap = write_bag2(tmp_path / "mcap", messages_of(recording), "mcap")
    data = bytearray(_storage_file(mcap).read_bytes())
    assert data[8] == 0x01  # the MCAP header record after the 8-byte magic: opcode, uint64 length
    data[16] = 0xFF  # its length's top byte: 2**63 bytes and more
    flipped = _damaged_copy(mcap, tmp_path / "flipped", bytes(data))
    expect(lambda: read_sequence(flipped, use_cache=False), str(flipped), "not a readable ROS 2 bag: damaged",
           "(rosbags: ")
    db3 = write_bag2(tmp_path / "db3", messages_of(recording), "sqlite3")
    data = _storage_file(db3).read_bytes()
    cut = _damaged_copy(db3, tmp_path / "cut", data[: len(data) * 38 // 40])
    expect(lambda: read_sequence(cut, use_cache=False), str(cut), "damaged or truncated ROS 2 bag after message",
           "rosbags: database disk image is malformed")
    for folder in (flipped, cut):
        assert main(["inspect", str(folder), "--no-cache"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"eventpose: error: {folder}") and "rosbags: " in err, err


def test_no_truncation_or_byte_flip_of_a_bag_escapes_as_a_traceback(tmp_path, recording):
    """A sweep: cuts and flipped bytes (1, 8 or 64 bits) of an MCAP and a .db3 bag, each read
    whole or refused with an InputError (before the fix, a few of each ended in OverflowError,
    MemoryError, SerdeError or apsw.CorruptError)."""
    rng = np.random.default_rng(0)
    for storage in ("mcap", "sqlite3"):
        bag = write_bag2(tmp_path / storage, messages_of(recording), storage)
        data = _storage_file(bag).read_bytes()
        folder = _damaged_copy(bag, tmp_path / f"{storage}-damaged", data)
        trials = [data[:c] for c in rng.integers(1, len(data), 25)]
        for n in [1, 8, 64] * 10:
            flipped = bytearray(data)
            for i in rng.integers(0, len(data), n):
                flipped[i] ^= 1 << int(rng.integers(8))
            trials.append(bytes(flipped))
        for damaged in trials:
            _storage_file(folder).write_bytes(damaged)
            try:
                read_sequence(folder, use_cache=False)
            except InputError as err:
                assert "\n" not in str(err) and str(folder) in str(err)


def test_a_message_cut_short_names_topic_and_message(tmp_path, recording):
    messages = messages_of(recording)
    topic, msgtype, t, msg = messages[6]  # the 400-event message
    raw = bytes(STORE.serialize_cdr(msg, msgtype))
    messages[6] = (topic, msgtype, t, raw[:-100])
    with Writer(tmp_path / "cut", version=9) as writer:
        connections = {}
        for topic, msgtype, time_ns, m in sorted(messages, key=lambda m: m[2]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=STORE)
            writer.write(connections[topic], time_ns, m if isinstance(m, bytes) else bytes(STORE.serialize_cdr(m, msgtype)))
    expect(lambda: read_sequence(tmp_path / "cut", use_cache=False), str(tmp_path / "cut"),
           "/dvs/events message 8: 400 events need")  # the empty message, stamped 0, comes first


def test_a_pixel_outside_the_sensor_names_message_and_event(tmp_path, recording):
    messages = messages_of(recording)
    topic, msgtype, t, msg = messages[3]  # 4 events
    msg.events[2].x = 400
    bag = write_bag2(tmp_path / "bad", messages)
    expect(lambda: read_sequence(bag, use_cache=False), "/dvs/events message 5, event 3",  # after the empty one
           "outside the 346 x 260 sensor (400)")


def test_cdr_layout_of_every_count_and_phase():
    """The layout against rosbags' own serializer for 0..9 events after strings of 0..4 bytes."""
    from eventpose.io.rosbag import compile_event_layout

    types = {**get_types_from_msg(EVENT_MSG, "dvs_msgs/msg/Event"),
             **get_types_from_msg(EVENT_ARRAY_MSG, "dvs_msgs/msg/EventArray"),
             **{k: v for k, v in STORE.fielddefs.items() if k in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")}}
    layout = compile_event_layout(types, "dvs_msgs/msg/EventArray", ros2=True)
    Event = STORE.types["dvs_msgs/msg/Event"]
    for frame in ("", "a", "ab", "abc", "abcd"):
        for n in range(10):
            events = [Event(x=i, y=2 * i, ts=stamp(NS + i), polarity=bool(i % 2)) for i in range(n)]
            msg = STORE.types["dvs_msgs/msg/EventArray"](header=header(NS, frame), height=5, width=7, events=events)
            records, width, height = layout.parse(bytes(STORE.serialize_cdr(msg, "dvs_msgs/msg/EventArray")))
            assert (width, height) == (7, 5)
            assert records["x"].tolist() == list(range(n)) and records["y"].tolist() == [2 * i for i in range(n)]
            assert records["ts.nsec"].tolist() == list(range(n))
            assert records["polarity"].tolist() == [i % 2 for i in range(n)]
    with pytest.raises(cdr.BadCdrMessage, match="big-endian"):
        layout.cdr.parse(b"\x00\x00\x00\x00" + bytes(40))


def test_a_bag_folder_that_lost_its_metadata_says_so(bag2, tmp_path, capsys):
    folder = tmp_path / "lost"
    shutil.copytree(bag2, folder)
    (folder / "metadata.yaml").unlink()
    storage = _storage_file(folder).name
    expect(lambda: read_sequence(folder, use_cache=False), str(folder), "a ROS 2 bag folder without its metadata.yaml",
           storage, "give the storage file itself")
    assert main(["inspect", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "without its metadata.yaml" in err and "events.txt" not in err
    # as the message says: the storage file alone reads
    assert len(read_sequence(folder / storage, use_cache=False).events) == len(read_sequence(bag2, use_cache=False).events)
