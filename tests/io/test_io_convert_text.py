"""``eventpose convert SRC --out DIR``: any readable source into the dataset's text layout,
exactly (the folder read back gives the same arrays), and back into HDF5."""


import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from conftest import expect_input_error as expect  # noqa: E402
from conftest import make_sequence  # noqa: E402

from eventpose.cli import main  # noqa: E402
from eventpose.io import convert, read_sequence, write_hdf5_events, write_sequence  # noqa: E402
from eventpose.types import Calibration, EventArray, Sequence  # noqa: E402


def assert_same(a: Sequence, b: Sequence) -> None:
    for name in ("t", "x", "y", "p"):
        np.testing.assert_array_equal(getattr(a.events, name), getattr(b.events, name))
        assert getattr(a.events, name).dtype == getattr(b.events, name).dtype
    assert (a.width, a.height) == (b.width, b.height)
    assert (a.poses is None) == (b.poses is None)
    if a.poses is not None:
        np.testing.assert_array_equal(a.poses.t, b.poses.t)
        np.testing.assert_array_equal(a.poses.position, b.poses.position)
        np.testing.assert_array_equal(a.poses.quaternion, b.poses.quaternion)
    assert a.calibration == b.calibration


@pytest.fixture
def source(tmp_path):
    """An HDF5 file (DSEC layout, µs times from 5 s) with poses and a calibration, on a
    346 x 260 sensor, written by h5py through our writer; read as the reference."""
    seq = make_sequence(width=346, height=260, seed=2)
    t = (5_000_000 + np.rint(seq.events.t * 1e6)) / 1e6  # whole µs, correctly rounded
    seq = Sequence("rec", EventArray(t, seq.events.x, seq.events.y, seq.events.p),
                   seq.poses.__class__(seq.poses.t + 5.0, seq.poses.position, seq.poses.quaternion),
                   Calibration(199.1, 198.8, 132.2, 110.7, (-0.37, 0.15, -0.0003, -0.0008, 0.0)), 346, 260)
    path = write_hdf5_events(tmp_path / "rec.h5", seq.events, (346, 260), poses=seq.poses,
                             calibration=seq.calibration)
    return path, read_sequence(path, use_cache=False)


def test_hdf5_to_text_to_hdf5_is_exact(source, tmp_path, capsys):
    path, want = source
    assert main(["convert", str(path), "--out", str(tmp_path / "txt"), "--no-progress"]) == 0
    assert "text" in capsys.readouterr().out
    assert (tmp_path / "txt" / "events.txt").read_text().splitlines()[0] == "346 260"
    as_text = read_sequence(tmp_path / "txt", use_cache=False)
    assert_same(as_text, want)
    result = convert(tmp_path / "txt", tmp_path / "again.h5")
    assert result.num_poses == len(want.poses)
    assert_same(read_sequence(tmp_path / "again.h5", use_cache=False), want)


def test_an_ecd_folder_round_trips_through_text(tmp_path):
    seq = make_sequence()
    write_sequence(tmp_path / "a", seq, write_header=True)
    want = read_sequence(tmp_path / "a", use_cache=False)
    convert(tmp_path / "a", tmp_path / "b")
    assert_same(read_sequence(tmp_path / "b", use_cache=False), want)


def test_mvsec_with_its_gt_file_round_trips(tmp_path):
    from test_io_mvsec import Mvsec

    rec = Mvsec()
    data, gt = rec.write_data(tmp_path / "d_data.hdf5"), rec.write_gt(tmp_path / "d_gt.hdf5")
    want = read_sequence(data, groundtruth=gt, use_cache=False)
    assert main(["convert", str(data), "--groundtruth", str(gt), "--out", str(tmp_path / "mv"), "--no-progress"]) == 0
    got = read_sequence(tmp_path / "mv", use_cache=False)
    assert_same(got, want)


def test_ros2_bag_round_trips(tmp_path):
    pytest.importorskip("rosbags")
    from test_io_rosbag2 import Recording, messages_of, write_bag2

    bag = write_bag2(tmp_path / "bag", messages_of(Recording()), "mcap")
    want = read_sequence(bag, use_cache=False)
    convert(bag, tmp_path / "bagtxt")
    assert_same(read_sequence(tmp_path / "bagtxt", use_cache=False), want)


def test_times_finer_than_a_nanosecond_are_refused_not_rounded(tmp_path, capsys):
    events = EventArray.from_columns(np.array([0.1, 0.2 + 1e-12, 0.3]), [1, 2, 3], [1, 1, 1], [0, 1, 1])
    path = write_hdf5_events(tmp_path / "fine.h5", events, (8, 8), time_unit="exact")
    expect(lambda: convert(path, tmp_path / "out"), str(path), "event 1 has a time that 9 decimals do not give back",
           "--out FILE.h5 --time-unit exact", repr(0.2 + 1e-12))
    assert not (tmp_path / "out" / "events.txt").exists()
    convert(path, tmp_path / "fine2.h5", time_unit="exact")  # HDF5 keeps them
    np.testing.assert_array_equal(read_sequence(tmp_path / "fine2.h5", require_groundtruth=False).events.t, events.t)


def test_output_folder_checks(source, tmp_path, capsys):
    path, _ = source
    events_only = tmp_path / "ev.h5"
    write_hdf5_events(events_only, read_sequence(path).events, (346, 260))
    out = tmp_path / "stale"
    out.mkdir()
    (out / "groundtruth.txt").write_text("0 0 0 0 0 0 0 1\n")
    expect(lambda: convert(events_only, out), str(out), "holds groundtruth.txt already", "--force")
    convert(events_only, out, force=True)  # replaced whole: no stale groundtruth.txt read back as the source's
    assert sorted(p.name for p in out.iterdir()) == ["events.txt"]
    assert read_sequence(out, require_groundtruth=False, use_cache=False).poses is None
    expect(lambda: convert(path, tmp_path / "ev.h5"), "ev.h5: exists already", "--force")
    (tmp_path / "file").write_text("x")
    assert main(["convert", str(path), "--out", str(tmp_path / "file"), "--no-progress"]) == 2
    assert "--out must be a folder" in capsys.readouterr().err
    assert main(["convert", str(path), "--out", str(tmp_path / "t2"), "--compression", "gzip"]) == 2
    assert "--compression applies to HDF5 output" in capsys.readouterr().err


def test_a_conversion_never_writes_onto_its_own_source(source, tmp_path, capsys):
    """The source itself, or a folder that holds it, is refused as --out, --force or not (a
    forced replace would remove the source); the source is left as it was."""
    path, reference = source
    folder = tmp_path / "seq"
    convert(path, folder)
    before = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    (tmp_path / "link").symlink_to(folder)
    for src, out in [(folder, folder), (folder, tmp_path / "link"), (folder / "events.txt", folder),
                     (path, path), (path, tmp_path), (folder, tmp_path)]:
        for force in ([], ["--force"]):
            code = main(["convert", str(src), "--out", str(out), "--no-progress", *force])
            err = capsys.readouterr().err.strip().splitlines()
            assert code == 2 and len(err) == 1 and f"error: {out}: " in err[0], (src, out, err)
            assert "conversion's source" in err[0] or "conversion's own source" in err[0], err
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == before
    assert_same(read_sequence(path, use_cache=False), reference)
    convert(folder, folder / "again")  # inside the source folder: nothing of the source is written
    assert_same(read_sequence(folder / "again", use_cache=False), read_sequence(folder, use_cache=False))
