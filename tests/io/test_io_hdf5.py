"""HDF5 event files: each layout written here with h5py itself, read back exactly."""

import json
import logging
import os
import sys

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from conftest import expect_input_error as expect  # noqa: E402
from conftest import make_sequence  # noqa: E402

from eventpose.cli import main  # noqa: E402
from eventpose.io import (  # noqa: E402  # noqa: E402
    cache,
    hdf5,
    iter_events,
    read_events,
    read_hdf5_events,
    read_sequence,
    write_hdf5_events,
    write_sequence,
)
from eventpose.types import Calibration, EventArray, PoseArray, Sequence  # noqa: E402

OFFSET_US = 49_599_300_523  # a DSEC-like t_offset (µs)


@pytest.fixture(autouse=True)
def no_env(monkeypatch, tmp_path):
    monkeypatch.delenv(cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


class Recording:
    """Events as integer ticks; ``seconds(per_second, offset)`` is what a reader must return: the
    decimal text of each time parsed by Python, i.e. the float64 nearest to it."""

    def __init__(self, n=3000, *, seed=0, width=240, height=180, step=1):
        rng = np.random.default_rng(seed)
        self.ticks = np.sort(rng.integers(0, 2_000_000, n)) * step
        self.ticks[:3] = [0, 1 * step, 11 * step]
        self.x = rng.integers(0, width, n).astype(np.uint16)
        self.y = rng.integers(0, height, n).astype(np.uint16)
        self.p01 = rng.integers(0, 2, n).astype(np.uint8)
        self.width, self.height = width, height

    def seconds(self, per_second, offset=0):
        digits = len(str(per_second)) - 1
        total = self.ticks.astype(object) + offset
        return np.array([float(f"{v // per_second}.{v % per_second:0{digits}d}") for v in total])


def assert_events(events, t, x, y, p):
    np.testing.assert_array_equal(events.t, t)
    np.testing.assert_array_equal(events.x, x)
    np.testing.assert_array_equal(events.y, y)
    np.testing.assert_array_equal(events.p, np.where(np.asarray(p) > 0, 1, -1))
    assert (events.t.dtype, events.x.dtype, events.y.dtype, events.p.dtype) == (np.float64, np.uint16, np.uint16, np.int8)


def write_dsec(path, rec, *, t_dtype=np.int64, attrs=None):
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g.create_dataset("t", data=rec.ticks.astype(t_dtype), chunks=(500,), compression="gzip")
        g.create_dataset("x", data=rec.x)
        g.create_dataset("y", data=rec.y)
        g.create_dataset("p", data=rec.p01)
        f.create_dataset("t_offset", data=np.int64(OFFSET_US))
        f.create_dataset("ms_to_idx", data=np.searchsorted(rec.ticks, np.arange(0, 2001) * 1000).astype(np.uint64))
        for k, v in (attrs or {}).items():
            f.attrs[k] = v
    return path


# ------------------------------------------------------------------------------------ layouts
@pytest.mark.parametrize("t_dtype", [np.int64, np.uint32])
def test_dsec_layout(tmp_path, t_dtype):
    rec = Recording()
    path = write_dsec(tmp_path / "events.h5", rec, t_dtype=t_dtype)
    events, size = read_hdf5_events(path, sensor_size=(640, 480))
    assert size == (640, 480)
    expected = rec.seconds(1_000_000, OFFSET_US)
    assert expected[1] == 49599.300524 and events.t[1] == 49599.300524  # µs + offset, exact
    assert_events(events, expected, rec.x, rec.y, rec.p01)
    assert read_events(path, sensor_size=(640, 480))[0].t[2] == 49599.300534  # read_events dispatches


def test_sensor_size_attributes_win(tmp_path, caplog):
    rec = Recording(width=346, height=260)
    path = write_dsec(tmp_path / "a.h5", rec, attrs={"width": 346, "height": 260})
    with caplog.at_level(logging.WARNING):
        assert read_hdf5_events(path, sensor_size=(640, 480))[1] == (346, 260)
    assert "346 x 260 wins over the 640 x 480" in caplog.text
    # event_utils: events/xs, ys, ts (float s), ps (bool), sensor_resolution = (height, width)
    with h5py.File(tmp_path / "b.h5", "w") as f:
        f.attrs["sensor_resolution"] = np.array([260, 346])
        f.create_dataset("events/xs", data=rec.x.astype(np.int16))
        f.create_dataset("events/ys", data=rec.y.astype(np.int16))
        f.create_dataset("events/ts", data=rec.seconds(1_000_000))
        f.create_dataset("events/ps", data=rec.p01.astype(bool))
    events, size = read_hdf5_events(tmp_path / "b.h5")
    assert size == (346, 260)
    assert_events(events, rec.seconds(1_000_000), rec.x, rec.y, rec.p01)


@pytest.mark.parametrize("attrs, parts", [
    ({"width": 346}, ["root attributes: width without height", "(346)"]),  # was read as 240 x 180
    ({"height": 260}, ["root attributes: height without width", "(260)"]),
    ({"width": 346.7, "height": 260}, ["root attributes width, height", "(346.7, 260)"]),  # was cut to 346
    ({"width": np.inf, "height": 260}, ["root attributes width, height", "(inf, 260)"]),  # was a traceback
    ({"width": True, "height": 260}, ["root attributes width, height", "(True, 260)"]),  # was 1 pixel wide
    ({"width": "wide", "height": 260}, ["root attributes width, height", "('wide', 260)"]),
    ({"width": h5py.Empty("i4"), "height": 260}, ["root attributes: width is empty"]),
    ({"sensor_resolution": np.array([260, 346, 2])}, ["sensor_resolution must be two values", "([260, 346, 2])"]),
    ({"sensor_resolution": np.array([260.5, 346.0])}, ["sensor_resolution (height, width)", "(346.0, 260.5)"]),
])
def test_a_sensor_size_attribute_that_is_no_size_is_an_error(tmp_path, attrs, parts):
    """Never passed over, never rounded: the file, the attribute and the value."""
    path = write_dsec(tmp_path / "a.h5", Recording(n=1000, width=200, height=150), attrs=attrs)
    for read in (lambda: read_hdf5_events(path, sensor_size=(640, 480)), lambda: list(iter_events(path)),
                 lambda: read_sequence(path, require_groundtruth=False)):
        expect(read, str(path), *parts)
    assert write_dsec(tmp_path / "b.h5", Recording(n=1000), attrs={"width": 346.0, "height": np.uint16(260)})
    assert read_hdf5_events(tmp_path / "b.h5")[1] == (346, 260)  # whole numbers of any type are sizes


@pytest.mark.parametrize("location", ["/", "events", "CD/events"])
@pytest.mark.parametrize("encoding", ["float_s", "int_us", "int_ns_units", "int_ms_time_unit", "float_us_units"])
def test_flat_columns_and_time_units(tmp_path, location, encoding):
    rec = Recording(n=800, seed=1)
    per_second = {"float_s": 1_000_000, "int_us": 1_000_000, "int_ns_units": 1_000_000_000,
                  "int_ms_time_unit": 1_000, "float_us_units": 1_000_000}[encoding]
    expected = rec.seconds(per_second)
    with h5py.File(tmp_path / "e.h5", "w") as f:
        g = f.require_group(location)
        if encoding == "float_s":
            t = g.create_dataset("t", data=expected)
        elif encoding == "float_us_units":
            t = g.create_dataset("t", data=rec.ticks.astype(np.float64))
            t.attrs["units"] = "us"
        else:
            t = g.create_dataset("t", data=rec.ticks.astype(np.int64))
            if encoding == "int_ns_units":
                t.attrs["units"] = b"ns"
            elif encoding == "int_ms_time_unit":
                g.attrs["time_unit"] = "ms"
        g.create_dataset("x", data=rec.x.astype(np.int32))
        g.create_dataset("y", data=rec.y.astype(np.uint16))
        g.create_dataset("p", data=np.where(rec.p01 > 0, 1, -1).astype(np.int8))
    events, size = read_hdf5_events(tmp_path / "e.h5")
    assert size == (240, 180)
    assert_events(events, expected, rec.x, rec.y, rec.p01)


def test_prophesee_compound_layout(tmp_path):
    rec = Recording(n=1000, seed=2, width=1280, height=720)
    records = np.zeros(1000, dtype=[("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
    records["x"], records["y"], records["p"], records["t"] = rec.x, rec.y, rec.p01, rec.ticks
    with h5py.File(tmp_path / "cd.hdf5", "w") as f:
        f.create_dataset("CD/events", data=records, chunks=(256,))
        f["CD"].attrs["width"], f["CD"].attrs["height"] = 1280, 720
    events, size = read_hdf5_events(tmp_path / "cd.hdf5")
    assert size == (1280, 720)
    assert_events(events, rec.seconds(1_000_000), rec.x, rec.y, rec.p01)


def test_table_layout_like_events_txt(tmp_path):
    rec = Recording(n=500, seed=3)
    table = np.column_stack([rec.seconds(1_000_000), rec.x, rec.y, np.where(rec.p01 > 0, 1.0, -1.0)])
    with h5py.File(tmp_path / "table.h5", "w") as f:
        f.create_dataset("events", data=table).attrs["columns"] = "t x y p"
    events, _ = read_hdf5_events(tmp_path / "table.h5")
    assert_events(events, table[:, 0], rec.x, rec.y, rec.p01)


# ---------------------------------------------------------------------------- sequences
def ns_sequence(seed=0, *, with_calibration=True) -> Sequence:
    """make_sequence's events with times on the nanosecond grid (as events.txt's 9 decimals give)."""
    seq = make_sequence(seed=seed)
    ev = seq.events
    events = EventArray.from_columns(np.round(ev.t, 9), ev.x, ev.y, ev.p)
    calibration = Calibration(200.0, 201.0, 12.0, 9.0, (-0.3, 0.1, 0.0, 0.0, 0.0)) if with_calibration else None
    return Sequence(seq.name, events, seq.poses, calibration, seq.width, seq.height)


def write_ns_h5(path, events: EventArray, size, *, poses=None):
    """The events as int64 ns columns with a units attribute, written with h5py (not our writer)."""
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g.create_dataset("t", data=np.rint(events.t * 1e9).astype(np.int64)).attrs["units"] = "ns"
        g.create_dataset("x", data=events.x)
        g.create_dataset("y", data=events.y)
        g.create_dataset("p", data=(events.p > 0).astype(np.uint8))
        f.attrs["width"], f.attrs["height"] = size
        if poses is not None:
            f.create_dataset("poses", data=np.column_stack([poses.t, poses.position, poses.quaternion]))
    return path


def test_same_as_the_ecd_folder(tmp_path):
    seq = ns_sequence()
    folder = read_sequence(write_sequence(tmp_path / "tiny", seq, write_header=True), use_cache=False)
    path = write_ns_h5(tmp_path / "tiny.h5", seq.events, (seq.width, seq.height), poses=seq.poses)
    from_h5 = read_sequence(path, use_cache=False)
    assert from_h5.name == "tiny" and from_h5.shape == folder.shape == (18, 24) and from_h5.path == path
    for name in "txyp":
        np.testing.assert_array_equal(getattr(from_h5.events, name), getattr(folder.events, name))
    np.testing.assert_array_equal(from_h5.poses.t, folder.poses.t)
    np.testing.assert_array_equal(from_h5.poses.position, folder.poses.position)
    np.testing.assert_allclose(from_h5.poses.quaternion, folder.poses.quaternion, rtol=0, atol=1e-15)
    assert from_h5.calibration is None
    # without poses it is an events-only sequence
    bare = write_ns_h5(tmp_path / "bare.h5", seq.events, (seq.width, seq.height))
    expect(lambda: read_sequence(bare), "bare.h5: no ground truth: no dataset poses", "--groundtruth FILE")
    assert read_sequence(bare, require_groundtruth=False).poses is None


def test_sequence_folder_with_events_h5(tmp_path, capsys, monkeypatch):
    seq = ns_sequence()
    txt_folder = write_sequence(tmp_path / "txt" / "tiny", seq)
    folder = write_sequence(tmp_path / "h5" / "tiny", seq)
    os.remove(folder / "events.txt")
    write_ns_h5(folder / "events.h5", seq.events, (seq.width, seq.height))
    want = read_sequence(txt_folder, use_cache=False)
    got = read_sequence(folder)
    for name in "txyp":
        np.testing.assert_array_equal(getattr(got.events, name), getattr(want.events, name))
    np.testing.assert_array_equal(got.poses.as_array(), want.poses.as_array())
    assert got.calibration == want.calibration and got.name == "tiny" and got.shape == (18, 24)
    # the second read comes from the cache, memory-mapped; touching the file invalidates it
    calls = []
    real = hdf5.read_hdf5_events
    monkeypatch.setattr(hdf5, "read_hdf5_events", lambda *a, **kw: calls.append(a) or real(*a, **kw))
    again = read_sequence(folder)
    assert calls == [] and isinstance(again.events.t, np.memmap)
    np.testing.assert_array_equal(again.events.t, want.events.t)
    st = os.stat(folder / "events.h5")
    os.utime(folder / "events.h5", ns=(st.st_atime_ns, st.st_mtime_ns + 1000))
    read_sequence(folder)
    read_sequence(folder, use_cache=False)
    assert len(calls) == 2
    # inspect and train through the CLI
    assert main(["inspect", str(folder), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["num_events"], info["num_poses"], info["width"], info["height"]) == (2000, 41, 24, 18)
    assert info["t_start"] == float(want.events.t[0]) and info["num_windows"] == 40
    tiny = ["model.options.input_size=[18, 24]", "model.options.channels=[8, 8, 16]", "model.options.feature_dim=64",
            "model.options.num_rows=8", "model.options.hidden_size=16", "model.options.fc_dim=32",
            "optim.batch_size=8"]
    assert main(["train", "--data", str(folder), "--out", str(tmp_path / "run"), "--epochs", "1", "--no-progress",
                 *tiny]) == 0
    assert (tmp_path / "run" / "checkpoints" / "best.pt").is_file()
    # an events.txt beside it wins (it is the original)
    write_sequence(folder, Sequence("tiny", seq.events.slice(0, 100), seq.poses, None, 24, 18))
    assert len(read_sequence(folder, use_cache=False).events) == 100


def test_missing_events_in_a_folder(tmp_path):
    (tmp_path / "seq").mkdir()
    expect(lambda: read_sequence(tmp_path / "seq"), "missing events.txt (or events.h5 or events.hdf5)")


# ------------------------------------------------------------------------- writer and convert
def test_write_chooses_an_exact_time_unit(tmp_path):
    rec = Recording(n=2000)
    for per_second, unit in ((1_000_000, "us"), (1_000_000_000, "ns")):
        t = rec.seconds(per_second, 5 * per_second)  # from 5 s on
        events = EventArray.from_columns(t, rec.x, rec.y, rec.p01)
        path = write_hdf5_events(tmp_path / f"{unit}.h5", events, (240, 180), time_unit="exact")
        with h5py.File(path) as f:
            assert f["events/t"].attrs["units"] == unit and f["events/t"].dtype == np.int64
            assert f["t_offset"][()] == 5 * per_second and f["events/t"][0] == 0
            assert (f.attrs["width"], f.attrs["height"]) == (240, 180) and f["events/p"].dtype == np.uint8
            ticks = f["events/t"][:]
            ms = np.arange(len(f["ms_to_idx"])) * (per_second // 1000)
            np.testing.assert_array_equal(f["ms_to_idx"][:], np.searchsorted(ticks, ms))
        assert_events(read_hdf5_events(path)[0], t, rec.x, rec.y, rec.p01)
    # times off the nanosecond grid: float64 seconds, still exact
    odd = EventArray.from_columns(np.sort(np.random.default_rng(0).uniform(0, 1, 100)), np.zeros(100), np.zeros(100),
                                  np.ones(100))
    path = write_hdf5_events(tmp_path / "s.h5", odd, (240, 180), compression="none", time_unit="exact")
    with h5py.File(path) as f:
        assert f["events/t"].attrs["units"] == "s" and "ms_to_idx" not in f
    np.testing.assert_array_equal(read_hdf5_events(path)[0].t, odd.t)
    with pytest.raises(ValueError, match="do not fit the 10 x 10 sensor"):
        write_hdf5_events(tmp_path / "x.h5", EventArray.from_columns([0.0], [10], [0], [1]), (10, 10))


def test_the_default_is_dses_whole_microseconds(tmp_path, capsys):
    """DSEC's readers assume microseconds and ignore the units attribute: by default times finer
    than a microsecond are rounded to the nearest, and a recording's whole microseconds are kept."""
    rec = Recording(n=2000)
    t = rec.seconds(1_000_000_000, 5 * 1_000_000_000)  # whole nanoseconds from 5 s on
    events = EventArray.from_columns(t, rec.x, rec.y, rec.p01)
    path = write_hdf5_events(tmp_path / "dsec.h5", events, (240, 180))
    with h5py.File(path) as f:
        assert f["events/t"].attrs["units"] == "us" and f["t_offset"][()] == 5_000_000
        np.testing.assert_array_equal(f["events/t"][:] + f["t_offset"][()], np.rint(t * 1e6).astype(np.int64))
    np.testing.assert_allclose(read_hdf5_events(path)[0].t, t, atol=0.5e-6, rtol=0)
    whole = EventArray.from_columns(rec.seconds(1_000_000, 0), rec.x, rec.y, rec.p01)
    np.testing.assert_array_equal(read_hdf5_events(write_hdf5_events(tmp_path / "us.h5", whole, (240, 180)))[0].t,
                                  whole.t)
    with pytest.raises(ValueError, match="time_unit must be one of us, exact"):
        write_hdf5_events(tmp_path / "x.h5", whole, (240, 180), time_unit="fortnights")
    folder = write_sequence(tmp_path / "tiny", ns_sequence(), write_header=True)
    assert main(["convert", str(folder / "events.txt"), "--out", str(tmp_path / "c.h5")]) == 0
    assert "t in us" in capsys.readouterr().out
    assert main(["convert", str(folder), "--out", str(tmp_path / "txt"), "--time-unit", "exact"]) == 2
    assert "--time-unit applies to HDF5 output" in capsys.readouterr().err


def test_convert_round_trip(tmp_path, capsys):
    seq = ns_sequence()
    folder = write_sequence(tmp_path / "tiny", seq, write_header=True)
    txt_events, size = read_events(folder / "events.txt")
    for compression in ("lzf", "gzip", "none"):
        out = tmp_path / f"{compression}.h5"
        assert main(["convert", str(folder / "events.txt"), "--out", str(out), "--compression", compression,
                     "--time-unit", "exact"]) == 0
        assert f"wrote 2000 events (24 x 18, t in ns) to {out}" in capsys.readouterr().out
        events, got_size = read_events(out)
        assert got_size == size == (24, 18)
        for name in "txyp":
            np.testing.assert_array_equal(getattr(events, name), getattr(txt_events, name))
    # a whole sequence: its ground truth and calibration come along
    assert main(["convert", str(folder), "--out", str(tmp_path / "seq.h5"), "--time-unit", "exact"]) == 0
    assert "41 poses" in capsys.readouterr().out
    back = read_sequence(tmp_path / "seq.h5")
    want = read_sequence(folder, use_cache=False)
    np.testing.assert_array_equal(back.events.t, want.events.t)
    np.testing.assert_array_equal(back.poses.as_array(), want.poses.as_array())
    np.testing.assert_array_equal(back.poses.t, want.poses.t)
    assert back.calibration == want.calibration and back.shape == want.shape
    # an error is one line and exit 2; the output is not left half-written
    bad = tmp_path / "bad.txt"
    bad.write_text("0.1 1 2 1\n0.05 1 2 0\n")
    assert main(["convert", str(bad), "--out", str(tmp_path / "bad.h5")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"eventpose: error: {bad}:2: time goes backwards") and err.count("\n") == 1
    assert not (tmp_path / "bad.h5").exists() and not list(tmp_path.glob(".bad.h5*"))


def test_iter_events_chunks_equal_read_events(tmp_path, monkeypatch):
    from eventpose.io.sources import iter_event_chunks

    rec = Recording(n=2500)
    path = write_dsec(tmp_path / "events.h5", rec, attrs={"width": 240, "height": 180})
    whole, _ = read_events(path)
    chunks = list(iter_events(path, block_size=26 * 700))
    assert [len(c) for c, _ in chunks] == [700, 700, 700, 400] and {s for _, s in chunks} == {(240, 180)}
    for name in "txyp":
        np.testing.assert_array_equal(np.concatenate([getattr(c, name) for c, _ in chunks]), getattr(whole, name))
    # read_events in chunks as small as the iterator's gives the same
    monkeypatch.setattr(hdf5, "READ_CHUNK_EVENTS", 333)
    np.testing.assert_array_equal(read_events(path)[0].t, whole.t)
    # a folder whose events are an events.h5, and the relocalizer's source
    folder = tmp_path / "seq"
    folder.mkdir()
    write_dsec(folder / "events.h5", rec)
    streamed = list(iter_event_chunks(folder, sensor_size=(240, 180), chunk_events=1000))
    np.testing.assert_array_equal(np.concatenate([c.t for c, _ in streamed]), whole.t)
    np.testing.assert_array_equal(np.concatenate([c.x for c, _ in iter_event_chunks(path)]), rec.x)


# ------------------------------------------------------------------------------------- errors
def test_bad_polarity(tmp_path):
    rec = Recording(n=1000)
    rec.p01[777] = 2
    path = write_dsec(tmp_path / "p.h5", rec)
    text = expect(lambda: read_hdf5_events(path))
    assert text == f"{path}: events/p[777]: polarity must be 0/1 or -1/+1 (2)"
    records = np.zeros(10, dtype=[("t", "<f8"), ("x", "<u2"), ("y", "<u2"), ("p", "<f4")])
    records["t"] = np.arange(10) / 10
    records["p"][4] = 0.5
    with h5py.File(tmp_path / "c.h5", "w") as f:
        f.create_dataset("events", data=records)
    expect(lambda: read_hdf5_events(tmp_path / "c.h5"), "events[4].p: polarity must be 0/1 or -1/+1 (0.5)")


def test_time_going_backwards(tmp_path, monkeypatch):
    rec = Recording(n=1000)
    rec.ticks[600] = rec.ticks[599] - 1
    path = write_dsec(tmp_path / "t.h5", rec, attrs={"width": 240, "height": 180})
    prev, now = (OFFSET_US + int(rec.ticks[i]) for i in (599, 600))
    for chunk in (1 << 22, 600):  # within a chunk, and across two
        monkeypatch.setattr(hdf5, "READ_CHUNK_EVENTS", chunk)
        expect(lambda: read_hdf5_events(path), "events/t[600]: time goes backwards from the previous event's "
               f"{prev / 1e6!r} s", "sort=True", f"({now / 1e6!r} s)")
    events, _ = read_hdf5_events(path, sort=True)
    order = np.argsort(rec.ticks, kind="stable")
    np.testing.assert_array_equal(events.x, rec.x[order])
    assert np.all(np.diff(events.t) >= 0)
    expect(lambda: list(iter_events(path, block_size=26 * 600)), "events/t[600]: time goes backwards")


def test_pixel_outside_the_sensor(tmp_path):
    rec = Recording(n=1000)
    rec.x[123] = 240
    path = write_dsec(tmp_path / "x.h5", rec)
    text = expect(lambda: read_hdf5_events(path), "events/x[123]: pixel x (column) is outside the 240 x 180 sensor",
                  "the file records no sensor size: pass --sensor-size WIDTH HEIGHT", "(240)")
    assert read_hdf5_events(path, sensor_size=(640, 480))[1] == (640, 480)
    path = write_dsec(tmp_path / "y.h5", rec, attrs={"width": 300, "height": 100})
    text = expect(lambda: read_hdf5_events(path), "events/y[", "pixel y (row) is outside the 300 x 100 sensor")
    assert "--sensor-size" not in text
    table = np.array([[0.0, 1.0, 2.0, 1.0], [0.1, 1.5, 2.0, 0.0]])
    with h5py.File(tmp_path / "t.h5", "w") as f:
        f.create_dataset("events", data=table).attrs["columns"] = "t x y p"
    expect(lambda: read_hdf5_events(tmp_path / "t.h5"), "events[1, 1]: pixel x (column) must be a whole number (1.5)")
    # the CLI: one line, exit 2
    assert main(["inspect", str(tmp_path / "x.h5")]) == 2


def test_no_events_layout_lists_the_datasets(tmp_path):
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.create_dataset("davis/left/events", data=np.zeros((3, 5)))  # not MVSEC's (N, 4)
        f.create_dataset("events/ts", data=np.zeros(3))
        f.create_dataset("events/xs", data=np.zeros(3))
    expect(lambda: read_hdf5_events(tmp_path / "other.h5"), "no events found: expected 1-D datasets t, x, y, p",
           "the file has davis/left/events (float64, (3, 5)), events/ts (float64, (3,)), events/xs (float64, (3,))")
    with h5py.File(tmp_path / "empty.h5", "w") as f:
        for name in "txyp":
            f.create_dataset(f"events/{name}", shape=(0,), dtype=np.int64)
    expect(lambda: read_hdf5_events(tmp_path / "empty.h5"), "no events (events/t is empty)")
    with h5py.File(tmp_path / "unit.h5", "w") as f:
        for name in "txyp":
            f.create_dataset(name, data=np.zeros(3, dtype=np.int64))
        f["t"].attrs["units"] = "fortnights"
    expect(lambda: read_hdf5_events(tmp_path / "unit.h5"), "t: unknown time unit in attribute units", "(fortnights)")


def test_files_that_are_not_readable(tmp_path, monkeypatch, capsys):
    text_file = tmp_path / "events.h5"
    text_file.write_text("0.1 1 2 1\n")
    expect(lambda: read_events(text_file), f"{text_file}: not an HDF5 file")
    expect(lambda: read_sequence(tmp_path / "missing.hdf5"), "missing.hdf5: no such file")
    assert main(["inspect", str(text_file)]) == 2
    assert capsys.readouterr().err == f"eventpose: error: {text_file}: not an HDF5 file (no HDF5 signature)\n"
    # data compressed with a filter that is not installed: Prophesee's ECF (0x8ECF), made here by
    # renaming the lzf filter (32000) of a file in its pipeline message
    with h5py.File(tmp_path / "ecf.h5", "w") as f:
        for name in "txyp":
            f.create_dataset(f"CD/events/{name}", data=np.zeros(1000, dtype=np.int64), chunks=(500,),
                             compression="lzf" if name == "x" else None)
    data = bytearray((tmp_path / "ecf.h5").read_bytes())
    lzf = (32000).to_bytes(2, "little") + (8).to_bytes(2, "little")  # id, name length
    assert data.count(lzf) == 1
    at = data.find(lzf)
    data[at:at + 2] = (0x8ECF).to_bytes(2, "little")
    data[at + 4:at + 6] = b"\0\0"  # mandatory
    (tmp_path / "ecf.h5").write_bytes(bytes(data))
    monkeypatch.setenv("HDF5_PLUGIN_PATH", str(tmp_path / "no-plugins"))
    expect(lambda: read_hdf5_events(tmp_path / "ecf.h5"), "CD/events/x is compressed with HDF5 filter 36559",
           "not installed here", "hdf5_ecf", "HDF5_PLUGIN_PATH")
    # h5py not installed
    write_dsec(tmp_path / "ok.h5", Recording(n=1000))
    monkeypatch.setitem(sys.modules, "h5py", None)
    expect(lambda: read_events(tmp_path / "ok.h5"), "reading HDF5 files needs h5py (not installed): pip install 'eventpose[formats]'")


def test_bad_poses(tmp_path):
    seq = ns_sequence()
    q = seq.poses.quaternion.copy()
    q[7] *= 1.5
    path = write_ns_h5(tmp_path / "q.h5", seq.events, (24, 18), poses=PoseArray(seq.poses.t, seq.poses.position, q))
    expect(lambda: read_sequence(path), "poses[7]: quaternion norm 1.5 is off by more than 1% from 1")
    t = seq.poses.t.copy()
    t[5] = t[4]
    path = write_ns_h5(tmp_path / "t.h5", seq.events, (24, 18), poses=PoseArray(t, seq.poses.position, q / 1.0))
    with h5py.File(path, "a") as f:
        f["poses"][7, 4:] = seq.poses.quaternion[7]
    expect(lambda: read_sequence(path), "poses[5, 0]: ground-truth times must be strictly increasing")


def test_poses_past_any_clock_or_room_are_an_error_before_any_arithmetic(tmp_path):
    """The same bounds as groundtruth.txt's (one rule, :func:`eventpose.io.columns.check_poses`):
    no difference or square of them overflows afterwards."""
    seq = ns_sequence()
    position = seq.poses.position.copy()
    position[3, 2] = -1e300
    poses = PoseArray(seq.poses.t, position, seq.poses.quaternion)
    path = write_ns_h5(tmp_path / "p.h5", seq.events, (24, 18), poses=poses)
    expect(lambda: read_sequence(path), "poses[3, 3]: pz is past +-1e+09 m", "(-1e+300)")
    t = seq.poses.t.copy()
    t[-1] = 2e12  # a stamp in µs among seconds
    poses = PoseArray(t, seq.poses.position, seq.poses.quaternion)
    path = write_ns_h5(tmp_path / "t.h5", seq.events, (24, 18), poses=poses)
    expect(lambda: read_sequence(path), f"poses[{len(t) - 1}, 0]: t is past +-1e+12 s", "(2000000000000.0)")


def test_reproduce_finds_hdf5_folders_and_files(tmp_path):
    from eventpose.workflows.reproduce import find_sequence

    (tmp_path / "shapes_rotation").mkdir()
    (tmp_path / "shapes_rotation" / "events.h5").write_bytes(b"")
    (tmp_path / "boxes_6dof.h5").write_bytes(b"")
    assert find_sequence(tmp_path, "shapes_rotation") == tmp_path / "shapes_rotation"
    assert find_sequence(tmp_path, "boxes_6dof") == tmp_path / "boxes_6dof.h5"
    assert find_sequence(tmp_path, "poster_6dof") is None


@pytest.mark.parametrize("source", ["shapes_rotation.zip", "shapes_rotation.bag", "shapes_rotation.db3",
                                    "shapes_rotation.mcap", "shapes_rotation.hdf5", "shapes_rotation.aedat4",
                                    "shapes_rotation.raw", "shapes_rotation.dat", "shapes_rotation/metadata.yaml",
                                    "shapes_rotation/events.txt"])
def test_reproduce_finds_every_kind_of_source_and_names_it_by_its_stem(tmp_path, source):
    """ROS 2 bags (a folder or its storage file) and camera files too: io.sources' one suffix list."""
    from eventpose.io import source_name
    from eventpose.workflows.reproduce import find_sequence

    (tmp_path / source).parent.mkdir(exist_ok=True)
    (tmp_path / source).write_bytes(b"")
    found = find_sequence(tmp_path, "shapes_rotation")
    assert found == tmp_path / source.split("/")[0] and source_name(found) == "shapes_rotation"
    assert find_sequence(tmp_path, "boxes_6dof") is None


# ---------------------------------------------------------------------- times near int64's end
def test_integer_times_that_overflow_with_t_offset_are_an_error_not_wrapped(tmp_path):
    rec = Recording(1000)
    rec.ticks[900:] = np.iinfo(np.int64).max - 10  # + t_offset would wrap to a negative time
    path = write_dsec(tmp_path / "big.h5", rec)
    expect(lambda: read_hdf5_events(path), str(path), "[900]", "overflows int64", str(np.iinfo(np.int64).max - 10))
    expect(lambda: list(iter_events(path)), "[900]", "overflows int64")


def test_writing_times_that_span_ages_is_refused_before_allocating(tmp_path, capsys):
    events = EventArray.from_columns([0.0, 0.001, 1.5e9], [1, 2, 3], [1, 1, 1], [1, 0, 1])  # µs among seconds
    with pytest.raises(ValueError, match="are the times in seconds"):
        write_hdf5_events(tmp_path / "x.h5", events, (240, 180))
    assert not (tmp_path / "x.h5").exists()


# ----------------------------------------------------------------------------- a full disk
@pytest.mark.slow
def test_convert_past_ulimit_f_is_one_line_in_a_process(tmp_path):
    """``convert`` to HDF5 under a file-size limit: one line naming the .h5 and exit 2 (it was
    h5py's traceback and exit 135: the SIGXFSZ the CLI now ignores, then HDF5 crashing on
    objects it failed to close); an earlier file there is left as it was."""
    import resource
    import subprocess

    folder = tmp_path / "seq"
    write_sequence(folder, make_sequence(), write_header=True)
    out = tmp_path / "events.h5"
    out.write_bytes(b"an earlier file")

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (8192, resource.RLIM_INFINITY))

    p = subprocess.run([sys.executable, "-m", "eventpose", "convert", str(folder), "--out", str(out), "--force",
                        "--no-progress"], capture_output=True, text=True, timeout=120, preexec_fn=limit,
                       env={**os.environ, "OMP_NUM_THREADS": "1", "EVENTPOSE_CACHE_DIR": str(tmp_path / "cache")})
    assert p.returncode == 2, p
    lines = p.stderr.splitlines()  # the event cache, which cannot be written either, is a warning before
    assert lines[-1] == f"eventpose: error: no space left on device while writing {out} (file too large: the " \
                        "file-size limit, ulimit -f)" and "Traceback" not in p.stderr, p.stderr
    assert out.read_bytes() == b"an earlier file" and not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]


def test_an_hdf5_write_that_finds_no_room_keeps_hdf5_out_of_it(tmp_path, monkeypatch):
    """The file HDF5 writes through takes the first failed write (as a full disk gives it) and
    lets HDF5 finish; leaving it raises the OSError, atomic_path the NoSpaceError naming the .h5."""
    import errno

    from eventpose.atomic import NoSpaceError

    real_write = hdf5._RoomCheckedFile.write
    calls = []

    class Full:  # the disk, full from the third write on
        def __init__(self, file):
            self.file = file

        def write(self, view):
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.file, name)

    def write(self, data):
        calls.append(len(memoryview(data).cast("B")))
        if len(calls) == 3:
            self._file = Full(self._file)
        return real_write(self, data)

    monkeypatch.setattr(hdf5._RoomCheckedFile, "write", write)
    out = tmp_path / "e.h5"
    seq = make_sequence()
    with pytest.raises(NoSpaceError, match=f"^no space left on device while writing {out}$"):
        write_hdf5_events(out, seq.events, (24, 18))
    assert len(calls) > 3 and os.listdir(tmp_path) == []  # HDF5 went on (later writes dropped), nothing left
    monkeypatch.undo()
    write_hdf5_events(out, seq.events, (24, 18))  # the same file written whole reads back
    assert np.array_equal(read_hdf5_events(out)[0].x, seq.events.x)
