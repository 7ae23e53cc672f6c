"""The cameras' own files (aedat4, Prophesee RAW EVT 2/3, DAT): written here by faery's own
writers (an independent encoder), read back by eventpose through faery's decoders."""

import json
from pathlib import Path

import numpy as np
import pytest

faery = pytest.importorskip("faery")

from conftest import expect_input_error as expect  # noqa: E402
from conftest import make_sequence  # noqa: E402

from eventpose.cli import main  # noqa: E402
from eventpose.errors import InputError  # noqa: E402
from eventpose.io import cache, convert, iter_events, read_events, read_sequence  # noqa: E402

T0_US = 5_000_000


@pytest.fixture(autouse=True)
def no_env(monkeypatch, tmp_path):
    monkeypatch.delenv(cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


def recording(n=5000, width=640, height=480, seed=0):
    rng = np.random.default_rng(seed)
    ev = np.zeros(n, faery.EVENTS_DTYPE)
    ev["t"] = np.sort(rng.integers(0, 200_000, n)) + T0_US
    ev["x"] = rng.integers(0, width, n)
    ev["y"] = rng.integers(0, height, n)
    ev["p"] = rng.integers(0, 2, n).astype(bool)
    return ev


def write(path, ev, dimensions=(640, 480), **kwargs):
    faery.events_stream_from_array(ev, dimensions=dimensions).to_file(path, **kwargs)
    return path


def assert_events(events, ev):
    np.testing.assert_array_equal(events.t, ev["t"] / 1e6)
    np.testing.assert_array_equal(events.x, ev["x"])
    np.testing.assert_array_equal(events.y, ev["y"])
    np.testing.assert_array_equal(events.p, np.where(ev["p"], 1, -1))


@pytest.mark.parametrize("name, kwargs", [("rec.aedat4", {}), ("rec.raw", {}), ("rec2.raw", {"version": "evt2"}),
                                          ("rec.dat", {})])
def test_written_by_faery_read_by_eventpose(tmp_path, name, kwargs):
    ev = recording()
    path = write(tmp_path / name, ev, **kwargs)
    events, size = read_events(path)
    assert size == (640, 480)
    assert_events(events, ev)
    chunks = list(iter_events(path))  # streamed, packet by packet
    assert sum(len(c) for c, _ in chunks) == len(ev) and {s for _, s in chunks} == {(640, 480)}
    np.testing.assert_array_equal(np.concatenate([c.t for c, _ in chunks]), events.t)


def test_as_a_sequence_with_groundtruth_cached_and_converted_exactly(tmp_path, capsys, monkeypatch):
    seq = make_sequence(width=640, height=480)
    ev = recording()
    path = write(tmp_path / "rec.aedat4", ev)
    tum = tmp_path / "mocap.txt"
    poses = seq.poses
    tum.write_text("".join(" ".join(repr(float(v)) for v in (t + 5.0, *p, *q)) + "\n"
                           for t, p, q in zip(poses.t, poses.position, poses.quaternion)))
    expect(lambda: read_sequence(path), "no ground truth: the aedat4 file holds events only", "--groundtruth")
    paired = read_sequence(path, groundtruth=tum)
    assert_events(paired.events, ev)
    assert len(paired.poses) == 41 and (paired.width, paired.height) == (640, 480)
    from eventpose.io import camera

    monkeypatch.setattr(camera, "read_camera_events", lambda *a, **k: pytest.fail("read again"))
    again = read_sequence(path, groundtruth=tum)  # from the cache
    np.testing.assert_array_equal(again.events.t, paired.events.t)
    monkeypatch.undo()
    assert main(["inspect", str(path), "--groundtruth", str(tum), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["num_events"] == len(ev)
    convert(path, tmp_path / "txt", groundtruth=tum)
    back = read_sequence(tmp_path / "txt", use_cache=False)
    np.testing.assert_array_equal(back.events.t, paired.events.t)
    np.testing.assert_array_equal(back.poses.t, paired.poses.t)


@pytest.mark.parametrize("name", ["rec.aedat4", "rec.raw", "rec.dat"])
def test_truncated_or_corrupted_is_one_line_exit_2(tmp_path, name, capsys):
    path = write(tmp_path / name, recording(20000))
    data = path.read_bytes()
    damaged = [data[: len(data) * 2 // 3], data[:40] + bytes(range(256)) * 8 + data[40 + 2048:]]
    outcomes = []
    for k, bad in enumerate(damaged):
        broken = tmp_path / f"broken{k}{path.suffix}"
        broken.write_bytes(bad)
        code = main(["convert", str(broken), "--out", str(tmp_path / f"o{k}.h5"), "--no-progress", "--no-cache"])
        err = capsys.readouterr().err.strip().splitlines()
        outcomes.append(code)
        if code:
            assert code == 2 and len(err) == 1 and err[0].startswith(f"eventpose: error: {broken}"), err
    # a format may read a cut file up to the cut: then it said nothing wrong; at least one is refused
    assert 2 in outcomes, outcomes


@pytest.mark.parametrize("name, kwargs, word", [("rec.raw", {}, 2), ("rec2.raw", {"version": "evt2"}, 4),
                                                ("rec.dat", {}, 8)])
def test_a_file_cut_inside_a_word_is_truncated_after_n_events(tmp_path, capsys, name, kwargs, word):
    """faery reads the whole words before a cut as if the file ended there: refused, saying how
    many events came before the cut, in one line naming the file (and never cached)."""
    ev = recording(3000)
    data = write(tmp_path / name, ev, **kwargs).read_bytes()
    for cut in sorted({1, word - 1, word + 1}):
        broken = tmp_path / f"cut{cut}{Path(name).suffix}"
        broken.write_bytes(data[:-cut])
        with pytest.raises(InputError) as info:
            read_events(broken)
        message = str(info.value)
        assert message.startswith(f"{broken}: ") and "truncated after " in message, message
        num = int(message.split("truncated after ")[1].split()[0])
        assert len(ev) - 2 <= num < len(ev), message
        code = main(["convert", str(broken), "--out", str(tmp_path / f"o{cut}.h5"), "--no-progress"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and f"{broken}: " in err[0] and "truncated after" in err[0], err
        assert not (tmp_path / f"o{cut}.h5").exists()


@pytest.mark.parametrize("t0", ["-5", "abc", "1e3", str(2**53)])
@pytest.mark.parametrize("kwargs", [{}, {"version": "evt2"}])
def test_an_absurd_t0_in_a_raw_header_is_refused(tmp_path, t0, kwargs):
    path = write(tmp_path / "rec.raw", recording(500), **kwargs)
    data = path.read_bytes()
    line = next(raw for raw in data.split(b"\n")[:8] if raw.startswith(b"% t0 "))
    path.write_bytes(data.replace(line, b"% t0 " + t0.encode(), 1))
    expect(lambda: read_events(path), str(path), "t0 must be whole microseconds", f"({t0})")


def test_a_pixel_outside_the_header_sensor_is_one_error_naming_the_file(tmp_path):
    """faery's decoder checks the pixels against the header first: its message, in one line."""
    ev = recording()
    ev["x"][1234] = 700
    path = write(tmp_path / "big.dat", ev, dimensions=(800, 480))
    with open(path, "r+b") as f:  # the header says 640 wide
        head = f.read(100)
        f.seek(0)
        f.write(head.replace(b"% Width 800", b"% Width 640"))
    expect(lambda: read_events(path), str(path), "a damaged or truncated Prophesee DAT file: faery stops",
           "x=700 must be strictly smaller than width=640")


def test_no_faery_says_how_to_install_it(tmp_path, monkeypatch):
    import sys

    path = write(tmp_path / "rec.raw", recording(100))
    monkeypatch.setitem(sys.modules, "faery", None)
    expect(lambda: read_events(path), "reading Prophesee RAW files needs faery (not installed): pip install 'eventpose[formats]'")


def faerys_own_decode(path):
    """The file's events as faery's decoder alone gives them: its packets, concatenated."""
    decoder = {".aedat4": lambda: faery.aedat.Decoder(path), ".raw": lambda: faery.evt.Decoder(path, None, None),
               ".dat": lambda: faery.dat.Decoder(path, None, None)}[path.suffix]()
    unpack = {".aedat4": lambda item: item[1], ".raw": lambda item: item.get("events"), ".dat": lambda item: item}
    with decoder:
        packets = [p for p in map(unpack[path.suffix], decoder) if p is not None]
    ev = np.concatenate(packets)
    return ev["t"], ev["x"], ev["y"], ev["payload"] if "payload" in ev.dtype.names else ev["p"]


@pytest.mark.parametrize("name, kwargs", [("rec.aedat4", {}), ("rec.raw", {}), ("rec2.raw", {"version": "evt2"}),
                                          ("rec.dat", {})])
def test_values_are_faerys_own_decode(tmp_path, name, kwargs):
    """Every event as faery decodes the same file (several packets): t / 1e6 s exactly, x, y,
    polarity -1/+1, sorted or not; streamed packets the same."""
    path = write(tmp_path / name, recording(60_000, seed=3), **kwargs)
    t_us, x, y, p = faerys_own_decode(path)
    for sort in (False, True):
        events, _ = read_events(path, sort=sort)
        np.testing.assert_array_equal(events.t, t_us.astype(np.int64) / 1e6)
        np.testing.assert_array_equal(events.x, x)
        np.testing.assert_array_equal(events.y, y)
        np.testing.assert_array_equal(events.p, np.where(p > 0, 1, -1).astype(np.int8))
        assert events.t.dtype == np.float64 and events.x.dtype == np.uint16 and events.p.dtype == np.int8
    chunks = [c for c, _ in iter_events(path)]
    assert len(chunks) > 1
    np.testing.assert_array_equal(np.concatenate([c.t for c in chunks]), events.t)
    np.testing.assert_array_equal(np.concatenate([c.p for c in chunks]), events.p)


@pytest.mark.slow
@pytest.mark.parametrize("name, kwargs", [("rec.aedat4", {}), ("rec.raw", {}), ("rec.dat", {})])
def test_a_recording_without_ground_truth_is_inspected_and_imaged(tmp_path, capsys, name, kwargs):
    """inspect refused a camera's file ("no ground truth ... require_groundtruth=False reads
    events only"); the commands that need no poses read it as it is."""
    path = write(tmp_path / name, recording(), **kwargs)
    assert main(["inspect", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["num_events"], info["num_poses"], info["width"], info["height"]) == (5000, 0, 640, 480)
    out = tmp_path / "im.npz"
    assert main(["images", str(path), "--out", str(out), "--window-ms", "50", "--representation", "points"]) == 0
    z = np.load(out)
    assert sorted(z.files) == ["images", "t"] and z["images"].shape[:2] == (len(z["t"]), 4) and len(z["t"]) >= 3
    assert main(["train", "--data", str(path), "--out", str(tmp_path / "run"), "--epochs", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "holds events only (--groundtruth FILE pairs a trajectory recorded apart)" in err
    assert "require_groundtruth" not in err
