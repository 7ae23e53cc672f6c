"""ROS 1 bags: small bags written here with rosbags' own Writer and serializer, read back."""

import json
import logging
import os
import sys

import numpy as np
import pytest

pytest.importorskip("rosbags")

from conftest import expect_input_error as expect  # noqa: E402
from rosbags.rosbag1 import Reader, Writer  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from eventpose.cli import main  # noqa: E402
from eventpose.errors import InputError  # noqa: E402
from eventpose.io import (  # noqa: E402
    cache,
    iter_events,  # noqa: E402
    read_events,
    read_sequence,
    rosbag,
    write_sequence,
)
from eventpose.types import Calibration, EventArray, PoseArray, Sequence  # noqa: E402

NS = 1_000_000_000
BASE_SEC = 1468939993  # a 2016 stamp, like the dataset's
# rpg_dvs_ros's .msg files, as published
EVENT_MSG = "# A DVS event\nuint16 x\nuint16 y\ntime ts\nbool polarity\n"
EVENT_ARRAY_MSG = ("# This message contains an array of events\n# (0, 0) is at top-left corner of image\n#\n\n"
                   "Header header\n\nuint32 height         # image height, that is, number of rows\n"
                   "uint32 width          # image width, that is, number of columns\n\n"
                   "# an array of events\nEvent[] events\n")
K = (199.0923, 0.0, 132.1920, 0.0, 198.8288, 110.7126, 0.0, 0.0, 1.0)
D = (-0.368436, 0.150947, -0.000296, -0.000759, 0.0)


@pytest.fixture(autouse=True)
def no_env(monkeypatch, tmp_path):
    monkeypatch.delenv(cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


def make_store(extra: dict | None = None):
    store = get_typestore(Stores.ROS1_NOETIC)
    types = {}
    types.update(get_types_from_msg(EVENT_MSG, "dvs_msgs/msg/Event"))
    types.update(get_types_from_msg(EVENT_ARRAY_MSG, "dvs_msgs/msg/EventArray"))
    types.update(extra or {})
    store.register(types)
    return store


STORE = make_store()


def stamp(store, ns: int):
    return store.types["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)


def header(store, ns: int, seq: int = 0, frame_id: str = "davis"):
    return store.types["std_msgs/msg/Header"](seq=seq, stamp=stamp(store, ns), frame_id=frame_id)


class Recording:
    """What a test bag holds; ``ns`` fields are nanoseconds from BASE_SEC."""

    def __init__(self, *, seed=0, num_messages=6, per_message=500, width=240, height=180):
        rng = np.random.default_rng(seed)
        n = num_messages * per_message
        self.width, self.height = width, height
        self.event_ns = np.sort(rng.integers(5_000_000, 1_505_000_000, n))
        self.event_ns[0] = 5_000_000
        self.x = rng.integers(0, width, n).astype(np.uint16)
        self.y = rng.integers(0, height, n).astype(np.uint16)
        self.p = rng.integers(0, 2, n).astype(bool)
        self.splits = np.array_split(np.arange(n), num_messages)
        self.pose_ns = 3_000_000 + 5_000_000 * np.arange(301)
        q = rng.normal(size=(301, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        q[::7] *= 1.004  # within 1 %: normalised silently
        self.quaternion = q
        self.position = rng.normal(size=(301, 3))
        self.image_ns = [1_000_000, 700_000_000]  # the first image is the earliest sensor stamp
        self.imu_ns = [2_000_000, 3_000_000]
        self.other_image_ns = [0]  # another camera's: not under /dvs/, so not the origin


def event_array(store, rec: Recording, index, *, width=None, height=None, seq=0):
    Event = store.types["dvs_msgs/msg/Event"]
    events = [Event(x=int(rec.x[i]), y=int(rec.y[i]), ts=stamp(store, BASE_SEC * NS + int(rec.event_ns[i])),
                    polarity=bool(rec.p[i])) for i in index]
    first = BASE_SEC * NS + int(rec.event_ns[index[0]]) if len(index) else BASE_SEC * NS
    return store.types["dvs_msgs/msg/EventArray"](
        header=header(store, first, seq), height=rec.height if height is None else height,
        width=rec.width if width is None else width, events=events)


def pose_stamped(store, ns, position, quaternion):
    g = store.types
    return g["geometry_msgs/msg/PoseStamped"](
        header=header(store, ns, frame_id="world"),
        pose=g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](*map(float, position)),
                                         orientation=g["geometry_msgs/msg/Quaternion"](*map(float, quaternion))))


def camera_info(store, ns, width=240, height=180, k=K):
    g = store.types
    return g["sensor_msgs/msg/CameraInfo"](
        header=header(store, ns), height=height, width=width, distortion_model="plumb_bob",
        D=np.array(D), K=np.array(k), R=np.eye(3).ravel(), P=np.zeros(12), binning_x=0, binning_y=0,
        roi=g["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def image(store, ns):
    return store.types["sensor_msgs/msg/Image"](header=header(store, ns), height=2, width=3, encoding="mono8",
                                                is_bigendian=0, step=3, data=np.arange(6, dtype=np.uint8))


def imu(store, ns):
    g = store.types
    v = g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.81)
    return g["sensor_msgs/msg/Imu"](header=header(store, ns), orientation=g["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
                                    orientation_covariance=np.zeros(9), angular_velocity=v,
                                    angular_velocity_covariance=np.zeros(9), linear_acceleration=v,
                                    linear_acceleration_covariance=np.zeros(9))


def messages_of(rec: Recording, store=STORE, *, event_topic="/dvs/events", poses=True, info=True, sensors=True,
                events=None):
    """(topic, msgtype, record time ns absolute, message) for a whole recording."""
    out = []
    for k, index in enumerate(rec.splits):
        msg = event_array(store, rec, index, seq=k) if events is None else events(k, index)
        out.append((event_topic, "dvs_msgs/msg/EventArray", BASE_SEC * NS + int(rec.event_ns[index[-1]]), msg))
    if poses:
        for ns, pos, q in zip(rec.pose_ns, rec.position, rec.quaternion):
            out.append(("/optitrack/davis", "geometry_msgs/msg/PoseStamped", BASE_SEC * NS + int(ns),
                        pose_stamped(store, BASE_SEC * NS + int(ns), pos, q)))
    if info:
        out.append(("/dvs/camera_info", "sensor_msgs/msg/CameraInfo", BASE_SEC * NS + 4_000_000,
                    camera_info(store, BASE_SEC * NS + 4_000_000)))
    if sensors:
        for ns in rec.image_ns:
            out.append(("/dvs/image_raw", "sensor_msgs/msg/Image", BASE_SEC * NS + ns, image(store, BASE_SEC * NS + ns)))
        for ns in rec.imu_ns:
            out.append(("/dvs/imu", "sensor_msgs/msg/Imu", BASE_SEC * NS + ns, imu(store, BASE_SEC * NS + ns)))
        for ns in rec.other_image_ns:
            out.append(("/rgb/image_raw", "sensor_msgs/msg/Image", BASE_SEC * NS + ns, image(store, BASE_SEC * NS + ns)))
    return out


def write_bag(path, messages, store=STORE):
    """Write (topic, msgtype, time ns, message or raw bytes) in time order; returns path."""
    with Writer(path) as writer:
        writer.chunk_threshold = 16 * 1024  # several chunks even for a small bag
        connections = {}
        for topic, msgtype, time_ns, msg in sorted(messages, key=lambda m: m[2]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            data = msg if isinstance(msg, (bytes, bytearray, memoryview)) else store.serialize_ros1(msg, msgtype)
            writer.write(connections[topic], time_ns, bytes(data))
    return path


@pytest.fixture(scope="module")
def recording():
    return Recording()


@pytest.fixture(scope="module")
def bag(tmp_path_factory, recording):
    return write_bag(tmp_path_factory.mktemp("bags") / "shapes.bag", messages_of(recording))


def expected_t(ns, origin_ns=1_000_000):
    return (np.asarray(ns, dtype=np.int64) - origin_ns) / 1e9


# ------------------------------------------------------------------------------------ content
def test_read_sequence_gives_what_was_written(bag, recording):
    seq = read_sequence(bag, use_cache=False)
    rec = recording
    assert seq.name == "shapes" and (seq.width, seq.height) == (240, 180) and seq.path == bag
    ev = seq.events
    assert (ev.t.dtype, ev.x.dtype, ev.y.dtype, ev.p.dtype) == (np.float64, np.uint16, np.uint16, np.int8)
    # origin: the first /dvs/ image, 1 ms after BASE (the /rgb/ image at 0 ms is not the DAVIS's)
    np.testing.assert_array_equal(ev.t, expected_t(rec.event_ns))
    assert ev.t[0] == 0.004
    np.testing.assert_array_equal(ev.x, rec.x)
    np.testing.assert_array_equal(ev.y, rec.y)
    np.testing.assert_array_equal(ev.p, np.where(rec.p, 1, -1))
    poses = seq.poses
    np.testing.assert_array_equal(poses.t, expected_t(rec.pose_ns))
    assert poses.t[0] == 0.002
    np.testing.assert_array_equal(poses.position, rec.position)
    q = rec.quaternion / np.linalg.norm(rec.quaternion, axis=1, keepdims=True)
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)
    np.testing.assert_allclose(poses.quaternion, q, rtol=0, atol=1e-15)
    assert (poses.quaternion[:, 3] >= 0).all()
    assert seq.calibration == Calibration(K[0], K[4], K[2], K[5], distortion=D)


def test_same_as_the_ecd_folder_of_the_same_data(bag, recording, tmp_path):
    rec = recording
    q = rec.quaternion / np.linalg.norm(rec.quaternion, axis=1, keepdims=True)
    truth = Sequence("shapes", EventArray.from_columns(expected_t(rec.event_ns), rec.x, rec.y, rec.p),
                     PoseArray(expected_t(rec.pose_ns), rec.position, q),
                     Calibration(K[0], K[4], K[2], K[5], distortion=D))
    folder = read_sequence(write_sequence(tmp_path / "shapes", truth), use_cache=False)
    from_bag = read_sequence(bag, use_cache=False)
    for name in "txyp":
        np.testing.assert_array_equal(getattr(from_bag.events, name), getattr(folder.events, name))
    np.testing.assert_array_equal(from_bag.poses.t, folder.poses.t)  # the same float64 as the txt's 9 decimals
    np.testing.assert_array_equal(from_bag.poses.position, folder.poses.position)
    np.testing.assert_allclose(from_bag.poses.quaternion, folder.poses.quaternion, rtol=0, atol=1e-15)
    assert from_bag.calibration == folder.calibration and from_bag.shape == folder.shape


def test_the_fast_parser_agrees_with_rosbags_deserializer(bag):
    with Reader(bag) as reader:
        [conn] = [c for c in reader.connections if c.topic == "/dvs/events"]
        definition = getattr(conn.msgdef, "data", conn.msgdef)  # a str before rosbags 0.11
        assert "MSG: dvs_msgs/Event" in definition and conn.digest == "5e8beee5a6c107e504c2e78903c224b8"
        layout = rosbag.compile_event_layout(get_types_from_msg(definition, conn.msgtype), conn.msgtype)
        # the layout the brief describes, compiled from the definition stored in the bag
        assert layout.record.itemsize == 13
        assert [(n, layout.record[n].str) for n in layout.record.names] == [
            ("x", "<u2"), ("y", "<u2"), ("ts.sec", "<u4"), ("ts.nsec", "<u4"), ("polarity", "|u1")]
        assert [op[0] for op in layout.prefix] == ["header", "field", "field"]
        count = 0
        for _, _, data in reader.messages(connections=[conn]):
            msg = STORE.deserialize_ros1(data, conn.msgtype)
            records, width, height = layout.parse(data)
            assert (width, height) == (msg.width, msg.height) == (240, 180)
            assert records["x"].tolist() == [e.x for e in msg.events]
            assert records["y"].tolist() == [e.y for e in msg.events]
            assert records["ts.sec"].tolist() == [e.ts.sec for e in msg.events]
            assert records["ts.nsec"].tolist() == [e.ts.nanosec for e in msg.events]
            assert records["polarity"].astype(bool).tolist() == [e.polarity for e in msg.events]
            count += len(records)
    assert count == 3000


OLD_EVENT_MSG = "uint16 x\nuint16 y\nuint64 time\nbool polarity\n"  # an early dvs_msgs: nanoseconds, no header
OLD_EVENT_ARRAY_MSG = "Event[] events\n"
PROPHESEE_EVENT_MSG = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
PROPHESEE_ARRAY_MSG = "std_msgs/Header header\nuint32 height\nuint32 width\nEvent[] events\n"


@pytest.mark.parametrize("variant", ["old_dvs", "prophesee"])
def test_other_event_layouts_follow_their_stored_definition(tmp_path, variant):
    rec = Recording(num_messages=3, per_message=40)
    if variant == "old_dvs":
        package, event_msg, array_msg = "old_dvs_msgs", OLD_EVENT_MSG, OLD_EVENT_ARRAY_MSG
    else:
        package, event_msg, array_msg = "prophesee_event_msgs", PROPHESEE_EVENT_MSG, PROPHESEE_ARRAY_MSG
    types = {**get_types_from_msg(event_msg, f"{package}/msg/Event"),
             **get_types_from_msg(array_msg, f"{package}/msg/EventArray")}
    store = make_store(types)
    Event, Array = store.types[f"{package}/msg/Event"], store.types[f"{package}/msg/EventArray"]

    def events(k, index):
        if variant == "old_dvs":
            return Array(events=[Event(x=int(rec.x[i]), y=int(rec.y[i]), time=BASE_SEC * NS + int(rec.event_ns[i]),
                                       polarity=bool(rec.p[i])) for i in index])
        return Array(header=header(store, BASE_SEC * NS), height=180, width=240,
                     events=[Event(x=int(rec.x[i]), y=int(rec.y[i]), ts=stamp(store, BASE_SEC * NS + int(rec.event_ns[i])),
                                   polarity=bool(rec.p[i])) for i in index])

    msgs = [(t, f"{package}/msg/EventArray" if t == "/cam/events" else m, time, msg)
            for t, m, time, msg in messages_of(rec, store, event_topic="/cam/events", events=events,
                                               info=False, sensors=False)]
    path = write_bag(tmp_path / f"{variant}.bag", msgs, store)
    seq = rosbag.read_bag(path, time_origin="first_event", use_cache=False)
    np.testing.assert_array_equal(seq.events.t, expected_t(rec.event_ns, origin_ns=rec.event_ns[0]))
    np.testing.assert_array_equal(seq.events.x, rec.x)
    np.testing.assert_array_equal(seq.events.p, np.where(rec.p, 1, -1))
    assert len(seq.poses) == 301 and seq.calibration is None


def test_time_origins(bag, recording):
    first = rosbag.read_bag(bag, time_origin="first_event", use_cache=False)
    assert first.events.t[0] == 0.0
    np.testing.assert_array_equal(first.poses.t, expected_t(recording.pose_ns, origin_ns=5_000_000))
    absolute = rosbag.read_bag(bag, time_origin="absolute", use_cache=False, progress=True)
    np.testing.assert_allclose(absolute.events.t, BASE_SEC + recording.event_ns / 1e9, rtol=0, atol=1e-6)
    np.testing.assert_allclose(absolute.poses.t, BASE_SEC + recording.pose_ns / 1e9, rtol=0, atol=1e-6)
    assert absolute.events.t[0] == BASE_SEC + 0.005
    with pytest.raises(ValueError, match="time_origin"):
        rosbag.read_bag(bag, time_origin="start")


def test_sensor_size_comes_from_the_bag(tmp_path, caplog):
    rec = Recording(num_messages=2, per_message=30, width=346, height=260)
    big = write_bag(tmp_path / "davis346.bag", messages_of(rec, info=False, sensors=False))
    with caplog.at_level(logging.WARNING):
        seq = read_sequence(big, sensor_size=(240, 180), use_cache=False)
    assert seq.shape == (260, 346) and "346 x 260 wins" in caplog.text
    # no width/height in the messages: the CameraInfo's, else the option, else 240 x 180
    rec = Recording(num_messages=2, per_message=30, width=200, height=100)
    zero = messages_of(rec, events=lambda k, index: event_array(STORE, rec, index, width=0, height=0), sensors=False)
    seq = read_sequence(write_bag(tmp_path / "info.bag", zero), use_cache=False)
    assert (seq.width, seq.height) == (240, 180)  # the CameraInfo says 240 x 180
    no_info = [m for m in zero if m[0] != "/dvs/camera_info"]
    path = write_bag(tmp_path / "none.bag", no_info)
    assert read_sequence(path, sensor_size=(200, 100), use_cache=False).shape == (100, 200)
    assert read_sequence(path, use_cache=False).shape == (180, 240)


# ------------------------------------------------------------------------------------- errors
def test_pixel_outside_the_sensor(tmp_path):
    rec = Recording(num_messages=3, per_message=20)
    rec.x[20 + 4] = 300  # message 2, event 5
    path = write_bag(tmp_path / "x.bag", messages_of(rec, sensors=False))
    text = expect(lambda: read_sequence(path, use_cache=False))
    assert text == f"{path}: /dvs/events message 2, event 5: pixel x (column) is outside the 240 x 180 sensor (300)"
    rec.x[24], rec.y[45] = 3, 180
    path = write_bag(tmp_path / "y.bag", messages_of(rec, sensors=False))
    expect(lambda: read_sequence(path, use_cache=False), "/dvs/events message 3, event 6: pixel y (row)", "(180)")


def test_time_going_backwards_across_messages(tmp_path):
    rec = Recording(num_messages=3, per_message=20)
    rec.event_ns[40] = rec.event_ns[39] - 1000  # message 3 starts 1 us before message 2 ends
    path = write_bag(tmp_path / "back.bag", messages_of(rec, sensors=False))
    prev, now = (BASE_SEC * NS + int(rec.event_ns[i]) for i in (39, 40))
    expect(lambda: read_sequence(path, use_cache=False), "/dvs/events message 3, event 1: time goes backwards",
           f"previous event's {prev // NS}.{prev % NS:09d} s", "sort=True", f"({now // NS}.{now % NS:09d})")
    seq = read_sequence(path, sort=True, use_cache=False)
    assert np.all(np.diff(seq.events.t) >= 0) and len(seq.events) == 60
    order = np.argsort(rec.event_ns, kind="stable")
    np.testing.assert_array_equal(seq.events.x, rec.x[order])


def test_bad_ground_truth(tmp_path):
    rec = Recording(num_messages=2, per_message=20)
    rec.quaternion[9] *= 1.5
    path = write_bag(tmp_path / "q.bag", messages_of(rec, sensors=False))
    expect(lambda: read_sequence(path, use_cache=False), "/optitrack/davis message 10: quaternion norm 1.5",
           "off by more than 1% from 1")
    rec = Recording(num_messages=2, per_message=20)
    msgs = messages_of(rec, sensors=False)
    msgs.append(("/optitrack/davis", "geometry_msgs/msg/PoseStamped", BASE_SEC * NS + int(rec.pose_ns[-1]) + 1,
                 pose_stamped(STORE, BASE_SEC * NS + int(rec.pose_ns[-1]), [0, 0, 0], [0, 0, 0, 1])))
    path = write_bag(tmp_path / "order.bag", msgs)
    expect(lambda: read_sequence(path, use_cache=False), "/optitrack/davis message 302: ground-truth times must be "
           "strictly increasing")


def test_topics(tmp_path, recording):
    only_poses = [m for m in messages_of(recording, sensors=False) if m[0] != "/dvs/events"]
    path = write_bag(tmp_path / "poses.bag", only_poses)
    expect(lambda: read_sequence(path), "no event topic (dvs_msgs/EventArray); the bag has",
           "/optitrack/davis (geometry_msgs/PoseStamped)", "/dvs/camera_info (sensor_msgs/CameraInfo)")
    rec = Recording(num_messages=2, per_message=20)
    no_poses = write_bag(tmp_path / "events.bag", messages_of(rec, poses=False, sensors=False))
    expect(lambda: read_sequence(no_poses), "no ground-truth topic", "--groundtruth FILE")
    seq = read_sequence(no_poses, require_groundtruth=False)
    assert seq.poses is None and len(seq.events) == 40
    both = write_bag(tmp_path / "both.bag", messages_of(rec, sensors=False))
    expect(lambda: rosbag.read_bag(both, events_topic="/events"), "no topic /events; the bag has /dvs/camera_info (sensor_msgs/CameraInfo), /dvs/events (dvs_msgs/EventArray), "
           "/optitrack/davis (geometry_msgs/PoseStamped)")
    expect(lambda: rosbag.read_bag(both, pose_topic="/dvs/camera_info"),
           "the topic /dvs/camera_info is sensor_msgs/CameraInfo, not a pose")
    expect(lambda: rosbag.read_bag(both, events_topic="/optitrack/davis"),
           "/optitrack/davis (geometry_msgs/PoseStamped) is not an event array")


def test_odometry_and_transform_poses(tmp_path):
    rec = Recording(num_messages=2, per_message=20)
    g = STORE.types
    msgs = messages_of(rec, poses=False, info=False, sensors=False)
    for ns, pos, q in zip(rec.pose_ns, rec.position, rec.quaternion):
        point, quat = g["geometry_msgs/msg/Point"](*map(float, pos)), g["geometry_msgs/msg/Quaternion"](*map(float, q))
        cov = g["geometry_msgs/msg/PoseWithCovariance"](pose=g["geometry_msgs/msg/Pose"](position=point, orientation=quat),
                                                         covariance=np.zeros(36))
        zero = g["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
        twist = g["geometry_msgs/msg/TwistWithCovariance"](twist=g["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
                                                            covariance=np.zeros(36))
        t = BASE_SEC * NS + int(ns)
        msgs.append(("/odom", "nav_msgs/msg/Odometry", t, g["nav_msgs/msg/Odometry"](
            header=header(STORE, t), child_frame_id="base_link", pose=cov, twist=twist)))
        msgs.append(("/tf_davis", "geometry_msgs/msg/TransformStamped", t, g["geometry_msgs/msg/TransformStamped"](
            header=header(STORE, t), child_frame_id="davis",
            transform=g["geometry_msgs/msg/Transform"](translation=g["geometry_msgs/msg/Vector3"](*map(float, pos)),
                                                       rotation=quat))))
    path = write_bag(tmp_path / "odom.bag", msgs)
    for topic in ("/odom", "/tf_davis"):
        seq = rosbag.read_bag(path, pose_topic=topic, use_cache=False)
        np.testing.assert_array_equal(seq.poses.position, rec.position)
        np.testing.assert_array_equal(seq.poses.t, expected_t(rec.pose_ns, origin_ns=5_000_000))
    assert len(read_sequence(path, use_cache=False).poses) == 301  # Odometry ranks before TransformStamped


def test_unreadable_bags(tmp_path, monkeypatch, recording):
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    expect(lambda: read_sequence(empty), str(empty), "not a readable ROS 1 bag")
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"#ROSBAG V2.0\n" + os.urandom(300))
    expect(lambda: read_sequence(garbage), "not a readable ROS 1 bag")
    expect(lambda: read_sequence(tmp_path / "missing.bag"), "missing.bag: no such file")
    ros2 = tmp_path / "ros2bag"
    ros2.mkdir()
    (ros2 / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    expect(lambda: read_sequence(ros2), str(ros2), "not a readable ROS 2 bag")  # ROS 2 bags: test_io_rosbag2.py
    # a truncated event message
    rec = Recording(num_messages=2, per_message=20)
    msgs = messages_of(rec, info=False, sensors=False)
    raw = bytes(STORE.serialize_ros1(msgs[1][3], "dvs_msgs/msg/EventArray"))
    msgs[1] = msgs[1][:3] + (raw[:-5],)
    path = write_bag(tmp_path / "short.bag", msgs)
    expect(lambda: read_sequence(path), "/dvs/events message 2: 20 events need")
    # no events at all
    empty_msgs = messages_of(rec, info=False, sensors=False, events=lambda k, index: event_array(STORE, rec, []))
    path = write_bag(tmp_path / "noevents.bag", empty_msgs)
    expect(lambda: read_sequence(path), "no events on /dvs/events (2 messages)")
    # rosbags not installed
    for name in [m for m in sys.modules if m == "rosbags" or m.startswith("rosbags.")]:
        monkeypatch.setitem(sys.modules, name, None)
    expect(lambda: read_sequence(tmp_path / "x.bag"), "reading ROS bags needs rosbags (not installed): pip install 'eventpose[formats]'")


def test_a_cut_or_a_damaged_record_length_of_a_ros1_bag_is_one_line(tmp_path, recording):
    """Every record's header and data length set to 0, 2**31 - 1 or 2**32 - 1, and cuts: read
    whole (a length rosbags does not use) or an InputError naming the bag as a ROS 1 bag."""
    import struct

    path = write_bag(tmp_path / "a.bag", messages_of(recording))
    data = path.read_bytes()
    fields, pos = [], len(b"#ROSBAG V2.0\n")
    while pos + 4 <= len(data):  # records: uint32 header length, header, uint32 data length, data
        fields.append(pos)
        pos += 4 + struct.unpack_from("<I", data, pos)[0]
    damaged = tmp_path / "damaged.bag"
    trials = [data[:cut] for cut in range(1, len(data), max(1, len(data) // 30))]
    for field in fields:
        for value in (0, 2**31 - 1, 2**32 - 1):
            trials.append(data[:field] + struct.pack("<I", value) + data[field + 4:])
    refused = 0
    for bytes_ in trials:
        damaged.write_bytes(bytes_)
        try:
            read_sequence(damaged, use_cache=False)
        except InputError as err:
            refused += 1
            assert "\n" not in str(err) and str(damaged) in str(err), err
            assert "ROS 1 bag" in str(err) or "message" in str(err) or "no " in str(err), err
    assert refused >= len(trials) // 2


# -------------------------------------------------------------------------------------- cache
def test_the_cache_serves_the_second_read(tmp_path, recording, monkeypatch):
    path = write_bag(tmp_path / "a.bag", messages_of(recording))
    other = write_bag(tmp_path / "b.bag", messages_of(Recording(seed=1, num_messages=2, per_message=10)))
    calls = []
    real = rosbag._read
    monkeypatch.setattr(rosbag, "_read", lambda p, **kw: calls.append(p) or real(p, **kw))
    first = read_sequence(path)
    second = read_sequence(path)
    assert len(calls) == 1
    assert isinstance(second.events.t, np.memmap) and not second.events.t.flags.writeable
    for name in "txyp":
        np.testing.assert_array_equal(getattr(second.events, name), getattr(first.events, name))
    np.testing.assert_array_equal(second.poses.as_array(), first.poses.as_array())
    np.testing.assert_array_equal(second.poses.t, first.poses.t)
    assert second.calibration == first.calibration and second.shape == first.shape and second.name == "a"
    # two bags in one folder, and the options that change the content, have their own entries
    assert len(read_sequence(other).events) == 20 and len(read_sequence(other).events) == 20
    assert read_sequence(path).events.t[0] == first.events.t[0]
    assert rosbag.read_bag(path, time_origin="first_event").events.t[0] == 0.0
    assert len(calls) == 3
    names = sorted(p.name for p in (tmp_path / ".eventpose-cache").glob("*.json"))
    assert len(names) == 3 and names[0].startswith("a.bag-events-asis-auto-") and names[2].startswith("b.bag-")
    # touching the bag invalidates
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1000))
    read_sequence(path)
    assert len(calls) == 4
    read_sequence(path, use_cache=False)
    assert len(calls) == 5


# ------------------------------------------------------------------------------ streams and CLI
def test_events_readers_and_streams(bag, recording):
    from eventpose.io.sources import iter_event_chunks

    events, size = read_events(bag)
    assert size == (240, 180)
    np.testing.assert_array_equal(events.t, expected_t(recording.event_ns))
    chunks = list(iter_events(bag, block_size=26 * 1000))
    assert [len(c) for c, _ in chunks] == [1000, 1000, 1000] and {s for _, s in chunks} == {(240, 180)}
    np.testing.assert_array_equal(np.concatenate([c.t for c, _ in chunks]), events.t)
    streamed = list(iter_event_chunks(bag, sensor_size=(240, 180), chunk_events=2000))
    np.testing.assert_array_equal(np.concatenate([c.x for c, _ in streamed]), recording.x)


def test_cli_inspect_json(bag, capsys, tmp_path):
    assert main(["inspect", str(bag), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["num_events"], info["num_poses"], info["width"], info["height"]) == (3000, 301, 240, 180)
    assert info["t_start"] == 0.004 and info["max_gap_s"] == pytest.approx(0.005)
    assert info["num_windows"] > 250
    rec = Recording(num_messages=2, per_message=10)
    rec.x[3] = 240
    bad = write_bag(tmp_path / "bad.bag", messages_of(rec, sensors=False))
    assert main(["inspect", str(bad), "--json"]) == 2
    err = capsys.readouterr().err
    assert err == f"eventpose: error: {bad}: /dvs/events message 1, event 4: pixel x (column) is outside the " \
                  "240 x 180 sensor (240)\n"


def test_reproduce_and_evaluate_find_bags_by_their_stem(bag, tmp_path):
    import shutil

    from types import SimpleNamespace

    from eventpose.evaluation.evaluate import _resolve_sequence_paths
    from eventpose.runs.records import SequenceEntry
    from eventpose.workflows.reproduce import find_sequence

    shutil.copy(bag, tmp_path / "shapes_rotation.bag")
    shutil.copy(bag, tmp_path / "boxes_6dof.bag")
    assert find_sequence(tmp_path, "shapes_rotation") == tmp_path / "shapes_rotation.bag"
    assert read_sequence(tmp_path / "shapes_rotation.bag").name == "shapes_rotation"
    # a run of two sequences given their bags with --data: matched by the bags' stems
    ckpt = SimpleNamespace(sequences=[SequenceEntry("boxes_6dof"), SequenceEntry("shapes_rotation")], path=None)
    paths = _resolve_sequence_paths(ckpt, [tmp_path / "shapes_rotation.bag", tmp_path / "boxes_6dof.bag"])
    assert paths == [tmp_path / "boxes_6dof.bag", tmp_path / "shapes_rotation.bag"]
