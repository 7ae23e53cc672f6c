"""Reading and writing the Event Camera Dataset layout (folder or zip)."""

import logging
import zipfile

import numpy as np
import pytest

from eventpose.data.windows import groundtruth_gaps, max_gap_s
from eventpose.errors import InputError
from eventpose.geometry import QUATERNION_NORM_TOLERANCE
from eventpose.io import (
    ecd,
    read_calibration,
    read_events,
    read_groundtruth,
    read_sequence,
    write_sequence,
)
from eventpose.types import Calibration, EventArray, PoseArray, Sequence

EVENTS = "0.000000000 33 39 1\n0.000011001 158 145 1\n0.000050000 88 143 0\n0.000055000 0 179 0\n"
GROUNDTRUTH = ("0.000000 1.0 2.0 3.0 0.0 0.0 0.0 1.0\n"
               "0.005000 1.1 2.0 3.0 0.0 0.0 0.0 -1.0\n"
               "0.010000 1.2 2.0 3.0 0.0 0.0 0.7071067811865476 0.7071067811865476\n")


def write(path, content: str | bytes):
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    return path


def make_folder(root, events=EVENTS, groundtruth=GROUNDTRUTH, calib="200 200 120 90 -0.3 0.1\n"):
    root.mkdir(parents=True, exist_ok=True)
    write(root / "events.txt", events)
    if groundtruth is not None:
        write(root / "groundtruth.txt", groundtruth)
    if calib is not None:
        write(root / "calib.txt", calib)
    write(root / "images.txt", "0.0 images/frame_00000000.png\n")
    write(root / "imu.txt", "0.0 0 0 9.81 0 0 0\n")
    return root


def expect_error(fn, *, line, value, name, message=None):
    with pytest.raises(InputError) as err:
        fn()
    text = str(err.value)
    assert name in text
    assert err.value.line == line, text
    assert f":{line}: " in text
    assert f"({value})" in text or f"({value} " in text or str(value) in text, text
    if message is not None:
        assert message in text, text
    return err.value


# ------------------------------------------------------------------------------------- events
def test_read_events_golden(tmp_path):
    ev, size = read_events(write(tmp_path / "events.txt", EVENTS))
    assert size == (240, 180)
    assert ev.t.tolist() == [0.0, 0.000011001, 0.00005, 0.000055]
    assert ev.x.tolist() == [33, 158, 88, 0] and ev.y.tolist() == [39, 145, 143, 179]
    assert ev.p.tolist() == [1, 1, -1, -1]
    assert (ev.t.dtype, ev.x.dtype, ev.y.dtype, ev.p.dtype) == (np.float64, np.uint16, np.uint16, np.int8)


@pytest.mark.parametrize(
    "variant",
    [
        EVENTS.replace("\n", "\r\n"),
        EVENTS.replace("\n", " \n"),
        EVENTS.replace("\n", "  \t \r\n"),
        "# t x y p\n" + EVENTS[:42] + "# in between\n\n  # indented\n" + EVENTS[42:] + "\n\n",
        EVENTS.rstrip("\n"),  # no newline at the end
        EVENTS.replace(" 1\n", " +1\n").replace(" 0\n", " -1\n"),
    ],
    ids=["crlf", "trailing-blank", "tabs-crlf", "comments-blank-lines", "no-final-newline", "plus-minus-one"],
)
def test_read_events_variants(tmp_path, variant):
    ev, size = read_events(write(tmp_path / "events.txt", variant))
    ref, _ = read_events(write(tmp_path / "ref.txt", EVENTS))
    assert size == (240, 180)
    for name in "txyp":
        np.testing.assert_array_equal(getattr(ev, name), getattr(ref, name))


def test_header_sets_sensor_size(tmp_path):
    ev, size = read_events(write(tmp_path / "events.txt", "# DAVIS346\r\n346 260\r\n0.1 345 259 1\r\n"))
    assert size == (346, 260) and ev.x.tolist() == [345]


def test_header_wins_over_the_option_with_a_warning(tmp_path, caplog):
    path = write(tmp_path / "events.txt", "346 260\n0.1 300 200 1\n")
    with caplog.at_level(logging.WARNING):
        _, size = read_events(path, sensor_size=(240, 180))
    assert size == (346, 260) and "346 x 260" in caplog.text


def test_sensor_size_option(tmp_path):
    path = write(tmp_path / "events.txt", "0.1 300 200 1\n")
    assert read_events(path, sensor_size=(346, 260))[1] == (346, 260)
    expect_error(lambda: read_events(path), line=1, value="300", name="events.txt", message="outside the 240 x 180")


def test_bad_header(tmp_path):
    path = write(tmp_path / "events.txt", "240 abc\n0.1 1 2 1\n")
    expect_error(lambda: read_events(path), line=1, value="240 abc", name="events.txt")
    path = write(tmp_path / "events.txt", "0 180\n0.1 1 2 1\n")
    expect_error(lambda: read_events(path), line=1, value="0 180", name="events.txt")


@pytest.mark.parametrize(
    "line3, value, message",
    [
        ("0.00006 1 2", "0.00006 1 2", "expected 4 fields"),
        ("0.00006 1 2 1 5", "0.00006 1 2 1 5", "expected 4 fields"),
        ("0.00006 x 2 1", "x", "x is not an integer"),
        ("abc 1 2 1", "abc", "t is not a number"),
        ("nan 1 2 1", "nan", "finite"),
        ("inf 1 2 1", "inf", "finite"),
        ("0.00006 1 2 2", "2", "polarity must be 0/1 or -1/+1"),
        ("0.00006 1 2 -2", "-2", "polarity"),
        ("0.00006 1 2 300", "300", "polarity"),
        ("0.00006 240 2 1", "240", "pixel x"),
        ("0.00006 -1 2 1", "-1", "pixel x"),
        ("0.00006 70000 2 1", "70000", "pixel x"),
        ("0.00006 1 180 1", "180", "pixel y"),
        ("0.000001 1 2 1", "0.000001", "time goes backwards"),
    ],
)
def test_bad_event_lines(tmp_path, line3, value, message):
    # a comment and a blank line before: the reported line must count them
    content = "# comment\n0.00001 1 2 1\n\n" + line3 + "\n0.0001 1 2 1\n"
    path = write(tmp_path / "events.txt", content)
    expect_error(lambda: read_events(path), line=4, value=value, name="events.txt", message=message)


def test_bad_line_in_a_clean_file_far_down(tmp_path):
    rows = [f"{i * 1e-5:.9f} {i % 240} {i % 180} {i % 2}\n" for i in range(5000)]
    rows[4321] = f"{4321e-5:.9f} 12 7 5\n"
    path = write(tmp_path / "events.txt", "".join(rows))
    expect_error(lambda: read_events(path, block_size=4096), line=4322, value="5", name="events.txt")


def test_backwards_across_blocks(tmp_path):
    rows = [f"{i * 1e-5:.9f} 1 2 1\n" for i in range(3000)]
    rows[2000] = "0.000000001 1 2 1\n"
    path = write(tmp_path / "events.txt", "".join(rows))
    for block_size in (1 << 20, 1024):
        expect_error(lambda: read_events(path, block_size=block_size), line=2001, value="0.000000001",
                     name="events.txt", message="backwards")


def test_truncated_last_line(tmp_path):
    path = write(tmp_path / "events.txt", EVENTS + "0.5 12")
    expect_error(lambda: read_events(path), line=5, value="0.5 12", name="events.txt", message="expected 4 fields")
    # ending mid-number without a newline is fine when all four fields are there
    ev, _ = read_events(write(tmp_path / "events.txt", EVENTS + "0.5 12 3 1"))
    assert len(ev) == 5 and ev.p[-1] == 1


def test_empty_events(tmp_path):
    for content in ("", "\n\n", "# nothing\n", "240 180\n"):
        with pytest.raises(InputError, match="no events") as err:
            read_events(write(tmp_path / "events.txt", content))
        assert "events.txt" in str(err.value)


def test_missing_events_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_events(tmp_path / "nope.txt")


def test_sort_is_stable(tmp_path):
    path = write(tmp_path / "events.txt", "0.3 1 1 1\n0.1 2 2 1\n0.2 3 3 0\n0.1 4 4 0\n0.3 5 5 1\n")
    with pytest.raises(InputError, match="backwards"):
        read_events(path)
    ev, _ = read_events(path, sort=True)
    assert ev.t.tolist() == [0.1, 0.1, 0.2, 0.3, 0.3]
    assert ev.x.tolist() == [2, 4, 3, 1, 5]  # ties keep the file order
    assert ev.p.tolist() == [1, -1, -1, 1, 1]


def test_sort_across_blocks(tmp_path):
    rng = np.random.default_rng(3)
    t = rng.uniform(0, 1, 2000)
    content = "".join(f"{v:.9f} {i % 240} 0 1\n" for i, v in enumerate(t))
    ev, _ = read_events(write(tmp_path / "events.txt", content), sort=True, block_size=512)
    order = np.argsort(np.round(t, 9), kind="stable")
    np.testing.assert_array_equal(ev.x, (np.arange(2000) % 240)[order])
    assert np.all(np.diff(ev.t) >= 0)


def test_many_blocks_match_one_block(tmp_path):
    rng = np.random.default_rng(0)
    n = 20_000
    t = np.cumsum(rng.exponential(1e-5, n))
    rows = [f"{a:.9f} {b} {c} {d}\n" for a, b, c, d in
            zip(t, rng.integers(0, 240, n), rng.integers(0, 180, n), rng.integers(0, 2, n))]
    rows.insert(0, "# comment\n")
    rows.insert(7777, "\n")
    path = write(tmp_path / "events.txt", "".join(rows))
    a, _ = read_events(path, block_size=1000)
    b, _ = read_events(path)
    for name in "txyp":
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert len(a) == n


def test_read_events_progress_bar(tmp_path, capsys):
    read_events(write(tmp_path / "events.txt", EVENTS), progress=True)
    assert capsys.readouterr().out == ""


# -------------------------------------------------------------------------------- ground truth
def test_read_groundtruth_canonicalises(tmp_path):
    poses = read_groundtruth(write(tmp_path / "groundtruth.txt", GROUNDTRUTH))
    assert poses.t.tolist() == [0.0, 0.005, 0.01]
    np.testing.assert_allclose(poses.position[:, 0], [1.0, 1.1, 1.2])
    # the second sample was written as -q: same rotation, canonical qw >= 0
    np.testing.assert_allclose(poses.quaternion[1], [0, 0, 0, 1])
    assert np.all(poses.quaternion[:, 3] >= 0)


def test_groundtruth_slightly_off_norm_is_normalised(tmp_path):
    scale = 1 + QUATERNION_NORM_TOLERANCE / 2
    path = write(tmp_path / "groundtruth.txt", f"0.0 0 0 0 0 0 0 {scale}\n0.1 0 0 0 0 0 {-0.6 * scale} {-0.8 * scale}\n")
    poses = read_groundtruth(path)
    np.testing.assert_allclose(np.linalg.norm(poses.quaternion, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(poses.quaternion[1], [0, 0, 0.6, 0.8])


def test_groundtruth_far_off_norm_is_rejected(tmp_path):
    path = write(tmp_path / "groundtruth.txt", "# t px py pz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 0.95\n")
    err = expect_error(lambda: read_groundtruth(path), line=3, value="0 0 0 0.95", name="groundtruth.txt")
    assert "norm 0.95" in str(err)


@pytest.mark.parametrize(
    "bad, value, message",
    [
        ("0.005 1 2 3 0 0 0", "0.005 1 2 3 0 0 0", "expected 8 fields"),
        ("0.000 1 2 3 0 0 0 1", "0.000", "strictly increasing"),
        ("0.005 1 nan 3 0 0 0 1", "nan", "finite"),
        ("0.005 1 2 3 0 0 zero 1", "zero", "not a number"),
    ],
)
def test_bad_groundtruth_lines(tmp_path, bad, value, message):
    path = write(tmp_path / "groundtruth.txt", "0.000 1 2 3 0 0 0 1\r\n" + bad + "\r\n")
    expect_error(lambda: read_groundtruth(path), line=2, value=value, name="groundtruth.txt", message=message)


def test_empty_groundtruth(tmp_path):
    with pytest.raises(InputError, match="no poses"):
        read_groundtruth(write(tmp_path / "groundtruth.txt", "# nothing\n"))


def test_groundtruth_gaps():
    t = np.concatenate([np.arange(0, 1, 0.005), np.arange(1.5, 2, 0.005)])
    gaps = groundtruth_gaps(t)
    assert len(gaps) == 1
    assert gaps[0].start_s == pytest.approx(0.995) and gaps[0].end_s == pytest.approx(1.5)
    assert gaps[0].duration_s == pytest.approx(0.505)
    assert max_gap_s(t) == pytest.approx(0.505)
    assert groundtruth_gaps(np.arange(0, 1, 0.005)) == []
    assert max_gap_s(np.array([1.0])) == 0.0 and groundtruth_gaps(np.array([1.0])) == []
    poses = PoseArray.from_array(t, np.tile([0, 0, 0, 0, 0, 0, 1.0], (len(t), 1)))
    assert groundtruth_gaps(poses) == gaps and max_gap_s(poses) == max_gap_s(t)


# -------------------------------------------------------------------------------- calibration
def test_read_calibration_pads_distortion(tmp_path):
    calib = read_calibration(write(tmp_path / "calib.txt", "# fx fy cx cy k1 k2\r\n199.092 198.829 132.192 110.712 -0.368 0.150 \r\n"))
    assert (calib.fx, calib.fy, calib.cx, calib.cy) == (199.092, 198.829, 132.192, 110.712)
    assert calib.distortion == (-0.368, 0.150, 0.0, 0.0, 0.0)
    full = read_calibration(write(tmp_path / "calib.txt", "1 2 3 4 5 6 7 8 9\n"))
    assert full.distortion == (5.0, 6.0, 7.0, 8.0, 9.0)


@pytest.mark.parametrize("content, line, value", [("1 2 3\n", 1, "1 2 3"), ("\n1 2 3 x\n", 2, "1 2 3 x"),
                                                  ("1 2 3 4\n5 6 7 8\n", 2, "5 6 7 8")])
def test_bad_calibration(tmp_path, content, line, value):
    path = write(tmp_path / "calib.txt", content)
    expect_error(lambda: read_calibration(path), line=line, value=value, name="calib.txt")


# ---------------------------------------------------------------------------------- sequences
def test_read_sequence_folder(tmp_path):
    folder = make_folder(tmp_path / "shapes_6dof")
    seq = read_sequence(folder, use_cache=False)
    assert seq.name == "shapes_6dof" and len(seq.events) == 4 and len(seq.poses) == 3
    assert (seq.width, seq.height) == (240, 180)
    assert seq.calibration.distortion == (-0.3, 0.1, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("inner", ["", "shapes_6dof/"])
def test_read_sequence_zip_both_layouts(tmp_path, inner):
    folder = make_folder(tmp_path / "src")
    archive = tmp_path / "shapes_6dof.zip"
    with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in ("events.txt", "groundtruth.txt", "calib.txt", "images.txt"):
            zf.write(folder / name, inner + name)
    seq = read_sequence(archive, use_cache=False)
    ref = read_sequence(folder, use_cache=False)
    assert seq.name == "shapes_6dof"
    np.testing.assert_array_equal(seq.events.t, ref.events.t)
    np.testing.assert_array_equal(seq.poses.quaternion, ref.poses.quaternion)
    assert seq.calibration == ref.calibration


def test_zip_errors_name_the_member(tmp_path):
    archive = tmp_path / "seq.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("seq/events.txt", EVENTS + "0.1 1 2 7\n")
        zf.writestr("seq/groundtruth.txt", GROUNDTRUTH)
    err = expect_error(lambda: read_sequence(archive, use_cache=False), line=5, value="7", name="seq.zip")
    assert "events.txt" in str(err)


def test_zip_without_events(tmp_path):
    archive = tmp_path / "seq.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("a/b/events.txt", EVENTS)
    with pytest.raises(InputError, match="missing events.txt"):
        read_sequence(archive, use_cache=False)


def test_missing_files(tmp_path):
    folder = make_folder(tmp_path / "seq", groundtruth=None, calib=None)
    with pytest.raises(InputError, match="missing groundtruth.txt") as err:
        read_sequence(folder, use_cache=False)
    assert "seq" in str(err.value)
    seq = read_sequence(folder, use_cache=False, require_groundtruth=False)
    assert seq.poses is None and seq.calibration is None and len(seq.events) == 4
    (folder / "events.txt").unlink()
    with pytest.raises(InputError, match="missing events.txt"):
        read_sequence(folder, use_cache=False, require_groundtruth=False)
    with pytest.raises(InputError, match="no such sequence"):
        read_sequence(tmp_path / "absent", use_cache=False)
    with pytest.raises(InputError, match="folder or a .zip"):
        read_sequence(write(tmp_path / "x.txt", "hi"), use_cache=False)


def random_sequence(n=5000, seed=0, width=240, height=180):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.exponential(2e-5, n)) + 1234.5
    events = EventArray.from_columns(t, rng.integers(0, width, n), rng.integers(0, height, n), rng.choice([-1, 1], n))
    tp = np.arange(1234.5, t[-1], 0.005)
    q = rng.normal(size=(len(tp), 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[:, 3] = np.abs(q[:, 3])
    poses = PoseArray.from_array(tp, np.column_stack([rng.normal(size=(len(tp), 3)), q]))
    calib = Calibration(199.1, 198.8, 132.2, 110.7, (-0.368, 0.15, 0.0, 0.0, 0.0))
    return Sequence("sim", events, poses, calib, width, height)


@pytest.mark.parametrize("write_header", [False, True])
def test_write_read_round_trip(tmp_path, write_header):
    seq = random_sequence(width=346 if write_header else 240, height=260 if write_header else 180)
    folder = write_sequence(tmp_path / "out", seq, write_header=write_header)
    back = read_sequence(folder, use_cache=False)
    assert (back.width, back.height) == (seq.width, seq.height)
    assert np.max(np.abs(back.events.t - seq.events.t)) < 1e-6
    for name in "xyp":
        np.testing.assert_array_equal(getattr(back.events, name), getattr(seq.events, name))
    np.testing.assert_array_equal(back.poses.t, np.round(seq.poses.t, 9))
    np.testing.assert_array_equal(back.poses.position, seq.poses.position)
    np.testing.assert_allclose(back.poses.quaternion, seq.poses.quaternion, atol=1e-15)
    assert back.calibration == seq.calibration
    assert sorted(p.name for p in folder.iterdir()) == ["calib.txt", "events.txt", "groundtruth.txt"]


def test_write_sequence_without_poses_or_calibration(tmp_path):
    seq = random_sequence(100)
    seq = Sequence("ev", seq.events)
    folder = write_sequence(tmp_path / "ev", seq)
    assert sorted(p.name for p in folder.iterdir()) == ["events.txt"]
    back = read_sequence(folder, use_cache=False, require_groundtruth=False)
    assert len(back.events) == 100


def test_write_sequence_chunks(tmp_path, monkeypatch):
    monkeypatch.setattr(ecd, "WRITE_CHUNK_EVENTS", 333)
    seq = random_sequence(1000)
    write_sequence(tmp_path / "o", seq)
    ev, _ = read_events(tmp_path / "o" / "events.txt")
    assert len(ev) == 1000 and np.max(np.abs(ev.t - seq.events.t)) < 1e-6


def test_quirky_file_over_many_blocks(tmp_path):
    rows = [f"{i * 1e-5:.9f} {i % 240} {i % 180} {i % 2} \r\n" for i in range(3000)]
    path = write(tmp_path / "events.txt", "".join(rows))
    ev, _ = read_events(path, block_size=256)
    assert len(ev) == 3000 and ev.x[-1] == 2999 % 240
    rows[2500] = "0.1 1 2 9 \r\n"
    path = write(tmp_path / "events.txt", "".join(rows))
    expect_error(lambda: read_events(path, block_size=256), line=2501, value="9", name="events.txt")


def test_output_columns_grow_and_trim_keep_the_data():
    import numpy as np

    from eventpose.io.columns import EventColumns

    cols = EventColumns(10)
    cols.t[:10] = np.arange(10)
    cols.p[:10] = 1
    cols.n = 10
    cols.reserve(5000)  # beyond the capacity: a new, larger mapping with the first rows copied
    assert len(cols.t) >= 5010
    cols.t[10:5010] = np.arange(10, 5010)
    cols.n = 5010
    events = cols.trim()
    np.testing.assert_array_equal(events.t, np.arange(5010))
    assert len(events) == 5010 and events.t.flags.writeable
