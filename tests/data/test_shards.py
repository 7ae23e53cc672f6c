import csv
import dataclasses
import os
import pickle
import tracemalloc

import numpy as np
import pytest
import torch
from conftest import make_sequence
from test_train import tiny_config

from eventpose.cli import main
from eventpose.data import shards
from eventpose.data.datasets import EventWindowDataset
from eventpose.data.shards import (
    ShardSpec,
    existing_shard,
    open_shard,
    prepare_shards,
    shard_images,
)
from eventpose.data.windows import sequence_windows
from eventpose.io import read_sequence, write_sequence
from eventpose.training.train import train

SPECS = [ShardSpec(), ShardSpec(fraction=0.5), ShardSpec("counts"), ShardSpec("time-surface", fraction=0.3),
         ShardSpec("voxel", {"num_bins": 3})]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: f"{s.representation}-{s.fraction}")
def test_a_shard_holds_the_images_the_events_give(spec, tmp_path):
    seqs = [make_sequence(seed=i) for i in range(2)]
    items = [(s, sequence_windows(s)) for s in seqs]
    paths = prepare_shards(items, spec, shards_dir=tmp_path, jobs=2)
    for (seq, windows), path in zip(items, paths):
        index = np.array([5, 0, 17, 3, 3])
        kw = dict(representation=spec.representation, representation_options=spec.representation_options,
                  fraction=spec.fraction)
        from_shard = EventWindowDataset(seq, windows, index, shard=path, **kw)
        from_events = EventWindowDataset(seq, windows, index, max_cache_bytes=0, **kw)
        positions = np.arange(len(index))
        assert torch.equal(from_shard.images(positions), from_events.images(positions))
        assert open_shard(path).dtype == (np.uint8 if spec.representation == "polarity" else np.float32)


def test_the_processes_write_the_same_bytes_as_one(tmp_path, monkeypatch):
    monkeypatch.setattr(shards, "CHUNK_BYTES", 1000)  # many chunks: 2 windows of 24 x 18 x 2 float32 each
    items = [(s, sequence_windows(s)) for s in (make_sequence(seed=3), make_sequence(seed=4))]
    one = prepare_shards(items, ShardSpec("counts"), shards_dir=tmp_path / "one", jobs=1)
    two = prepare_shards(items, ShardSpec("counts"), shards_dir=tmp_path / "two", jobs=2)
    for a, b in zip(one, two):
        assert a.name == b.name and a.read_bytes() == b.read_bytes()


def test_reused_when_nothing_changed_and_rebuilt_when_anything_did(tiny_sequence, tmp_path):
    folder = write_sequence(tmp_path / "seq", tiny_sequence)
    seq = read_sequence(folder, use_cache=False)
    windows = sequence_windows(seq)
    [path] = prepare_shards([(seq, windows)], ShardSpec(), shards_dir=tmp_path / "shards")
    inode = os.stat(path).st_ino
    assert prepare_shards([(read_sequence(folder, use_cache=False), windows)], ShardSpec(),
                          shards_dir=tmp_path / "shards") == [path]
    assert os.stat(path).st_ino == inode  # not written again
    others = {prepare_shards([(seq, windows)], spec, shards_dir=tmp_path / "shards")[0]
              for spec in (ShardSpec(fraction=0.5), ShardSpec("voxel"), ShardSpec("voxel", {"num_bins": 3}))}
    others.add(prepare_shards([(seq, windows.take(slice(1, None)))], ShardSpec(), shards_dir=tmp_path / "shards")[0])
    # events changed in memory after the read (the files unchanged)
    p = np.array(seq.events.p)
    p[0] = -p[0]
    changed = dataclasses.replace(seq, events=dataclasses.replace(seq.events, p=p))
    others.add(prepare_shards([(changed, windows)], ShardSpec(), shards_dir=tmp_path / "shards")[0])
    # an edit of events.txt (one polarity: the same size)
    text = (folder / "events.txt").read_text().splitlines()
    last = text[-1].split()
    text[-1] = " ".join([*last[:3], "1" if last[3] == "0" else "0"])
    (folder / "events.txt").write_text("\n".join(text) + "\n")
    edited = read_sequence(folder, use_cache=False)
    others.add(prepare_shards([(edited, sequence_windows(edited))], ShardSpec(), shards_dir=tmp_path / "shards")[0])
    assert path not in others and len(others) == 6


def test_a_damaged_shard_is_rebuilt_with_one_line_saying_so(tiny_sequence, tmp_path, caplog):
    windows = sequence_windows(tiny_sequence)
    items = [(tiny_sequence, windows)]
    [path] = prepare_shards(items, ShardSpec(), shards_dir=tmp_path)
    good = path.read_bytes()
    assert existing_shard(tiny_sequence, windows, ShardSpec(), tmp_path) == path
    st = os.stat(path)
    rng = np.random.default_rng(0)
    damaged = bytearray(good)
    at = max(len(good) // 3, 256)  # past the .npy header: the header stays readable
    num = min(5000, len(good) - at)
    damaged[at:at + num] = rng.integers(0, 256, num, dtype=np.uint8).tobytes()
    assert damaged != good
    with open(path, "r+b") as f:  # in place, the mtime restored
        f.write(bytes(damaged))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    with caplog.at_level("WARNING", logger="eventpose.data.shards"):
        assert existing_shard(tiny_sequence, windows, ShardSpec(), tmp_path) is None  # not offered to evaluate
    assert [r.getMessage() for r in caplog.records if "damaged shard" in r.getMessage()][0].startswith(f"{path}: ")
    caplog.clear()
    damaged_again = tmp_path / "copy.npy"
    damaged_again.write_bytes(bytes(damaged))
    os.replace(damaged_again, path)  # the damaged bytes back, its hash gone with the first removal
    with caplog.at_level("WARNING", logger="eventpose.data.shards"):
        assert prepare_shards(items, ShardSpec(), shards_dir=tmp_path) == [path]
    lines = [r.getMessage() for r in caplog.records if "damaged shard" in r.getMessage()]
    assert len(lines) == 1 and str(path) in lines[0] and "building it again" in lines[0], lines
    assert path.read_bytes() == good  # rebuilt, not used
    caplog.clear()
    assert prepare_shards(items, ShardSpec(), shards_dir=tmp_path) == [path] and not caplog.records


def test_a_shard_with_bytes_changed_and_its_hash_kept_is_rebuilt(tiny_sequence, tmp_path, caplog):
    windows = sequence_windows(tiny_sequence)
    [path] = prepare_shards([(tiny_sequence, windows)], ShardSpec(), shards_dir=tmp_path)
    good = path.read_bytes()
    with open(path, "r+b") as f:
        f.seek(len(good) // 2)
        f.write(b"\xab" * 64)
    with caplog.at_level("WARNING", logger="eventpose.data.shards"):
        prepare_shards([(tiny_sequence, windows)], ShardSpec(), shards_dir=tmp_path)
    assert "does not match the hash" in caplog.text and path.read_bytes() == good


def test_a_failed_preparation_leaves_nothing_behind(tiny_sequence, tmp_path, monkeypatch):
    def broken(*args):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(shards, "_fill", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        prepare_shards([(tiny_sequence, sequence_windows(tiny_sequence))], ShardSpec(), shards_dir=tmp_path)
    assert os.listdir(tmp_path) == []


def test_a_shard_that_does_not_fit_the_windows_is_refused(tiny_sequence, tmp_path):
    windows = sequence_windows(tiny_sequence)
    [path] = prepare_shards([(tiny_sequence, windows)], ShardSpec("counts"), shards_dir=tmp_path)
    with pytest.raises(ValueError, match="holds float32"):
        EventWindowDataset(tiny_sequence, windows, shard=path)  # polarity wants uint8 codes
    with pytest.raises(ValueError, match="holds float32"):
        EventWindowDataset(tiny_sequence, windows.take(slice(2, None)), shard=path, representation="counts")


def test_a_dataset_travels_to_a_worker_without_its_map(tiny_sequence, tmp_path):
    seq = make_sequence(width=240, height=180)
    windows = sequence_windows(seq)
    [path] = prepare_shards([(seq, windows)], ShardSpec(), shards_dir=tmp_path)
    ds = EventWindowDataset(seq, windows, shard=path)
    ds.images([0])
    copy = pickle.loads(pickle.dumps(ds))
    assert copy._store is None and torch.equal(copy.images([1, 2]), ds.images([1, 2]))
    assert len(pickle.dumps(ds)) < os.path.getsize(path) / 2  # the events travel (small here), the images not


def _kept_bytes(sequences, windows, paths) -> int:
    """numpy/torch bytes still allocated after building a dataset of each sequence and reading
    one batch from each."""
    tracemalloc.start()
    try:
        datasets = [EventWindowDataset(s, w, shard=p) for s, w, p in zip(sequences, windows, paths)]
        for ds in datasets:
            ds.images(np.arange(0, len(ds), 4))
        return tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()


def test_the_memory_of_a_process_does_not_grow_with_the_sequences(tmp_path):
    sequences = [make_sequence(width=240, height=180, events_per_window=20, seed=i) for i in range(12)]
    windows = [sequence_windows(s) for s in sequences]
    paths = prepare_shards(list(zip(sequences, windows)), ShardSpec(), shards_dir=tmp_path)
    image_bytes = 40 * 180 * 240  # one sequence's uint8 codes: 1.7 MB
    few, many = _kept_bytes(sequences[:2], windows[:2], paths[:2]), _kept_bytes(sequences, windows, paths)
    # a few kB of labels per sequence, never its images
    assert many - few < image_bytes / 10, (few, many)
    # the in-memory cache the shards replace does grow by the images: the measure can fail
    cached = _kept_bytes(sequences, windows, [None] * len(sequences))
    assert cached - many > 10 * image_bytes, (cached, many)


@pytest.mark.parametrize("extra", [(), ("data.representation=\"voxel\"", "data.fraction=0.5"),
                                   ("data.augment={drop_max=0.3}",)], ids=["paper", "voxel-half", "augmented"])
def test_training_from_shards_is_training_from_events(tiny_sequence, tmp_path, extra):
    settings = ("optim.epochs=2", *extra)
    train(tiny_config(*settings), [tiny_sequence], tmp_path / "events", progress=False)
    train(tiny_config(*settings, "data.shards=true", f"data.shards_dir=\"{tmp_path / 'shards'}\""), [tiny_sequence],
          tmp_path / "shards-run", progress=False)
    assert len(list((tmp_path / "shards").glob("*.npy"))) == (2 if "data.fraction=0.5" in extra else 1)
    rows = [list(csv.DictReader(open(tmp_path / run / "metrics.csv"))) for run in ("events", "shards-run")]
    for a, b in zip(*rows):
        for key in ("train_loss", "val_median_position_m", "val_median_orientation_deg"):
            assert a[key] == b[key], key  # bit for bit


def test_shard_images_reads_codes_as_the_paper_image():
    codes = np.array([[[0, 1, 2]], [[2, 2, 1]]], dtype=np.uint8)
    assert shard_images(codes, [1, 0]).tolist() == [[[[1.0, 1.0, 0.5]]], [[[0.0, 0.5, 1.0]]]]


def test_cli_prepare_then_reuse(tiny_sequence, tmp_path, capsys):
    folder = write_sequence(tmp_path / "seq", tiny_sequence)
    args = ["prepare", "--data", str(folder), "--shards-dir", str(tmp_path / "s"), "--no-progress", "--jobs", "2"]
    assert main(args) == 0
    assert "1 shards ready for 1 sequences" in capsys.readouterr().out
    [name] = [p.name for p in (tmp_path / "s").glob("*.npy")]
    before = os.stat(tmp_path / "s" / name).st_mtime_ns
    assert main(args + ["data.fraction=0.5"]) == 0  # training reads half windows, validation whole ones
    assert "2 shards ready" in capsys.readouterr().out
    assert os.stat(tmp_path / "s" / name).st_mtime_ns == before
    assert main(args[:-1] + ["0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("eventpose: error:") and err.count("\n") == 1


def test_evaluation_reads_the_shards_training_prepared_and_scores_the_same(tiny_sequence, tmp_path, monkeypatch):
    from eventpose.data import datasets as data
    from eventpose.evaluation.evaluate import evaluate_checkpoint
    from eventpose.runs.checkpoint import load_checkpoint

    shards_dir = tmp_path / "shards"
    train(tiny_config("optim.epochs=1", "data.shards=true", f"data.shards_dir=\"{shards_dir}\""), [tiny_sequence],
          tmp_path / "run", progress=False)
    ckpt = load_checkpoint(tmp_path / "run")
    opened = []
    monkeypatch.setattr(data, "open_shard", lambda path, *a, **kw: opened.append(path) or open_shard(path, *a, **kw))
    kw = dict(fractions=(0.5, 1.0), floors=False, time_inference_repeats=1)
    with_shards = evaluate_checkpoint(ckpt, [tiny_sequence], **kw).results.to_dict()
    assert opened and set(opened) == set(shards_dir.glob("*.npy"))  # whole windows from the shard; halves from events
    for path in shards_dir.iterdir():
        path.unlink()
    without = evaluate_checkpoint(ckpt, [tiny_sequence], **kw).results.to_dict()
    for key in ("sequences", "robustness"):
        assert with_shards[key] == without[key]


def test_a_worker_that_fails_fails_the_preparation(tmp_path, monkeypatch):
    monkeypatch.setattr(shards, "CHUNK_BYTES", 1000)
    calls = []
    real = shards._fill

    def sometimes(events, windows, shape, spec):
        calls.append(1)
        if len(calls) == 3:  # in a forked worker: its own count
            raise RuntimeError("worker failed")
        return real(events, windows, shape, spec)

    monkeypatch.setattr(shards, "_fill", sometimes)
    with pytest.raises(RuntimeError, match="worker failed"):
        prepare_shards([(make_sequence(seed=5), sequence_windows(make_sequence(seed=5)))], ShardSpec("counts"),
                       shards_dir=tmp_path, jobs=2)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("content", ["pickle", "cut", "text", "npz"])
def test_a_file_that_is_no_shard_is_one_line_naming_it_without_numpys_advice(tmp_path, content):
    from conftest import expect_input_error

    path = tmp_path / "shard.npy"
    if content == "pickle":  # an .npy of Python objects: numpy would advise allow_pickle=True
        np.save(path, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    elif content == "cut":
        np.save(path, np.zeros((4, 18, 24), np.uint8))
        path.write_bytes(path.read_bytes()[:40])
    elif content == "text":
        path.write_text("0.1 2 3 1\n")
    else:
        with open(path, "wb") as f:
            np.savez(f, a=np.zeros(3))
    text = expect_input_error(lambda: open_shard(path), str(path), "shard", "delete it: it is prepared again")
    assert "allow_pickle" not in text


@pytest.mark.parametrize("damage", ["header", "shape", "pickle"])
def test_a_shard_that_open_shard_refuses_is_rebuilt_not_reported(tiny_sequence, tmp_path, caplog, damage):
    """A shard whose recorded hash matches but that does not open (an unreadable header, rows
    of another shape, Python objects): prepare_shards removes it and builds it again from the
    events with one warning naming it (it was an InputError at the training's first batch,
    "delete it: it is prepared again"); existing_shard does not offer it."""
    windows = sequence_windows(tiny_sequence)
    items = [(tiny_sequence, windows)]
    [path] = prepare_shards(items, ShardSpec(), shards_dir=tmp_path)
    good = path.read_bytes()

    def spoil():
        if damage == "header":
            path.write_bytes(good[:40])
        elif damage == "shape":
            np.save(path, np.zeros((len(windows), 3, 3), np.uint8))
        else:
            np.save(path, np.array([{"x": 1}], dtype=object), allow_pickle=True)
        shards._record_hash(path)  # a hash that vouches for the damaged bytes

    spoil()
    with caplog.at_level("WARNING", logger="eventpose.data.shards"):
        assert existing_shard(tiny_sequence, windows, ShardSpec(), tmp_path) is None
    assert f"{path}: a damaged shard" in caplog.text and "not used" in caplog.text
    spoil()
    caplog.clear()
    with caplog.at_level("WARNING", logger="eventpose.data.shards"):
        assert prepare_shards(items, ShardSpec(), shards_dir=tmp_path) == [path]
    lines = [r.getMessage() for r in caplog.records if "damaged shard" in r.getMessage()]
    assert len(lines) == 1 and lines[0].startswith(f"{path}: ") and "building it again" in lines[0], lines
    assert "delete it" not in lines[0] and "allow_pickle" not in lines[0]
    assert path.read_bytes() == good
    EventWindowDataset(tiny_sequence, windows, shard=path)  # opens
