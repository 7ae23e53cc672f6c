"""M3ED's HDF5 layout: ``prophesee/left/{x,y,t,p}`` with ``ms_map_idx`` in its ``*_data.h5``, the
ground truth ``Cn_T_C0`` and ``ts`` in its ``*_pose_gt.h5`` / ``*_depth_gt.h5``. Files built here
with h5py as M3ED's published build code lays them out (rosbag2hdf5.py, fasterlio_gt.py: dtypes,
lzf, chunks of 40000 events, kalibr's calibration keys), not downloaded."""

import json
import logging

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from conftest import expect_input_error as expect  # noqa: E402

from eventpose.cli import main  # noqa: E402
from eventpose.geometry import quaternion_to_matrix  # noqa: E402
from eventpose.io import cache, iter_events, read_hdf5_events, read_sequence  # noqa: E402
from eventpose.io.hdf5 import read_hdf5_poses  # noqa: E402

#: a hand-computed golden: the camera at (1, 2, 3) m turned 90 deg about z in C0 is
#: C0_T_Cn = [Rz(90) | p]; M3ED stores Cn_T_C0 = [Rz(90)^T | -Rz(90)^T p]
CN_T_C0_GOLDEN = np.array([[0.0, 1.0, 0.0, -2.0], [-1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, -3.0], [0, 0, 0, 1.0]])


@pytest.fixture(autouse=True)
def no_env(monkeypatch, tmp_path):
    monkeypatch.delenv(cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


class M3ed:
    def __init__(self, n=90_000, num_poses=41, seed=0):
        rng = np.random.default_rng(seed)
        self.t = np.sort(rng.integers(0, 2_000_000, n)).astype(np.int64)  # µs from the sync start, as M3ED's
        self.t[[0, -1]] = 0, 2_000_000  # the first and last pose bound the events: every window exists
        self.x = rng.integers(0, 1280, n).astype(np.uint16)
        self.y = rng.integers(0, 720, n).astype(np.uint16)
        self.p = rng.integers(0, 2, n).astype(np.int8)
        self.ts = np.linspace(0, 2_000_000, num_poses).astype(np.int64)  # the lidar odometry's, 10 Hz-like
        q = rng.normal(size=(num_poses, 4))
        self.q = q / np.linalg.norm(q, axis=1, keepdims=True)  # camera in C0
        self.position = rng.normal(size=(num_poses, 3))

    def write_data(self, path, *, side="left", index=True, resolution=(1280, 720), model="radtan"):
        with h5py.File(path, "w") as f:
            f.attrs["version"] = "v1.0-0-g0000000"
            f.attrs["raw_bag_name"] = "car_urban_day_1.bag"
            g = f.create_group(f"prophesee/{side}")
            for name, values in (("x", self.x), ("y", self.y), ("t", self.t), ("p", self.p)):
                g.create_dataset(name, data=values, compression="lzf", chunks=(40000,), maxshape=(None,))
            if index:  # as compute_ms_index_map: the first event at or after each whole ms
                edges = np.arange(0, int(np.floor(self.t[-1] / 1e3))) * 1e3
                g.create_dataset("ms_map_idx", data=np.searchsorted(self.t, edges).astype(np.uint64))
            calib = g.create_group("calib")
            calib["intrinsics"] = np.array([1033.2, 1032.9, 633.1, 361.8])
            calib["distortion_coeffs"] = np.array([-0.081, 0.162, 0.0004, -0.0002])
            calib["distortion_model"] = model
            calib["camera_model"] = "pinhole"
            if resolution is not None:
                calib["resolution"] = np.array(resolution)
            calib["T_to_prophesee_left"] = np.eye(4)
            f.create_dataset("ovc/left/data", data=np.zeros((1, 4, 4, 1), np.uint8))
        return path

    def c0_t_cn(self):
        m = np.zeros((len(self.ts), 4, 4))
        m[:, :3, :3] = quaternion_to_matrix(self.q)
        m[:, :3, 3] = self.position
        m[:, 3, 3] = 1.0
        return m

    def write_pose(self, path, matrices=None, ts=None, *, depth=False):
        with h5py.File(path, "w") as f:
            f.attrs["cam_name"] = "/prophesee/left"
            f.create_dataset("Cn_T_C0", data=np.linalg.inv(self.c0_t_cn()) if matrices is None else matrices)
            f.create_dataset("Ln_T_L0", data=np.tile(np.eye(4), (len(self.ts), 1, 1)))
            f.create_dataset("ts", data=self.ts if ts is None else ts)
            f.create_dataset("ts_map_prophesee_left_t", data=np.searchsorted(self.t, self.ts).astype(np.uint64))
            if depth:
                f.create_dataset("depth/prophesee/left", data=np.zeros((len(self.ts), 2, 2), np.float32))
        return path


@pytest.fixture
def m3ed(tmp_path):
    rec = M3ed()
    return (rec, rec.write_data(tmp_path / "car_urban_day_1_data.h5"),
            rec.write_pose(tmp_path / "car_urban_day_1_pose_gt.h5"))


def test_events_are_read_from_prophesee_left_in_microseconds(m3ed):
    rec, data, _ = m3ed
    events, size = read_hdf5_events(data)
    assert size == (1280, 720)
    np.testing.assert_array_equal(events.t, rec.t / 1e6)
    np.testing.assert_array_equal(events.x, rec.x)
    np.testing.assert_array_equal(events.y, rec.y)
    np.testing.assert_array_equal(events.p, np.where(rec.p > 0, 1, -1))
    chunks = list(iter_events(data, block_size=26 * 10_000))
    assert len(chunks) == 9 and np.array_equal(np.concatenate([c.t for c, _ in chunks]), events.t)


def test_the_sensor_is_the_calibrations_resolution_else_the_evk4s(tmp_path):
    rec = M3ed(n=2000)
    assert read_hdf5_events(rec.write_data(tmp_path / "a.h5", resolution=None))[1] == (1280, 720)
    expect(lambda: read_hdf5_events(rec.write_data(tmp_path / "b.h5", resolution=(640, 480))),
           "pixel x (column) is outside the 640 x 480 sensor")
    expect(lambda: read_hdf5_events(rec.write_data(tmp_path / "c.h5", resolution=(1280, 720, 3))),
           "prophesee/left/calib/resolution (width, height)", "must be two values")


def test_the_right_camera_when_there_is_no_left(tmp_path):
    rec = M3ed(n=2000)
    events, _ = read_hdf5_events(rec.write_data(tmp_path / "r.h5", side="right"))
    np.testing.assert_array_equal(events.x, rec.x)


def test_without_ms_map_idx_it_is_not_taken_for_m3ed(tmp_path):
    rec = M3ed(n=2000)
    path = rec.write_data(tmp_path / "no_index.h5", index=False)
    expect(lambda: read_hdf5_events(path), str(path), "prophesee/left holds event columns where M3ED keeps them",
           "no 1-D integer ms_map_idx", "calib, p, t, x, y")


def test_the_pose_file_gives_the_inverse_of_cn_t_c0(m3ed, tmp_path):
    rec, _, pose = m3ed
    poses = read_hdf5_poses(pose)
    np.testing.assert_array_equal(poses.t, rec.ts / 1e6)
    np.testing.assert_allclose(poses.position, rec.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(poses.quaternion, rec.q * np.where(rec.q[:, 3:] < 0, -1.0, 1.0), atol=1e-12)
    golden = rec.write_pose(tmp_path / "golden_pose_gt.h5", matrices=np.stack([CN_T_C0_GOLDEN] * 2),
                            ts=np.array([0, 100_000]))
    one = read_hdf5_poses(golden)
    np.testing.assert_allclose(one.position[0], [1.0, 2.0, 3.0], atol=1e-15)
    np.testing.assert_allclose(one.quaternion[0], [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)


def test_a_sequence_and_the_cli_pair_the_pose_or_depth_file(m3ed, tmp_path, capsys):
    rec, data, pose = m3ed
    expect(lambda: read_sequence(data, use_cache=False), "no ground truth", "*_pose_gt.h5", "--groundtruth")
    seq = read_sequence(data, groundtruth=pose, use_cache=False)
    assert (seq.width, seq.height) == (1280, 720) and len(seq.poses) == 41
    c = seq.calibration
    assert (c.fx, c.fy, c.cx, c.cy) == (1033.2, 1032.9, 633.1, 361.8)
    assert c.distortion == (-0.081, 0.162, 0.0004, -0.0002, 0.0)
    depth = rec.write_pose(tmp_path / "car_urban_day_1_depth_gt.h5", depth=True)
    assert main(["inspect", str(data), "--groundtruth", str(depth), "--json", "--no-cache"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["num_poses"] == 41 and info["num_windows"] == 40 and info["width"] == 1280


def test_another_distortion_model_keeps_the_intrinsics_alone(tmp_path, caplog):
    rec = M3ed(n=2000)
    path = rec.write_data(tmp_path / "fisheye.h5", model="equidistant")
    with caplog.at_level(logging.WARNING):
        seq = read_sequence(path, require_groundtruth=False, use_cache=False)
    assert seq.calibration.fx == 1033.2 and seq.calibration.distortion == (0.0,) * 5
    assert "'equidistant'" in caplog.text


def test_bad_ground_truth_names_the_dataset_row_and_value(m3ed, tmp_path, capsys):
    rec, data, _ = m3ed
    matrices = np.linalg.inv(rec.c0_t_cn())
    matrices[5, :3, :3] *= 1.1
    bad = rec.write_pose(tmp_path / "bad_pose_gt.h5", matrices=matrices)
    assert main(["inspect", str(data), "--groundtruth", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"eventpose: error: {bad}: Cn_T_C0[5]: not a rigid transform"), err
    expect(lambda: read_hdf5_poses(rec.write_pose(tmp_path / "f.h5", ts=rec.ts / 1e6)), "ts must be (M,) integers (us)")
    back = rec.ts.copy()
    back[9] = back[8]
    expect(lambda: read_hdf5_poses(rec.write_pose(tmp_path / "b.h5", ts=back)), "ts[9]: ground-truth times must be "
           "strictly increasing")
    with h5py.File(tmp_path / "half.h5", "w") as f:
        f.create_dataset("Cn_T_C0", data=matrices)
    expect(lambda: read_hdf5_poses(tmp_path / "half.h5"), "M3ED's ground truth needs both Cn_T_C0 and ts")
