"""The streaming relocalizer: chunk invariance, the batch path, empty windows, fixed counts, the
checkpoint predictor, and ``eventpose relocalize`` end to end (file, folder, stdin, streaming,
bad input)."""

import dataclasses
import json
import os
import queue
import subprocess
import sys
import threading

import numpy as np
import pytest
from conftest import make_sequence

from eventpose.cli import main
from eventpose.data.representations import represent
from eventpose.data.windows import windows_fixed_count, windows_fixed_duration
from eventpose.deploy.predictors import Predictor, TorchPredictor, load_predictor
from eventpose.deploy.stream import Relocalizer
from eventpose.errors import InputError
from eventpose.io import read_groundtruth, write_sequence
from eventpose.runs.checkpoint import DEFAULT_WINDOW_S, checkpoint_window_s
from eventpose.runs.records import Checkpoint, SequenceEntry
from eventpose.types import EventArray

SHAPE = (18, 24)  # (height, width) of conftest's sequences


class FakePredictor:
    """A deterministic function of each image (so a shifted or mixed-up window shows), recording
    the images it was given."""

    def __init__(self, representation="polarity", options=None, window_s=0.004):
        self.representation = representation
        self.representation_options = dict(options or {})
        self.sensor_shape = SHAPE
        self.window_s = window_s
        self.images = []
        self._weights = None

    def predict(self, images):
        assert images.dtype == np.float32 and images.ndim == 4 and images.shape[2:] == SHAPE
        self.images.append(images.copy())
        flat = images.reshape(len(images), -1).astype(np.float64)
        if self._weights is None:
            self._weights = np.random.default_rng(0).normal(size=(flat.shape[1], 3))
        quaternion = np.tile([0.0, 0.0, 0.0, 1.0], (len(images), 1))
        position = (flat[:, :, None] * self._weights).sum(axis=1)  # no BLAS: rows do not depend on the batch
        return np.concatenate([position, quaternion], axis=1)

    def all_images(self):
        return np.concatenate(self.images) if self.images else np.zeros((0, 1, *SHAPE), np.float32)


def awkward_events(seed=0, window_s=0.004):
    """Random events with what breaks naive windowing: events exactly at window edges (the batch
    path's edges, bit for bit), repeated times, several at the first event's time (they belong to
    no window), and a gap of several empty windows."""
    rng = np.random.default_rng(seed)
    t0 = 0.0123
    t = np.concatenate([rng.uniform(t0, t0 + 0.06, 900), rng.uniform(t0 + 0.09, t0 + 0.13, 600)])
    edges = t0 + window_s * np.arange(33, dtype=np.float64)
    edges = edges[(edges < t0 + 0.06) | (edges > t0 + 0.09)]
    t = np.sort(np.concatenate([t, edges, edges, np.repeat(t[::97], 3), [t0, t0]]))
    n = len(t)
    return EventArray.from_columns(t, rng.integers(0, SHAPE[1], n), rng.integers(0, SHAPE[0], n), rng.integers(0, 2, n))


def random_chunks(events, rng, max_chunk=200):
    """``events`` cut at random places, with some empty chunks and single events."""
    cuts = np.sort(rng.integers(0, len(events) + 1, size=rng.integers(1, len(events) // 10 + 2)))
    bounds = [0, *cuts.tolist(), len(events)]
    return [events.slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def stream(relocalizer, chunks):
    parts = [relocalizer.push(c) for c in chunks] + [relocalizer.flush()]
    t = np.concatenate([p.t for p in parts])
    poses = np.concatenate([p.as_array() for p in parts])
    return t, poses


def batch_path(predictor, events, windows):
    """The reference: windows over the whole array, represented and predicted at once."""
    images = represent(predictor.representation, events, windows, SHAPE, **predictor.representation_options)
    return windows.t_end, predictor.predict(images), images


# ------------------------------------------------------------------------------------- windows
@pytest.mark.parametrize("representation,options", [("polarity", {}), ("time-surface", {}), ("voxel", {"num_bins": 3})])
def test_any_chunking_gives_the_batch_path_exactly(representation, options):
    events = awkward_events()
    reference = FakePredictor(representation, options)
    windows = windows_fixed_duration(events.t, reference.window_s)
    t_ref, poses_ref, images_ref = batch_path(reference, events, windows)
    assert len(windows) == 32 and (windows.num_events == 0).sum() >= 5  # the gap: empty windows
    rng = np.random.default_rng(1)
    for chunking in range(6):
        chunks = [events] if chunking == 0 else random_chunks(events, rng)
        predictor = FakePredictor(representation, options)
        t, poses = stream(Relocalizer(predictor, batch_size=int(rng.integers(1, 9))), chunks)
        np.testing.assert_array_equal(t, t_ref)
        np.testing.assert_array_equal(predictor.all_images(), images_ref)
        np.testing.assert_array_equal(poses, poses_ref)


def test_empty_windows_are_kept_as_all_half_images_and_stamped_at_their_ends():
    t = np.array([0.0, 0.001, 0.0015, 0.0031, 0.0205, 0.0212])  # nothing in (0.004, 0.020]
    events = EventArray.from_columns(t, [1, 2, 3, 4, 5, 6], [1, 1, 1, 1, 1, 1], [1, 0, 1, 1, 0, 1])
    predictor = FakePredictor(window_s=0.002)
    relocalizer = Relocalizer(predictor)
    first = relocalizer.push(events.slice(0, 4))  # up to 0.0031: window (0, 0.002] has closed
    assert first.t.tolist() == [0.002]
    rest = relocalizer.push(events.slice(4, 6))  # 0.0205 closes every window ending before it
    np.testing.assert_allclose(rest.t, 0.002 * np.arange(2, 11))
    assert len(relocalizer.flush()) == 0  # (0.020, 0.022] ends after the last event: no window
    images = predictor.all_images()[:, 0]
    assert images.shape == (10, *SHAPE)
    assert np.all(images[2:] == 0.5)  # windows 2..9 saw no event
    # window 0 holds 0.001 (negative) and 0.0015 (positive); the event at t0 belongs to no window
    assert images[0, 1, 2] == 0.0 and images[0, 1, 3] == 1.0 and images[0, 1, 1] == 0.5
    assert images[1, 1, 4] == 1.0 and (images[1] != 0.5).sum() == 1


def test_fixed_count_windows_match_the_batch_path_under_any_chunking():
    events = awkward_events(seed=2)
    reference = FakePredictor("time-surface")  # uses t_start and t_end: the bounds must match too
    windows = windows_fixed_count(events.t, 37)
    t_ref, poses_ref, images_ref = batch_path(reference, events, windows)
    rng = np.random.default_rng(3)
    for _ in range(4):
        predictor = FakePredictor("time-surface")
        t, poses = stream(Relocalizer(predictor, window_events=37, batch_size=5), random_chunks(events, rng))
        np.testing.assert_array_equal(t, t_ref)
        np.testing.assert_array_equal(predictor.all_images(), images_ref)
        np.testing.assert_array_equal(poses, poses_ref)


def test_memory_stays_bounded_and_counters_add_up():
    rng = np.random.default_rng(4)
    n = 100_000
    t = np.sort(rng.uniform(0.0, 1.0, n))
    events = EventArray.from_columns(t, rng.integers(0, 24, n), rng.integers(0, 18, n), rng.integers(0, 2, n))
    relocalizer = Relocalizer(FakePredictor(), window_s=0.01, batch_size=64)
    held = []
    for start in range(0, n, 3000):
        relocalizer.push(events.slice(start, start + 3000))
        held.append(relocalizer.num_buffered)
    relocalizer.flush()
    per_window = n * 0.01
    assert max(held) < 2 * per_window  # one open window's events, not the stream's
    assert relocalizer.num_events == n
    assert relocalizer.num_windows == len(windows_fixed_duration(t, 0.01))
    assert relocalizer.duration_s == pytest.approx(t[-1] - t[0])


def test_bad_use_is_refused():
    events = awkward_events()
    with pytest.raises(ValueError, match="not both"):
        Relocalizer(FakePredictor(), window_s=0.01, window_events=10)
    for kwargs in ({"window_s": 0.0}, {"window_events": 0}, {"batch_size": 0}):
        with pytest.raises(ValueError):
            Relocalizer(FakePredictor(), **kwargs)
    relocalizer = Relocalizer(FakePredictor())
    relocalizer.push(events.slice(100, 200))
    with pytest.raises(ValueError, match="backwards across chunks"):
        relocalizer.push(events.slice(0, 10))
    backwards = EventArray.from_columns([0.3, 0.2], [0, 0], [0, 0], [1, 1])
    with pytest.raises(ValueError, match="backwards within a chunk"):
        Relocalizer(FakePredictor()).push(backwards)
    relocalizer.flush()
    with pytest.raises(RuntimeError, match="flushed"):
        relocalizer.push(events.slice(300, 400))


def test_a_last_event_a_hair_before_a_window_end_closes_it_as_the_batch_path_does():
    # (t_last - t0) / d falls short of 3 by float rounding only: windows_fixed_duration's
    # tolerance keeps window 2, and so must flush
    d, t0 = 0.004, 0.0123
    t_last = np.nextafter(t0 + d * 3.0, -np.inf)
    events = EventArray.from_columns([t0, t0 + 0.001, t0 + 0.0055, t_last], [1, 2, 3, 4], [1, 1, 1, 1], [1, 0, 1, 1])
    windows = windows_fixed_duration(events.t, d)
    assert len(windows) == 3 and windows.t_end[-1] > t_last
    relocalizer = Relocalizer(FakePredictor(), window_s=d)
    pushed = relocalizer.push(events)
    assert len(pushed) == 2  # window 2 might still get events (up to its end): not closed yet
    np.testing.assert_array_equal(np.concatenate([pushed.t, relocalizer.flush().t]), windows.t_end)


def test_a_stream_shorter_than_one_window_gives_no_pose():
    events = EventArray.from_columns([0.0, 0.001, 0.002], [1, 2, 3], [1, 1, 1], [1, 0, 1])
    relocalizer = Relocalizer(FakePredictor(), window_s=0.005)
    assert len(relocalizer.push(events)) == 0 and len(relocalizer.flush()) == 0
    assert len(Relocalizer(FakePredictor()).flush()) == 0  # no event at all


# ----------------------------------------------------------------------------- reading streams
class Trickle:
    """A stream that returns at most ``step`` bytes a read, as a pipe fed slowly does."""

    def __init__(self, data: bytes, step: int, name="<stdin>"):
        self.data, self.step, self.pos, self.name = data, step, 0, name

    def readinto(self, b):
        n = min(self.step, len(b), len(self.data) - self.pos)
        b[:n] = self.data[self.pos:self.pos + n]
        self.pos += n
        return n


DIRTY = ("# recorded by a DAVIS240C\r\n\n# size next\r\n24 18\r\n"
         + "".join(f"{0.001 * i:.6f} {i % 24} {(5 * i) % 18}  {i % 2}\r\n" for i in range(1, 400))
         + "# a comment in the middle\n" + "".join(f"{0.4 + 0.001 * i:.6f}\t{i % 24} 3 +1\n" for i in range(300)))


@pytest.mark.parametrize("step", [1, 7, 4096, 1 << 20])
def test_iter_events_reads_a_trickling_stream_as_read_events_reads_the_file(tmp_path, step):
    from eventpose.io import iter_events, read_events

    path = tmp_path / "events.txt"
    path.write_bytes(DIRTY.encode())
    whole, size = read_events(path)
    chunks = list(iter_events(Trickle(DIRTY.encode(), step), sensor_size=(240, 180), block_size=1024))
    assert size == (24, 18) and {s for _, s in chunks} == {(24, 18)}  # the header after the comments
    assert len(chunks) > (1 if step < 4096 else 0)
    for name in "txyp":
        np.testing.assert_array_equal(np.concatenate([getattr(ev, name) for ev, _ in chunks]), getattr(whole, name))


def test_iter_events_gives_read_events_errors(tmp_path):
    from eventpose.io import iter_events, read_events

    for bad, message in (("0.5 30 2 1", "pixel x (column) is outside the 24 x 18 sensor (30)"),
                         ("0.0001 3 2 1", "time goes backwards"), ("0.5 3 2", "expected 4 fields")):
        lines = DIRTY.splitlines(keepends=True)
        lines[600] = bad + "\n"
        data = "".join(lines).encode()
        path = tmp_path / "events.txt"
        path.write_bytes(data)
        with pytest.raises(InputError) as from_file:
            read_events(path)
        with pytest.raises(InputError) as from_stream:
            list(iter_events(Trickle(data, 100), block_size=512))
        assert message in str(from_file.value)
        assert str(from_stream.value) == str(from_file.value).replace(str(path), "<stdin>")
        assert str(from_stream.value).startswith("<stdin>:601: ")
    with pytest.raises(InputError, match="<stdin>: no events"):
        list(iter_events(Trickle(b"# nothing\n24 18\n", 3)))


# ------------------------------------------------------------------------ checkpoint predictor
@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny models on one thread: with a second thread, a core that other work keeps busy makes
    each LSTM call of these tests wait a hundred milliseconds."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, one_torch_thread):
    """A tiny splstm-compact trained for one epoch on conftest's sequence (24 x 18, 200 Hz
    ground truth, 0.2 s), and that sequence written with a 'width height' header."""
    from test_train import tiny_config

    from eventpose.training.train import train

    root = tmp_path_factory.mktemp("stream")
    seq = make_sequence()
    train(tiny_config("optim.epochs=1"), [seq], root / "run", progress=False)
    return {"run": root / "run", "seq": write_sequence(root / "tiny", seq, write_header=True), "sequence": seq}


def test_checkpoints_record_the_ground_truth_interval(trained):
    from eventpose.runs.checkpoint import load_checkpoint

    ckpt = load_checkpoint(trained["run"])
    assert ckpt.sequences[0].window_s == 0.005  # to the nanosecond: no float noise of the stamps
    split = json.loads((trained["run"] / "split.json").read_text())
    assert split["sequences"][0]["window_s"] == pytest.approx(0.005)
    # the median over sequences; an older checkpoint (no window_s) gets 200 Hz
    windows = (SequenceEntry("a", window_s=0.01), SequenceEntry("b", window_s=0.002), SequenceEntry("c", window_s=0.004))
    assert checkpoint_window_s(Checkpoint(sequences=windows)) == 0.004
    old = Checkpoint(sequences=(SequenceEntry("old", width=240, height=180),))
    assert checkpoint_window_s(old) == DEFAULT_WINDOW_S == 0.005
    old = dataclasses.replace(ckpt, sequences=tuple(dataclasses.replace(e, window_s=None) for e in ckpt.sequences))
    assert TorchPredictor(old).window_s == 0.005


def test_torch_predictor_does_what_evaluate_does(trained):
    from eventpose.data.datasets import EventWindowDataset, PoseNormalizer
    from eventpose.models.inference import predict_poses
    from eventpose.runs.checkpoint import load_checkpoint, model_from_checkpoint

    seq = trained["sequence"]
    ckpt = load_checkpoint(trained["run"])
    predictor = load_predictor(trained["run"])
    assert isinstance(predictor, Predictor) and predictor.sensor_shape == SHAPE and predictor.window_s == 0.005
    windows = windows_fixed_duration(seq.events.t, 0.005)
    dataset = EventWindowDataset(seq, windows, input_size=predictor.input_size,
                                 normalizer=PoseNormalizer.from_dict(ckpt.normalizer))
    expected = predict_poses(model_from_checkpoint(ckpt), dataset, batch_size=len(windows)).poses
    poses = predictor.predict(represent("polarity", seq.events, windows, SHAPE))
    np.testing.assert_allclose(poses, expected, rtol=0, atol=1e-12)
    assert np.all(poses[:, 6] >= 0) and np.allclose(np.linalg.norm(poses[:, 3:], axis=1), 1.0)
    # streamed in chunks through the relocalizer: the same poses (up to float32 batch effects)
    rng = np.random.default_rng(5)
    t, streamed = stream(Relocalizer(predictor, batch_size=3), random_chunks(seq.events, rng))
    np.testing.assert_array_equal(t, windows.t_end)
    np.testing.assert_allclose(streamed, expected, atol=1e-5)
    with pytest.raises(ValueError, match="no Monte-Carlo dropout"):
        TorchPredictor(ckpt, mc_samples=8)
    with pytest.raises(InputError, match="not a torch device"):
        TorchPredictor(ckpt, device="nosuch")


def test_monte_carlo_poses_do_not_depend_on_the_chunking(trained):
    import torch

    from eventpose.models import MCDropout

    seq = trained["sequence"]
    torch.manual_seed(0)
    tiny = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(18 * 24, 16), MCDropout(0.5), torch.nn.Linear(16, 7))

    def predictor(mc_samples):
        p = TorchPredictor(trained["run"])
        p.model, p.mc_samples = tiny.eval(), mc_samples  # a model with MC dropout, small enough to sample
        return p

    rng = np.random.default_rng(6)
    _, whole = stream(Relocalizer(predictor(4), batch_size=16), [seq.events])
    _, chunked = stream(Relocalizer(predictor(4), batch_size=3), random_chunks(seq.events, rng))
    _, deterministic = stream(Relocalizer(predictor(0)), [seq.events])
    np.testing.assert_allclose(chunked, whole, atol=1e-6)  # window k is sampled with seed k
    assert np.abs(whole - deterministic).max() > 1e-3  # and it did sample


# ------------------------------------------------------------------------------------ the CLI
def test_cli_relocalizes_a_file_and_a_folder_and_score_reads_it(trained, tmp_path, capsys):
    run, seq = trained["run"], trained["seq"]
    out_file, out_folder = tmp_path / "from_file.txt", tmp_path / "from_folder.txt"
    assert main(["relocalize", "--checkpoint", str(run), "--events", str(seq / "events.txt"), "--out", str(out_file)]) == 0
    summary = capsys.readouterr().err.strip().splitlines()[-1]
    for part in ("40 windows (5 ms)", "2000 events", "windows/s", "real-time factor"):
        assert part in summary, summary
    assert main(["relocalize", "--checkpoint", str(run), "--events", str(seq), "--out", str(out_folder)]) == 0
    assert out_file.read_text() == out_folder.read_text()
    poses = read_groundtruth(out_file)
    events_t = trained["sequence"].events.t
    np.testing.assert_allclose(poses.t, events_t[0] + 0.005 * np.arange(1, 41), atol=1e-9)  # the window ends
    capsys.readouterr()
    assert main(["score", str(out_file), "--groundtruth", str(seq / "groundtruth.txt"), "--json"]) == 0
    score = json.loads(capsys.readouterr().out)
    assert score["num_scored"] == 40 and score["num_dropped"] == 0
    for key in ("median_position_m", "median_orientation_deg", "mean_position_m", "mean_orientation_deg"):
        assert np.isfinite(score[key]) and score[key] >= 0
    # fixed-count windows: stamped at each window's last event
    assert main(["relocalize", "--checkpoint", str(run), "--events", str(seq), "--out", str(out_file),
                 "--window-events", "300", "--batch-size", "2", "--force"]) == 0
    np.testing.assert_allclose(read_groundtruth(out_file).t, events_t[299::300][:6], atol=1e-9)


@pytest.mark.slow
def test_cli_streams_stdin_to_stdout_as_windows_close(trained, tmp_path):
    run, seq = trained["run"], trained["seq"]
    expected = tmp_path / "expected.txt"
    assert main(["relocalize", "--checkpoint", str(run), "--events", str(seq), "--out", str(expected)]) == 0
    lines = (seq / "events.txt").read_bytes().splitlines(keepends=True)  # header, then 2000 events
    part1, part2 = b"".join(lines[:1001]), b"".join(lines[1001:])
    t1 = trained["sequence"].events.t[:1000]
    first = windows_fixed_duration(t1, 0.005)
    num_closed = len(first) - int(first.t_end[-1] >= t1[-1])  # windows that end before part 1's last event
    assert num_closed >= 10

    stderr = open(tmp_path / "stderr.txt", "wb")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # the command must flush by itself
    proc = subprocess.Popen([sys.executable, "-m", "eventpose", "relocalize", "--checkpoint", str(run),
                             "--events", "-", "--out", "-", "--threads", "1"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=stderr, env=env)
    received = queue.Queue()
    reader = threading.Thread(target=lambda: [received.put(line) for line in proc.stdout], daemon=True)
    reader.start()
    try:
        proc.stdin.write(part1)
        proc.stdin.flush()
        # the poses of the windows part 1 closed arrive while stdin is still open (the timeout
        # only keeps a broken build from hanging the suite)
        early = [received.get(timeout=120) for _ in range(num_closed)]
        proc.stdin.write(part2)
        proc.stdin.close()
        assert proc.wait(timeout=120) == 0
    finally:
        proc.kill()
        stderr.close()
    reader.join(timeout=30)
    rest = []
    while not received.empty():
        rest.append(received.get())
    streamed = np.loadtxt(b"".join(early + rest).decode().splitlines(), ndmin=2)
    reference = np.loadtxt(expected, ndmin=2)
    assert streamed.shape == reference.shape == (40, 8)
    np.testing.assert_array_equal(streamed[:, 0], reference[:, 0])
    np.testing.assert_allclose(streamed[:, 1:], reference[:, 1:], atol=1e-5)  # other batches: float32 rounding
    assert "40 windows" in (tmp_path / "stderr.txt").read_text()


@pytest.mark.slow
def test_bad_events_on_stdin_is_one_line_exit_2_and_no_output_file(trained, tmp_path):
    lines = (trained["seq"] / "events.txt").read_text().splitlines()
    lines[1500] = lines[1500].rsplit(" ", 1)[0] + " 7"  # polarity 7, on line 1501
    out = tmp_path / "poses.txt"
    proc = subprocess.run([sys.executable, "-m", "eventpose", "relocalize", "--checkpoint", str(trained["run"]),
                           "--events", "-", "--out", str(out), "--threads", "1"],
                          input="\n".join(lines).encode(), capture_output=True)
    err = proc.stderr.decode().strip().splitlines()
    assert proc.returncode == 2, err
    assert err == [f"eventpose: error: <stdin>:1501: polarity must be 0/1 or -1/+1 (7)"]
    assert os.listdir(tmp_path) == []  # neither the output nor its temporary file


def test_bad_events_in_a_file_is_one_line_exit_2_and_no_output_file(trained, tmp_path, capsys):
    events = tmp_path / "in" / "events.txt"
    events.parent.mkdir()
    lines = (trained["seq"] / "events.txt").read_text().splitlines()
    lines[1200] = "0.1 3 x 1"
    events.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out" / "poses.txt"
    out.parent.mkdir()
    out.write_text("an older result\n")  # left as it was
    assert main(["relocalize", "--checkpoint", str(trained["run"]), "--events", str(events), "--out", str(out),
                 "--force"]) == 2  # replacing it, asked for: the bad line still keeps it
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"eventpose: error: {events}:1201: y is not an integer (x)"]
    assert os.listdir(out.parent) == ["poses.txt"] and out.read_text() == "an older result\n"
    # events from another sensor size than the model's
    events.write_text("30 20\n0.0 1 1 1\n0.01 2 2 0\n")
    assert main(["relocalize", "--checkpoint", str(trained["run"]), "--events", str(events), "--out", str(out),
                 "--force"]) == 2  # replacing it, asked for: the bad line still keeps it
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "30 x 20 sensor, the model takes 24 x 18" in err[0]
    events.write_text("0.0 1 1 1\n0.01 23 17 0\n0.02 24 2 0\n")  # no header: the model's 24 x 18 sensor
    assert main(["relocalize", "--checkpoint", str(trained["run"]), "--events", str(events), "--out", str(out),
                 "--force"]) == 2  # replacing it, asked for: the bad line still keeps it
    assert f"{events}:3: pixel x (column) is outside the 24 x 18 sensor (24)" in capsys.readouterr().err
    assert main(["relocalize", "--checkpoint", str(trained["run"]), "--events", str(events), "--out", str(out),
                 "--window-ms", "-1"]) == 2
    assert "--window-ms must be a finite positive number, got -1" in capsys.readouterr().err


def test_relocalize_help_does_not_import_torch():
    code = ("import sys; from eventpose.cli import main\n"
            "try:\n    main(['relocalize', '--help'])\nexcept SystemExit:\n    pass\n"
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


# ------------------------------------------------------------------- errors after good events
@pytest.mark.parametrize("bad,message", [("0.1 3 x 1", "y is not an integer"), ("0.1 3 3 7", "polarity"),
                                         ("0.1 99 3 1", "pixel x"), ("0.0 3 3 1", "time goes backwards")])
@pytest.mark.parametrize("step", [64, 1 << 20])  # many small blocks, or the bad line in the one block
def test_a_stream_hands_on_every_event_before_its_bad_line(bad, message, step):
    from eventpose.io import iter_events

    lines = DIRTY.splitlines()
    bad_line = 500
    lines[bad_line - 1] = bad
    lines[bad_line + 50] = "0.9 3 y 1"  # a later bad line changes nothing
    chunks, error = [], None
    try:
        for events, _ in iter_events(Trickle(("\n".join(lines) + "\n").encode(), step), block_size=1024):
            chunks.append(events)
    except InputError as err:
        error = str(err)
    assert error is not None and error.startswith(f"<stdin>:{bad_line}: {message}"), error
    good, _ = read_events_of("\n".join(lines[:bad_line - 1]) + "\n")
    got = np.concatenate([c.t for c in chunks])
    np.testing.assert_array_equal(got, good.t)
    np.testing.assert_array_equal(np.concatenate([c.p for c in chunks]), good.p)


def read_events_of(text):
    import io

    from eventpose.io import read_events

    return read_events(io.BytesIO(text.encode()))


def test_the_relocalizer_emits_every_pose_it_owes_before_the_error():
    from eventpose.deploy.stream import relocalize_chunks
    from eventpose.io import iter_events
    from eventpose.io.text import format_event_lines

    events = awkward_events()
    text = "24 18\n" + bytes(format_event_lines(events.t, events.x, events.y, events.p)).decode()
    good = read_events_of(text)[0].slice(0, 1000)  # as the text gives them back
    lines = text.splitlines()
    lines[1001] = "not an event"  # after 1000 good events (line 1 is the header)
    relocalizer = Relocalizer(FakePredictor(), window_s=0.004)
    emitted = []
    with pytest.raises(InputError, match="<stdin>:1002: "):
        for poses in relocalize_chunks(relocalizer, iter_events(Trickle(("\n".join(lines) + "\n").encode(), 1 << 20)),
                                       name="<stdin>"):
            emitted.append(poses)
    expected = Relocalizer(FakePredictor(), window_s=0.004).push(good)  # the windows the good events closed
    assert len(expected) > 10
    np.testing.assert_array_equal(np.concatenate([p.t for p in emitted]), expected.t)
    np.testing.assert_array_equal(np.concatenate([p.as_array() for p in emitted]), expected.as_array())


@pytest.mark.slow
def test_cli_stdout_gets_the_poses_before_a_bad_line(trained, tmp_path):
    lines = (trained["seq"] / "events.txt").read_text().splitlines()
    lines[1500] = lines[1500].rsplit(" ", 1)[0] + " 7"  # polarity 7, on line 1501
    proc = subprocess.run([sys.executable, "-m", "eventpose", "relocalize", "--checkpoint", str(trained["run"]),
                           "--events", "-", "--out", "-", "--threads", "1"],
                          input=("\n".join(lines) + "\n").encode(), capture_output=True)
    assert proc.returncode == 2
    assert proc.stderr.decode().strip().splitlines() == ["eventpose: error: <stdin>:1501: polarity must be 0/1 or -1/+1 (7)"]
    t_bad = float(lines[1500].split()[0])
    got = np.loadtxt(proc.stdout.decode().splitlines(), ndmin=2)
    # every window that ends before the last good event's time has its pose
    t_good_last = float(lines[1499].split()[0])
    t0 = float(lines[1].split()[0])
    owed = int(np.floor((t_good_last - t0) / 0.005 - 1e-9))
    assert len(got) == owed > 0 and got[-1, 0] < t_bad


# ------------------------------------------------------------------------ absurd times, gaps
@pytest.mark.parametrize("absurd", [1e300, 1.5e9, float("inf")])
def test_an_absurd_time_is_an_error_after_the_poses_before_it(absurd):
    events = awkward_events()
    t = events.t.copy()
    t[1200] = absurd  # one stamp from another clock
    t[1201:] = absurd
    bad = EventArray(t, events.x, events.y, events.p)
    relocalizer = Relocalizer(FakePredictor(), window_s=0.004)
    emitted = []
    with pytest.raises(InputError) as err:
        for chunk in random_chunks(bad, np.random.default_rng(1)):
            for poses in relocalizer.iter_push(chunk):
                emitted.append(poses)
    assert str(err.value).startswith("event 1201: ") and repr(absurd) in str(err.value)
    assert "\n" not in str(err.value)
    expected = Relocalizer(FakePredictor(), window_s=0.004).push(events.slice(0, 1200))
    np.testing.assert_array_equal(np.concatenate([p.t for p in emitted]), expected.t)


def test_a_pause_longer_than_max_gap_is_an_error_and_a_shorter_one_owes_its_empty_windows():
    t = np.array([0.0, 0.001, 0.002, 100.0, 100.001])
    events = EventArray.from_columns(t, [1, 2, 3, 4, 5], [1, 1, 1, 1, 1], [1, 0, 1, 0, 1])
    with pytest.raises(InputError, match=r"event 4: time jumps by 99.998 s .* more than the 60 s"):
        Relocalizer(FakePredictor(), window_s=0.004).push(events)
    relocalizer = Relocalizer(FakePredictor(), window_s=0.004, max_gap_s=120)
    poses = relocalizer.push(events)
    assert len(poses) == 25_000  # every window ending before the last event (100.001 s), in one step
    assert len(poses) + len(relocalizer.flush()) == len(windows_fixed_duration(t, 0.004))
    with pytest.raises(ValueError, match="gap"):
        Relocalizer(FakePredictor(), max_gap_s=0)


def test_cli_names_the_stream_and_the_event_of_a_time_jump(trained, tmp_path, capsys):
    lines = (trained["seq"] / "events.txt").read_text().splitlines()
    t0 = float(lines[1].split()[0])
    lines[800] = f"{t0 + 1e6:.9f} 1 1 1"  # line 801, the 800th event
    events = tmp_path / "events.txt"
    events.write_text("\n".join(lines[:801]) + "\n")
    out = tmp_path / "poses.txt"
    argv = ["relocalize", "--checkpoint", str(trained["run"]), "--events", str(events), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"eventpose: error: {events}: event 800: time jumps by 1e+06 s"), err
    assert main(argv + ["--max-gap-s", "-3"]) == 2
    assert "--max-gap-s must be a finite positive number, got -3" in capsys.readouterr().err


def test_relocalize_onto_an_existing_poses_file_needs_force(trained, tmp_path, capsys):
    run, seq = trained["run"], trained["seq"]
    out = tmp_path / "poses.txt"
    out.write_text("mine\n")
    argv = ["relocalize", "--checkpoint", str(run), "--events", str(seq), "--out", str(out), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{out}: exists already: give --force" in err[0] and out.read_text() == "mine\n"
    assert main([*argv, "--force"]) == 0 and len(read_groundtruth(out)) > 0


def test_point_draws_are_refused_for_an_image_model(trained, tmp_path, capsys):
    run, seq = trained["run"], trained["seq"]
    out = tmp_path / "poses.txt"
    code = main(["relocalize", "--checkpoint", str(run), "--events", str(seq), "--out", str(out), "--point-draws", "2"])
    err = capsys.readouterr().err
    assert code != 0 and "point draws are for a point model" in err and not out.exists()
    code = main(["evaluate", str(run), "--data", str(seq), "--point-draws", "2", "--fractions", "none", "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "point draws are for a point model" in err[0] and "best.pt" in err[0], err


@pytest.mark.slow
@pytest.mark.parametrize("sort", [False, True], ids=["streamed", "sorted"])
def test_relocalize_reads_events_alone(tmp_path, capsys, sort):
    """A camera's recording has no ground truth: relocalize needs none, from a folder or a bare
    events.txt, streamed or read whole (--sort)."""
    import dataclasses

    from conftest import make_sequence

    from eventpose.config import load_config
    from eventpose.training.train import train

    seq = make_sequence()
    run = tmp_path / "run"
    train(load_config(None, ["model.options.channels=[8, 8, 16]", "model.options.feature_dim=64",
                             "model.options.num_rows=8", "model.options.hidden_size=16", "model.options.fc_dim=32",
                             "optim.epochs=1", "optim.batch_size=8", "data.max_train_images=8"]),
          [seq], run, progress=False)
    folder = write_sequence(tmp_path / "rec", dataclasses.replace(seq, poses=None), write_header=True)
    assert sorted(p.name for p in folder.iterdir()) == ["events.txt"]
    extra = ["--sort"] if sort else []
    for name, source in (("folder", folder), ("file", folder / "events.txt")):
        out = tmp_path / f"{name}.txt"
        assert main(["relocalize", "--checkpoint", str(run), "--events", str(source), "--out", str(out),
                     "--no-progress", "--no-cache", *extra]) == 0, capsys.readouterr().err
        assert len(read_groundtruth(out).t) == 40  # 5 ms windows over 0.2 s


# ------------------------------------------------------------------------ memory per gap
class ZeroPredictor:
    """The cheapest predictor: the identity pose for every image."""

    representation, representation_options, sensor_shape, window_s = "polarity", {}, SHAPE, 0.004

    def predict(self, images):
        return np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (len(images), 1))


def _peak_bytes_of_a_gap(num_windows, batch_size):
    """tracemalloc's peak (numpy reports its buffers to it) while the windows of one pause of
    ``num_windows`` windows are emitted by iter_push and dropped, batch by batch."""
    import tracemalloc

    d = 0.001
    events = EventArray.from_columns([0.0, 0.0005, num_windows * d + 0.0005], [1, 2, 3], [1, 1, 1], [1, 0, 1])
    relocalizer = Relocalizer(ZeroPredictor(), window_s=d, batch_size=batch_size, max_gap_s=1e9)
    tracemalloc.start()
    try:
        emitted = sum(len(poses) for poses in relocalizer.iter_push(events))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert emitted == num_windows
    return peak


def test_the_memory_a_gap_takes_does_not_grow_with_its_length():
    batch = 256
    one_batch = batch * SHAPE[0] * SHAPE[1] * 4  # its images, float32
    short, long = _peak_bytes_of_a_gap(2_000, batch), _peak_bytes_of_a_gap(400_000, batch)
    # all 400k windows at once would be 5 arrays x 8 bytes x 400k = 16 MB, 36 times a batch's images
    assert long < 4 * one_batch
    assert long < 1.5 * short + 100_000


def test_a_gap_owing_more_windows_than_memory_holds_streams_its_first_poses_at_once():
    # a window of 1e-12 s over a 1 s pause owes 1e12 windows (8 TB of window edges at once)
    events = EventArray.from_columns([0.0, 1e-13, 1.0], [1, 2, 3], [1, 1, 1], [1, 0, 1])
    relocalizer = Relocalizer(ZeroPredictor(), window_s=1e-12, batch_size=4, max_gap_s=1e12)
    batches = relocalizer.iter_push(events)
    first, second = next(batches), next(batches)
    np.testing.assert_allclose(np.concatenate([first.t, second.t]), 1e-12 * np.arange(1, 9))
    assert relocalizer.num_buffered == 1  # the windows are closed already: only the last event is held


@pytest.mark.slow
def test_cli_stops_quietly_when_the_reader_of_stdout_goes_away(trained, tmp_path, monkeypatch, capsys):
    """``relocalize --out - | head -1``: exit 0 and nothing on stderr (it was an UnboundLocalError)."""

    class GoneReader:  # stdout whose reader went away after the first line
        def __init__(self):
            self.file = open(tmp_path / "stdout.txt", "wb")  # noqa: SIM115 (main points it at /dev/null)
            self.buffer = self

        def write(self, data):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

        def fileno(self):
            return self.file.fileno()

        def isatty(self):
            return False

    gone = GoneReader()
    monkeypatch.setattr(sys, "stdout", gone)
    try:
        assert main(["relocalize", "--checkpoint", str(trained["run"]), "--events", str(trained["seq"]),
                     "--out", "-", "--threads", "1"]) == 0
    finally:
        gone.file.close()
    assert capsys.readouterr().err == ""
