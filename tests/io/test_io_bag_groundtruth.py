"""A ROS bag's pose topic as ``--groundtruth``: mocap poses recorded in their own bag (ROS 1,
ROS 2 sqlite3 and MCAP, written here with rosbags' own writers and serializers), paired with
events from another file (an aedat4 written by faery, an HDF5 file, an events.txt folder)."""

import json
from fractions import Fraction

import numpy as np
import pytest

pytest.importorskip("rosbags")

from conftest import expect_input_error as expect  # noqa: E402
from test_io_groundtruth import TINY  # noqa: E402
from test_io_rosbag import STORE, pose_stamped, write_bag  # noqa: E402
from test_io_rosbag2 import STORE as STORE2  # noqa: E402
from test_io_rosbag2 import write_bag2  # noqa: E402

from eventpose.cli import main  # noqa: E402
from eventpose.io import cache, read_sequence, rosbag, write_hdf5_events, write_sequence  # noqa: E402
from eventpose.io.sources import read_poses  # noqa: E402
from eventpose.types import EventArray, Sequence  # noqa: E402

NS = 1_000_000_000
BASE_SEC = 1700000000
NUM_POSES = 61
POSE_NS = BASE_SEC * NS + 3_000_000 + 5_000_000 * np.arange(NUM_POSES, dtype=np.int64)  # 3 ms .. 303 ms


@pytest.fixture(autouse=True)
def no_env(monkeypatch, tmp_path):
    monkeypatch.delenv(cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


def trajectory(seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(NUM_POSES, 4))
    return rng.normal(size=(NUM_POSES, 3)), q / np.linalg.norm(q, axis=1, keepdims=True)


def absolute_seconds(ns) -> np.ndarray:
    """The float64 nearest to each stamp in seconds, computed exactly (an independent golden)."""
    return np.array([float(Fraction(int(v), NS)) for v in ns])


def canonical(q):
    return q * np.where(q[:, 3:] < 0, -1.0, 1.0)


def mocap_messages(position, quaternion, *, topic="/vicon/davis", store=STORE, ros2=False):
    """PoseStamped on ``topic`` plus what a mocap bag also holds (a String topic)."""
    g = store.types
    out = []
    for ns, pos, q in zip(POSE_NS, position, quaternion):
        if ros2:
            pose = g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](*map(float, pos)),
                                               orientation=g["geometry_msgs/msg/Quaternion"](*map(float, q)))
            msg = g["geometry_msgs/msg/PoseStamped"](
                header=g["std_msgs/msg/Header"](stamp=g["builtin_interfaces/msg/Time"](sec=int(ns) // NS,
                                                                                       nanosec=int(ns) % NS),
                                                frame_id="world"), pose=pose)
        else:
            msg = pose_stamped(store, int(ns), pos, q)
        out.append((topic, "geometry_msgs/msg/PoseStamped", int(ns), msg))
    out.append(("/note", "std_msgs/msg/String", int(POSE_NS[0]), g["std_msgs/msg/String"](data="take 1")))
    return out


@pytest.fixture(scope="module")
def mocap():
    return trajectory()


@pytest.fixture
def ros1_bag(tmp_path, mocap):
    return write_bag(tmp_path / "mocap.bag", mocap_messages(*mocap))


def events_on_the_bags_clock(n=4000, width=64, height=48, seed=1):
    """Events between the first and last pose, in whole µs since 1970 (a DV recording's clock)."""
    rng = np.random.default_rng(seed)
    t_us = np.sort(rng.integers(int(POSE_NS[0]) // 1000, int(POSE_NS[-1]) // 1000, n))
    return t_us, rng.integers(0, width, n), rng.integers(0, height, n), rng.integers(0, 2, n)


def test_a_ros1_bag_gives_its_pose_topic_with_absolute_stamps(ros1_bag, mocap):
    position, quaternion = mocap
    poses = rosbag.read_bag_poses(ros1_bag)
    np.testing.assert_allclose(poses.t, absolute_seconds(POSE_NS), rtol=0, atol=2.5e-7)  # float64's step at 1.7e9 s
    np.testing.assert_array_equal(poses.position, position)
    np.testing.assert_allclose(poses.quaternion, canonical(quaternion), rtol=0, atol=1e-15)
    assert read_poses(ros1_bag).t.tolist() == poses.t.tolist()


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_a_ros2_bag_folder_and_its_storage_file(tmp_path, mocap, storage):
    position, quaternion = mocap
    folder = write_bag2(tmp_path / f"mocap_{storage}", mocap_messages(*mocap, store=STORE2, ros2=True), storage)
    storage_file = next(p for p in folder.iterdir() if p.suffix in (".db3", ".mcap"))
    for path in (folder, storage_file):
        poses = read_poses(path)
        np.testing.assert_allclose(poses.t, absolute_seconds(POSE_NS), rtol=0, atol=2.5e-7)
        np.testing.assert_array_equal(poses.position, position)
        np.testing.assert_allclose(poses.quaternion, canonical(quaternion), rtol=0, atol=1e-15)


def test_the_topic_choice_follows_the_bag_readers(tmp_path, mocap):
    position, quaternion = mocap
    other = trajectory(seed=5)
    msgs = mocap_messages(*mocap, topic="/vicon/davis") + mocap_messages(*other, topic="/optitrack/davis")[:-1]
    path = write_bag(tmp_path / "two.bag", msgs)
    np.testing.assert_array_equal(read_poses(path).position, other[0])  # /optitrack/davis is preferred
    np.testing.assert_array_equal(read_poses(path, pose_topic="/vicon/davis").position, position)
    expect(lambda: read_poses(path, pose_topic="/nothing"), str(path), "no topic /nothing; the bag has")
    expect(lambda: read_poses(path, pose_topic="/note"), "the topic /note is std_msgs/String, not a pose")
    expect(lambda: read_poses(tmp_path / "x.txt", pose_topic="/vicon/davis"), "a pose topic applies to a ROS bag")


def test_a_bag_without_a_pose_topic_is_one_clear_error(tmp_path):
    path = write_bag(tmp_path / "notes.bag", [("/note", "std_msgs/msg/String", BASE_SEC * NS,
                                                STORE.types["std_msgs/msg/String"](data="no poses"))])
    text = expect(lambda: rosbag.read_bag_poses(path), str(path), "no ground-truth topic",
                  "geometry_msgs/PoseStamped", "--groundtruth needs one", "the bag has /note (std_msgs/String)")
    assert "require_groundtruth" not in text


def test_a_truncated_pose_message_names_the_topic_and_message(tmp_path, mocap):
    msgs = mocap_messages(*mocap)
    good = STORE.serialize_ros1(msgs[3][3], msgs[3][1])
    msgs[3] = (*msgs[3][:3], bytes(good[:30]))
    path = write_bag(tmp_path / "cut.bag", msgs)
    expect(lambda: read_poses(path), str(path), "/vicon/davis message 4: truncated (30 bytes)")


def test_stamps_going_back_and_a_bad_quaternion(tmp_path, mocap):
    position, quaternion = mocap
    bad = quaternion.copy()
    bad[7] *= 1.5
    expect(lambda: read_poses(write_bag(tmp_path / "q.bag", mocap_messages(position, bad))),
           "/vicon/davis message 8: quaternion norm 1.5 is off")
    msgs = mocap_messages(*mocap)
    ns = int(POSE_NS[2])
    msgs[5] = (msgs[5][0], msgs[5][1], msgs[5][2], pose_stamped(STORE, ns, position[5], quaternion[5]))
    expect(lambda: read_poses(write_bag(tmp_path / "back.bag", msgs)), "/vicon/davis message 6",
           "strictly increasing")


# ------------------------------------------------------------------------------- paired, CLI
def test_cli_inspect_pairs_an_aedat4_with_the_mocap_bag(tmp_path, ros1_bag, capsys):
    faery = pytest.importorskip("faery")
    t_us, x, y, p = events_on_the_bags_clock()
    ev = np.zeros(len(t_us), faery.EVENTS_DTYPE)
    ev["t"], ev["x"], ev["y"], ev["p"] = t_us, x, y, p.astype(bool)
    rec = tmp_path / "rec.aedat4"
    faery.events_stream_from_array(ev, dimensions=(64, 48)).to_file(rec)
    assert main(["inspect", str(rec), "--groundtruth", str(ros1_bag), "--json", "--no-cache"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["num_poses"] == NUM_POSES and info["num_events"] == len(t_us)
    # windows: between consecutive stamps inside the events' span
    inside = np.flatnonzero((POSE_NS // 1000 >= t_us[0]) & (POSE_NS // 1000 <= t_us[-1]))
    assert info["num_windows"] == len(inside) - 1 and info["max_gap_s"] == pytest.approx(0.005, abs=1e-6)


def test_cli_no_pose_topic_and_another_clock_are_one_line_exit_2(tmp_path, ros1_bag, capsys):
    seq = Sequence("rel", EventArray.from_columns(np.linspace(0.0, 0.3, 100), np.zeros(100), np.zeros(100),
                                                  np.ones(100)), None, None, 8, 6)
    folder = tmp_path / "rel"
    write_sequence(folder, seq, write_header=True)
    assert main(["inspect", str(folder), "--groundtruth", str(ros1_bag)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"eventpose: error: {ros1_bag}: the ground truth spans"), err
    assert "absolute ROS stamps" in err[0]
    notes = write_bag(tmp_path / "notes.bag", [("/note", "std_msgs/msg/String", BASE_SEC * NS,
                                                 STORE.types["std_msgs/msg/String"](data="x"))])
    assert main(["inspect", str(folder), "--groundtruth", str(notes)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"eventpose: error: {notes}: no ground-truth topic"), err


def test_train_records_the_bag_and_evaluate_reads_it_again(tmp_path, mocap, capsys):
    pytest.importorskip("h5py")
    folder = write_bag2(tmp_path / "mocap2", mocap_messages(*mocap, store=STORE2, ros2=True), "mcap")
    t_us, x, y, p = events_on_the_bags_clock(n=6000, width=24, height=18)
    h5 = write_hdf5_events(tmp_path / "rec.h5", EventArray.from_columns(t_us / 1e6, x, y, p), (24, 18))
    run = tmp_path / "run"
    assert main(["train", "--data", str(h5), "--groundtruth", str(folder), "--out", str(run), "--epochs", "1",
                 "--no-progress", *TINY]) == 0
    from eventpose.runs.checkpoint import load_checkpoint

    assert load_checkpoint(run / "checkpoints" / "best.pt").sequences[0].groundtruth == str(folder.resolve())
    capsys.readouterr()
    assert main(["evaluate", str(run), "--json", "--no-plots", "--fractions", "none"]) == 0
    assert json.loads(capsys.readouterr().out)["sequences"][0]["num_test"] > 0
    seq = read_sequence(h5, groundtruth=folder, use_cache=False)
    np.testing.assert_array_equal(seq.poses.position, mocap[0])
    with pytest.raises(ValueError, match="groundtruth_topic"):
        read_sequence(h5, groundtruth_topic="/vicon/davis")


# ------------------------------------------------------------------------- --groundtruth-topic
@pytest.fixture
def two_topic_bag(tmp_path, mocap):
    """A ROS 2 bag (sqlite3) with two pose topics: /vicon/davis (``mocap``) and the preferred
    /optitrack/davis (another trajectory)."""
    other = trajectory(seed=5)
    msgs = (mocap_messages(*mocap, topic="/vicon/davis", store=STORE2, ros2=True)
            + mocap_messages(*other, topic="/optitrack/davis", store=STORE2, ros2=True)[:-1])
    return write_bag2(tmp_path / "two_topics", msgs, "sqlite3"), other


def events_h5(tmp_path):
    pytest.importorskip("h5py")
    t_us, x, y, p = events_on_the_bags_clock(n=6000, width=24, height=18)
    return write_hdf5_events(tmp_path / "rec.h5", EventArray.from_columns(t_us / 1e6, x, y, p), (24, 18))


def test_cli_groundtruth_topic_chooses_the_pose_topic(tmp_path, mocap, two_topic_bag, capsys):
    bag, other = two_topic_bag
    h5 = events_h5(tmp_path)
    for topic, expected in ((None, other), ("/vicon/davis", mocap)):
        out = tmp_path / f"out{topic is None}.h5"
        flags = [] if topic is None else ["--groundtruth-topic", topic]
        assert main(["convert", str(h5), "--groundtruth", str(bag), *flags, "--out", str(out), "--no-progress"]) == 0
        np.testing.assert_array_equal(read_sequence(out, use_cache=False).poses.position, expected[0])
    capsys.readouterr()
    assert main(["inspect", str(h5), "--groundtruth", str(bag), "--groundtruth-topic", "/vicon/davis", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["num_poses"] == NUM_POSES
    for argv, start in ((["--groundtruth", str(bag), "--groundtruth-topic", "/nothing"], f"{bag}: no topic /nothing"),
                        (["--groundtruth-topic", "/vicon/davis"], "command line: --groundtruth-topic names the pose "
                                                                  "topic of a --groundtruth bag")):
        assert main(["inspect", str(h5), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"eventpose: error: {start}"), err


def test_train_records_the_topic_and_evaluate_reads_it_again(tmp_path, mocap, two_topic_bag, capsys, monkeypatch):
    bag, _ = two_topic_bag
    h5 = events_h5(tmp_path)
    run = tmp_path / "run"
    assert main(["train", "--data", str(h5), "--groundtruth", str(bag), "--groundtruth-topic", "/vicon/davis",
                 "--out", str(run), "--epochs", "1", "--no-progress", *TINY]) == 0
    from eventpose.runs.checkpoint import load_checkpoint

    entry = load_checkpoint(run / "checkpoints" / "best.pt").sequences[0]
    assert (entry.groundtruth, entry.groundtruth_topic) == (str(bag.resolve()), "/vicon/davis")
    asked = []
    read_bag_poses = rosbag.read_bag_poses
    monkeypatch.setattr(rosbag, "read_bag_poses", lambda path, **kw: asked.append(kw["pose_topic"])
                        or read_bag_poses(path, **kw))
    capsys.readouterr()
    evaluate = ["evaluate", str(run), "--json", "--no-plots", "--fractions", "none"]
    assert main(evaluate) == 0 and asked == ["/vicon/davis"]  # the recorded topic
    assert json.loads(capsys.readouterr().out)["sequences"][0]["num_test"] > 0
    assert main([*evaluate, "--groundtruth-topic", "/optitrack/davis"]) == 0 and asked[-1] == "/optitrack/davis"
    assert main([*evaluate, "--groundtruth", str(bag)]) == 0 and asked[-1] is None  # a file given anew: its default
    capsys.readouterr()
    plain = tmp_path / "plain"
    write_sequence(plain, read_sequence(h5, groundtruth=bag, use_cache=False), write_header=True)
    assert main(["train", "--data", str(plain), "--out", str(tmp_path / "run2"), "--epochs", "1", "--no-progress",
                 *TINY]) == 0
    assert load_checkpoint(tmp_path / "run2" / "checkpoints" / "best.pt").sequences[0].groundtruth_topic is None
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "run2"), "--groundtruth-topic", "/vicon/davis", "--no-plots"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--groundtruth-topic names the pose topic of a ground-truth bag" in err[0], err
