"""MVSEC's HDF5 layout: ``davis/left/events`` (N, 4) ``x y t p`` in its ``*_data.hdf5``, camera
poses as 4 x 4 matrices in its ``*_gt.hdf5``; files built here with h5py as MVSEC lays them out.
And the (N, 4) table whose column order is not said: an error, never a guess."""

import json

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from conftest import expect_input_error as expect  # noqa: E402

from eventpose.cli import main  # noqa: E402
from eventpose.geometry import quaternion_to_matrix  # noqa: E402
from eventpose.io import read_events, read_hdf5_events, read_sequence  # noqa: E402
from eventpose.io.hdf5 import read_hdf5_poses  # noqa: E402

T0 = 1506117183.0  # an MVSEC-like absolute stamp (seconds since 1970)


class Mvsec:
    def __init__(self, n=3000, num_poses=101, seed=0):
        rng = np.random.default_rng(seed)
        self.t = T0 + np.sort(rng.uniform(0.0, 1.0, n))
        self.x = rng.integers(0, 346, n).astype(np.float64)
        self.y = rng.integers(0, 260, n).astype(np.float64)
        self.p = rng.choice([-1.0, 1.0], n)
        self.pose_t = T0 + np.linspace(0.0, 1.0, num_poses)
        q = rng.normal(size=(num_poses, 4))
        self.q = q / np.linalg.norm(q, axis=1, keepdims=True)
        self.position = rng.normal(size=(num_poses, 3))

    def write_data(self, path):
        with h5py.File(path, "w") as f:
            f.create_dataset("davis/left/events", data=np.column_stack([self.x, self.y, self.t, self.p]))
            f.create_dataset("davis/left/image_raw", data=np.zeros((2, 260, 346), np.uint8))
            f.create_dataset("davis/left/image_raw_ts", data=self.t[[0, -1]])
        return path

    def matrices(self):
        m = np.zeros((len(self.pose_t), 4, 4))
        m[:, :3, :3] = quaternion_to_matrix(self.q)
        m[:, :3, 3] = self.position
        m[:, 3, 3] = 1.0
        return m

    def write_gt(self, path, matrices=None):
        with h5py.File(path, "w") as f:
            f.create_dataset("davis/left/pose", data=self.matrices() if matrices is None else matrices)
            f.create_dataset("davis/left/pose_ts", data=self.pose_t)
        return path


@pytest.fixture
def mvsec(tmp_path):
    rec = Mvsec()
    return rec, rec.write_data(tmp_path / "indoor_flying1_data.hdf5"), rec.write_gt(tmp_path / "indoor_flying1_gt.hdf5")


def test_mvsec_events_are_x_y_t_p_on_a_346_x_260_sensor(mvsec):
    rec, data, _ = mvsec
    events, size = read_hdf5_events(data)
    assert size == (346, 260)
    np.testing.assert_array_equal(events.t, rec.t)
    np.testing.assert_array_equal(events.x, rec.x.astype(np.uint16))
    np.testing.assert_array_equal(events.y, rec.y.astype(np.uint16))
    np.testing.assert_array_equal(events.p, rec.p.astype(np.int8))
    assert read_hdf5_events(data, sensor_size=(640, 480))[1] == (640, 480)  # asked for: wins


def test_mvsec_ground_truth_matrices_become_poses(mvsec):
    rec, data, gt = mvsec
    poses = read_hdf5_poses(gt)
    np.testing.assert_array_equal(poses.t, rec.pose_t)
    np.testing.assert_array_equal(poses.position, rec.position)
    want = rec.q * np.where(rec.q[:, 3:] < 0, -1.0, 1.0)
    np.testing.assert_allclose(poses.quaternion, want, atol=1e-12)
    expect(lambda: read_sequence(data, use_cache=False), "no ground truth", "--groundtruth")
    seq = read_sequence(data, groundtruth=gt, use_cache=False)
    assert len(seq.poses) == 101 and len(seq.events) == 3000 and (seq.width, seq.height) == (346, 260)


def test_a_bad_pose_matrix_names_its_index(tmp_path):
    rec = Mvsec()
    m = rec.matrices()
    m[7, :3, :3] *= 1.1  # no rotation
    expect(lambda: read_hdf5_poses(rec.write_gt(tmp_path / "a.hdf5", m)), "davis/left/pose[7]: not a rigid transform")
    m = rec.matrices()
    m[3, :3, 0] *= -1  # a reflection
    expect(lambda: read_hdf5_poses(rec.write_gt(tmp_path / "b.hdf5", m)), "davis/left/pose[3]")
    rec.pose_t[5] = rec.pose_t[4]
    expect(lambda: read_hdf5_poses(rec.write_gt(tmp_path / "c.hdf5")), "davis/left/pose_ts[5]: ground-truth times "
           "must be strictly increasing")
    with h5py.File(tmp_path / "none.hdf5", "w") as f:
        f.create_dataset("davis/left/depth_image_raw", data=np.zeros((1, 2, 2)))
    expect(lambda: read_hdf5_poses(tmp_path / "none.hdf5"), "no ground truth", "davis/left/pose (M, 4, 4)")


def test_cli_inspect_mvsec_with_its_gt_file(mvsec, capsys):
    rec, data, gt = mvsec
    assert main(["inspect", str(data), "--groundtruth", str(gt), "--json", "--no-cache"]) == 0
    info = json.loads(capsys.readouterr().out)
    inside = (rec.pose_t[:-1] >= rec.t[0]) & (rec.pose_t[1:] <= rec.t[-1])  # DESIGN's window rule
    assert info["num_poses"] == 101 and (info["width"], info["height"]) == (346, 260)
    assert info["num_windows"] == int(inside.sum()) > 90


def test_an_unnamed_4_column_table_is_an_error_that_says_how_to_name_it(tmp_path, capsys):
    table = np.array([[0.1, 1.0, 2.0, 1.0], [0.2, 3.0, 2.0, 0.0]])
    with h5py.File(tmp_path / "t.h5", "w") as f:
        f.create_dataset("events", data=table)
    text = expect(lambda: read_events(tmp_path / "t.h5"), "events is an (N, 4) table that does not say the order",
                  "attrs['columns'] = 't x y p'", "'x y t p' for MVSEC's")
    assert main(["convert", str(tmp_path / "t.h5"), "--out", str(tmp_path / "o.h5"), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == f"eventpose: error: {text}"
    # named, in any order and spelling: read in that order
    for attr, order in (("t x y p", [0, 1, 2, 3]), ("x,y,t,p", [1, 2, 0, 3]), (np.array([b"p", b"t", b"x", b"y"]),
                                                                               [3, 0, 1, 2])):
        with h5py.File(tmp_path / "t.h5", "w") as f:
            f.create_dataset("events", data=_reorder(table, order))
            f["events"].attrs["columns"] = attr
        events, _ = read_events(tmp_path / "t.h5")
        np.testing.assert_array_equal(events.t, [0.1, 0.2])
        np.testing.assert_array_equal(events.x, [1, 3])
    with h5py.File(tmp_path / "t.h5", "w") as f:
        f.create_dataset("events", data=table).attrs["columns"] = "t x y q"
    expect(lambda: read_events(tmp_path / "t.h5"), "attribute columns must name the four columns", "(t x y q)")


def _reorder(table, order):
    """``table`` (columns t x y p) with column k holding field ``order``'s k-th: ``order[k]``
    is the index in t x y p of the field in column k."""
    return table[:, order]


def _read_both_ways(path, monkeypatch, **kwargs):
    """``read_hdf5_events(path)`` through the table's fast path and through the field-by-field
    checks alone (the fast path turned off): (events or the error's text) for each."""
    from eventpose.errors import InputError
    from eventpose.io import hdf5

    results = []
    for fast in (True, False):
        with monkeypatch.context() as m:
            if not fast:
                m.setattr(hdf5._ChunkReader, "_store_table", lambda *args: False)
            try:
                results.append(read_hdf5_events(path, **kwargs))
            except InputError as err:
                results.append(str(err))
    return results


def test_the_tables_fast_path_reads_and_fails_as_the_field_by_field_checks(tmp_path, monkeypatch):
    """The (N, 4) table's fast path (small blocks, cast and compared back) gives the same events,
    and for anything wrong the same error (the first by the field-by-field order: times over the
    whole chunk before pixels) as the checks it stands in for."""
    from eventpose.io import hdf5

    monkeypatch.setattr(hdf5, "TABLE_READ_EVENTS", 700)
    monkeypatch.setattr(hdf5, "TABLE_BLOCK_EVENTS", 128)
    rec = Mvsec(n=3000)
    clean = np.column_stack([rec.x, rec.y, rec.t, rec.p])
    cases = [
        [], [(5, 0, np.nan)], [(2999, 1, np.inf)], [(1000, 0, -1.0)], [(1000, 0, -0.0)], [(17, 0, 1.5)],
        [(300, 0, 346.0)], [(300, 1, 260.0)], [(301, 0, 70000.0)], [(302, 1, 1e300)], [(303, 1, -np.inf)],
        [(800, 3, 2.0)], [(801, 3, 0.5)], [(802, 3, np.nan)], [(803, 3, 0.0)], [(804, 3, -0.0)], [(805, 3, 300.0)],
        [(900, 2, np.nan)], [(901, 2, T0 - 1)], [(128, 2, T0 - 1)], [(700, 2, T0 - 1)],
        [(500, 2, T0 - 1), (2000, 0, 400.0)], [(100, 0, 1.5), (2500, 2, np.nan)], [(100, 3, 2.0), (2600, 1, 999.0)],
    ]
    for changes in cases:
        table = clean.copy()
        for row, col, value in changes:
            table[row, col] = value
        with h5py.File(tmp_path / "m.hdf5", "w") as f:
            f.create_dataset("davis/left/events", data=table)
        fast, slow = _read_both_ways(tmp_path / "m.hdf5", monkeypatch)
        if isinstance(slow, str):
            assert fast == slow, changes
            continue
        for name in "txyp":
            np.testing.assert_array_equal(getattr(fast[0], name), getattr(slow[0], name), err_msg=str(changes))
        assert fast[1] == slow[1]
    # sorted, with times going back across blocks: the same events, the same count in the warning
    table = clean.copy()
    table[[130, 131, 1400], 2] = table[[131, 130, 10], 2]
    with h5py.File(tmp_path / "m.hdf5", "w") as f:
        f.create_dataset("davis/left/events", data=table)
    fast, slow = _read_both_ways(tmp_path / "m.hdf5", monkeypatch, sort=True)
    np.testing.assert_array_equal(fast[0].t, slow[0].t)
    # streamed in chunks that are not whole blocks: the same chunks, the time order kept across them
    table = clean.copy()
    with h5py.File(tmp_path / "m.hdf5", "w") as f:
        f.create_dataset("davis/left/events", data=table)
    chunks = list(hdf5.iter_hdf5_events(tmp_path / "m.hdf5", chunk_events=333))
    np.testing.assert_array_equal(np.concatenate([c.t for c, _ in chunks]), table[:, 2])
    table[1665, 2] = table[1664, 2] - 1e-6  # back across the 5th and 6th chunks
    with h5py.File(tmp_path / "m.hdf5", "w") as f:
        f.create_dataset("davis/left/events", data=table)
    expect(lambda: list(hdf5.iter_hdf5_events(tmp_path / "m.hdf5", chunk_events=333)),
           "davis/left/events[1665, 2]: time goes backwards")
    # an integer table with its columns named, and a t_offset
    ticks = np.column_stack([np.arange(3000) * 7, rec.x, rec.y, (rec.p > 0)]).astype(np.int64)
    ticks[2000, 1] = -3
    for bad in (False, True):
        with h5py.File(tmp_path / "i.h5", "w") as f:
            f.create_dataset("events", data=ticks if bad else np.abs(ticks)).attrs["columns"] = "t x y p"
            f.attrs["t_offset"] = 10**6
        fast, slow = _read_both_ways(tmp_path / "i.h5", monkeypatch, sensor_size=(346, 260))
        if bad:
            assert fast == slow and "events[2000, 1]: pixel x (column) is outside the 346 x 260 sensor" in fast
        else:
            np.testing.assert_array_equal(fast[0].t, slow[0].t)
            np.testing.assert_array_equal(fast[0].p, slow[0].p)
