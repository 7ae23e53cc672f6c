"""Checkpoints: what is refused (code to run, missing keys, weights of another shape) is one line."""

import dataclasses
import os

import pytest
import torch
from conftest import expect_input_error as expect

from eventpose.config import TrainConfig, load_config
from eventpose.models import create_model
from eventpose.runs.checkpoint import (
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from eventpose.runs.records import Checkpoint, SequenceEntry

TINY = dict(input_size=[18, 24], channels=[8, 8, 16], feature_dim=64, num_rows=8, hidden_size=16, fc_dim=32)


def tiny_state():
    model = create_model("splstm-compact", **TINY)
    return {"model_args": model.model_args, "model_state": model.state_dict(), "config": load_config().to_dict(),
            "normalizer": {"kind": "identity"}, "sequences": [], "epoch": 0, "best_val": 1.0}


class RunsCode:
    def __reduce__(self):
        return (os.system, ("echo this should never run",))


def test_a_pickle_that_asks_to_run_code_is_refused_and_the_global_named(tmp_path, capfd):
    path = tmp_path / "evil.pt"
    torch.save({"format": "eventpose-checkpoint/1", "x": RunsCode()}, path)
    text = expect(lambda: load_checkpoint(path), str(path), "asks to run code", "refused", "system")
    assert "PyTorch 2.6" not in text and "weights_only` set to `False`" not in text
    assert "should never run" not in capfd.readouterr().out


def test_a_checkpoint_that_lacks_keys_is_one_line_naming_them(tmp_path):
    state = tiny_state()
    del state["normalizer"], state["sequences"]
    path = save_checkpoint(state, tmp_path / "old.pt")
    expect(lambda: load_checkpoint(path), str(path), "lacks", "normalizer, sequences")


def test_weights_that_do_not_fit_the_model_are_one_line_saying_what_differs(tmp_path):
    state = tiny_state()
    state["model_args"] = {**state["model_args"], "hidden_size": 32}  # the weights are of hidden_size 16
    path = save_checkpoint(state, tmp_path / "other.pt")
    ckpt = load_checkpoint(path)
    expect(lambda: model_from_checkpoint(ckpt), str(path), "weights do not fit its model splstm-compact",
           "of other shapes")
    state = tiny_state()
    state["model_state"] = {k: v for k, v in state["model_state"].items() if "lstm" not in k}
    ckpt = load_checkpoint(save_checkpoint(state, tmp_path / "cut.pt"))
    expect(lambda: model_from_checkpoint(ckpt), "missing")
    state = tiny_state()
    state["model_args"] = {**state["model_args"], "no_such_option": 3}
    ckpt = load_checkpoint(save_checkpoint(state, tmp_path / "args.pt"))
    expect(lambda: model_from_checkpoint(ckpt), "cannot be built")


def test_find_checkpoint_prefers_the_best_then_the_last_then_a_checkpoints_folder(tmp_path):
    from eventpose.runs.folder import find_checkpoint

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    expect(lambda: find_checkpoint(run), str(run), "not a run folder: no checkpoints/best.pt or checkpoints/last.pt")
    expect(lambda: load_checkpoint(run), str(run), "not a run folder")  # one rule for both
    expect(lambda: find_checkpoint(tmp_path / "nowhere"), "no such run folder or checkpoint")
    state = tiny_state()
    last = save_checkpoint({**state, "epoch": 2}, run / "checkpoints" / "last.pt")
    (run / "best.pt").write_bytes(last.read_bytes())  # a stray copy beside the checkpoints folder loses to it
    assert find_checkpoint(run) == (run, last)
    best = save_checkpoint({**state, "epoch": 1}, run / "checkpoints" / "best.pt")
    assert find_checkpoint(run) == (run, best)
    assert load_checkpoint(run).epoch == 1 and load_checkpoint(run).path == str(best)
    # the checkpoints folder itself, and a file (its run is the folder above checkpoints/)
    assert find_checkpoint(run / "checkpoints") == (run / "checkpoints", run / "checkpoints" / "best.pt")
    assert find_checkpoint(last) == (run, last)
    assert find_checkpoint(run / "best.pt") == (run, run / "best.pt")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "nowhere.pt")


def test_pipeline_from_checkpoint_rebuilds_what_was_saved(tmp_path):
    from eventpose.data.datasets import PoseNormalizer
    from eventpose.runs.checkpoint import Pipeline, pipeline_from_checkpoint

    torch.manual_seed(0)
    model = create_model("splstm-compact", **TINY, in_channels=2)
    config = load_config().to_dict()
    config["data"].update(representation="voxel", representation_options={"num_bins": 2})
    normalizer = PoseNormalizer((1.0, -2.0, 0.5), (0.1, 0.2, 0.3))
    state = {**tiny_state(), "model_args": model.model_args, "model_state": model.state_dict(), "config": config,
             "normalizer": normalizer.to_dict()}
    ckpt = load_checkpoint(save_checkpoint(state, tmp_path / "run" / "checkpoints" / "best.pt"))
    pipeline = pipeline_from_checkpoint(ckpt)
    assert isinstance(pipeline, Pipeline) and not pipeline.model.training
    assert pipeline.input_size == (18, 24) and pipeline.channels == 2  # config.data.channels unset: the model's
    assert pipeline.representation == "voxel" and pipeline.representation_options == {"num_bins": 2}
    assert pipeline.normalizer == normalizer and pipeline.config.data.representation == "voxel"
    x = torch.rand(3, 2, 18, 24)
    with torch.no_grad():
        torch.testing.assert_close(pipeline.model(x), model.eval()(x), rtol=0, atol=0)
    config["data"]["channels"] = 3  # the config's, when it says (images replicated to 3 channels)
    assert pipeline_from_checkpoint(dataclasses.replace(ckpt, config=TrainConfig.from_dict(config))).channels == 3
    expect(lambda: pipeline_from_checkpoint(ckpt, device="nosuch"), "not a torch device", "nosuch")


def test_the_sensor_a_checkpoint_takes_is_height_by_width_and_one_size():
    from eventpose.runs.checkpoint import checkpoint_sensor_shape

    def sized(*sizes, path=None):
        return Checkpoint(sequences=tuple(SequenceEntry(f"s{i}", width=w, height=h) for i, (w, h) in enumerate(sizes)),
                          path=path)

    assert checkpoint_sensor_shape(sized((346, 260), (346, 260))) == (260, 346)
    assert checkpoint_sensor_shape(Checkpoint(sequences=(SequenceEntry("older"),))) == (180, 240)  # DAVIS240C
    expect(lambda: checkpoint_sensor_shape(sized((346, 260), (240, 180), path="x.pt")),
           "x.pt", "different sensor sizes [(180, 240), (260, 346)]")


def flip_mid_tensor(path, num=64):
    """Flip ``num`` bytes in the middle of the largest tensor's record, where torch reads them
    without complaint (its zip records carry no checked CRC)."""
    import zipfile

    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    data = bytearray(path.read_bytes())
    name_len, extra_len = int.from_bytes(data[info.header_offset + 26:info.header_offset + 28], "little"), \
        int.from_bytes(data[info.header_offset + 28:info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len + info.file_size // 2 - num // 2
    data[start:start + num] = bytes(b ^ 0xFF for b in data[start:start + num])
    path.write_bytes(bytes(data))


def test_a_checkpoint_with_bytes_flipped_mid_file_is_one_line_naming_it(tmp_path):
    path = save_checkpoint(tiny_state(), tmp_path / "best.pt")
    assert load_checkpoint(path).model_state  # sound: loads, hash checked
    flip_mid_tensor(path)
    torch.load(path, weights_only=True)  # torch itself reads the damaged file without a word
    expect(lambda: load_checkpoint(path), str(path), "a damaged checkpoint", "does not match the hash")
    expect(lambda: load_checkpoint(tmp_path), str(path), "a damaged checkpoint")  # a run folder's too


def test_a_checkpoint_of_before_the_hash_still_loads(tmp_path):
    path = tmp_path / "old.pt"
    torch.save({"format": "eventpose-checkpoint/1", **tiny_state()}, path)
    assert "content_hash" not in torch.load(path, weights_only=True)
    ckpt = load_checkpoint(path)
    assert ckpt.model_name == "splstm-compact" and ckpt.best_val == 1.0


def test_the_hash_is_the_same_after_a_round_trip_of_every_kind_of_value(tmp_path):
    from eventpose.runs.checkpoint import state_digest

    state = {**tiny_state(), "rng_states": [torch.get_rng_state()], "metrics": {"a": float("inf"), "b": 1e-300},
             "extra": (torch.arange(3)[::2], torch.zeros(0), torch.ones(2, dtype=torch.bool), torch.ones(2, dtype=torch.bfloat16),
                       {1: "x"}, None, True, b"\x00")}
    path = save_checkpoint(state, tmp_path / "all.pt")
    loaded = torch.load(path, weights_only=False)
    assert loaded.pop("content_hash") == state_digest({"format": "eventpose-checkpoint/1", **state})
    load_checkpoint(path)


def test_every_command_that_loads_a_damaged_checkpoint_says_so_in_one_line(tmp_path, capsys):
    """evaluate, relocalize, export, train --init and train --resume all load through
    load_checkpoint: each refuses a flipped checkpoint with exit 2 and one line naming it."""
    from conftest import make_sequence

    from eventpose.cli import main
    from eventpose.io import write_sequence
    from eventpose.training.train import train

    tiny = ["model.options.input_size=[18, 24]", "model.options.channels=[8, 8, 16]", "model.options.feature_dim=64",
            "model.options.num_rows=8", "model.options.hidden_size=16", "model.options.fc_dim=32", "optim.epochs=1",
            "optim.batch_size=8"]
    seq = make_sequence(num_poses=41, seed=3)
    write_sequence(tmp_path / "tiny", seq)
    run = tmp_path / "run"
    train(load_config(None, tiny), [seq], run, progress=False)
    for name in ("best.pt", "last.pt"):
        flip_mid_tensor(run / "checkpoints" / name)
    data = str(tmp_path / "tiny")
    commands = {
        "best.pt": [["evaluate", str(run), "--fractions", "none", "--no-plots"],
                    ["relocalize", "--checkpoint", str(run), "--events", data, "--out", str(tmp_path / "p.txt")],
                    ["export", str(run), "--onnx", str(tmp_path / "m.onnx")],
                    ["train", "--data", data, "--out", str(tmp_path / "ft"), "--init", str(run / "checkpoints" / "best.pt"),
                     "--no-progress", *tiny]],
        "last.pt": [["train", "--data", data, "--out", str(run), "--resume", "--no-progress"]],
    }
    for name, argvs in commands.items():
        for argv in argvs:
            code = main(argv)
            err = [line for line in capsys.readouterr().err.splitlines() if "error" in line or "Traceback" in line]
            assert code == 2 and len(err) == 1 and err[0].startswith("eventpose: error: "), (argv[0], code, err)
            assert str(run / "checkpoints" / name) in err[0] and "a damaged checkpoint" in err[0], (argv[0], err)


@pytest.mark.parametrize("name,content,kind", [
    ("events.txt", b"24 18\n0.001 1 2 1\n0.002 3 4 0\n", "a text file"),
    ("raw.pkl", None, "a pickle, not torch.save's archive"),
    ("model.onnx", b"\x08\x07\x12\x07pytorch" + bytes(64), "an ONNX export (relocalize runs one"),
    ("arr.npy", None, "a numpy array file"),
    ("empty.pt", b"", "an empty file"),
])
def test_a_file_that_is_no_checkpoint_says_what_it_is_without_torchs_advice(tmp_path, name, content, kind):
    import pickle
    import warnings

    import numpy as np

    path = tmp_path / name
    if name == "raw.pkl":
        path.write_bytes(pickle.dumps({"a": 1}, protocol=4))
    elif name == "arr.npy":
        np.save(path, np.zeros(3))
    else:
        path.write_bytes(content)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch's "Detected pickle protocol 4" UserWarning leaked
        text = expect(lambda: load_checkpoint(path), str(path), f"not an eventpose checkpoint: {kind}")
    assert "weights_only" not in text and "PyTorch 2.6" not in text


def test_evaluate_on_an_onnx_file_is_one_line(tmp_path, capsys):
    from eventpose.cli import main

    path = tmp_path / "model.onnx"
    path.write_bytes(b"\x08\x07\x12\x07pytorch" + bytes(64))
    assert main(["evaluate", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"eventpose: error: {path}: not an eventpose checkpoint: an ONNX export (relocalize runs one; " \
                  "evaluate and export take a checkpoint or a run folder)\n"


def test_a_damaged_pickle_is_refused_without_torchs_advice(tmp_path):
    path = tmp_path / "junk.pt"
    path.write_bytes(b"\x80\x02" + bytes(range(200, 256)) * 4)
    text = expect(lambda: load_checkpoint(path), str(path), "not an eventpose checkpoint")
    assert "weights_only" not in text


ENTRY = {"name": "seq", "path": "/data/seq", "width": 24, "height": 18, "window_s": 0.005, "split_seed": 0,
         "split": {"kind": "random", "train": [0, 1], "val": [2], "test": [3], "num_windows": 4}}


@pytest.mark.parametrize("change,parts", [
    ({"normalizer": [0.0, 1.0]}, ["normalizer is not a dict", "normalizer: list"]),
    ({"normalizer": {"position_mean": "abc", "position_std": [1, 1, 1]}}, ["position_mean is not three finite"]),
    ({"normalizer": {"position_mean": [0, 0, 0], "position_std": [1, 0, 1]}}, ["position_std is not three positive"]),
    ({"sequences": [{**ENTRY, "width": "24"}]}, ["sequence entry 'seq' has a width", "width: '24'"]),
    ({"sequences": [{**ENTRY, "window_s": -1.0}]}, ["has a window_s", "window_s: -1.0"]),
    ({"sequences": [{**ENTRY, "name": 7}]}, ["sequence entry 7 has a name"]),
    ({"sequences": [{**ENTRY, "split": "random"}]}, ["has a split of the wrong type", "split: 'random'"]),
    ({"sequences": [{**ENTRY, "split": {**ENTRY["split"], "train": "abc"}}]}, ["a split that is not a kind and train"]),
    ({"sequences": [{**ENTRY, "split": {**ENTRY["split"], "train": ["a"]}}]}, ["a split it cannot read: ValueError"]),
    ({"config": "paper"}, ["config is not a table", "config: str"]),
])
def test_a_record_of_the_wrong_type_is_one_line_at_load_naming_the_field(tmp_path, change, parts):
    state = {**tiny_state(), "sequences": [ENTRY], **change}
    path = save_checkpoint(state, tmp_path / "odd.pt")
    expect(lambda: load_checkpoint(path), str(path), *parts)


def test_evaluate_relocalize_and_export_refuse_a_normalizer_of_the_wrong_type_in_one_line(tmp_path, capsys):
    from eventpose.cli import main

    path = save_checkpoint({**tiny_state(), "sequences": [ENTRY], "normalizer": "identity"}, tmp_path / "odd.pt")
    events = tmp_path / "events.txt"
    events.write_text("24 18\n0.001 1 2 1\n")
    for argv in (["evaluate", str(path)], ["export", str(path), "--out", str(tmp_path / "m.onnx")],
                 ["relocalize", "--checkpoint", str(path), "--events", str(events), "--out", str(tmp_path / "p.txt")]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err == f"eventpose: error: {path}: a checkpoint whose normalizer is not a dict of position_mean and " \
                      "position_std (normalizer: str)\n", argv


def test_a_checkpoint_write_that_finds_no_room_is_one_line_and_keeps_the_old_one(tmp_path, monkeypatch):
    """torch.save's own RuntimeError (inline_container.cc, "unexpected pos") after its file's
    OSError: a NoSpaceError naming the checkpoint, the previous one intact and loadable."""
    import errno

    from eventpose.atomic import NoSpaceError

    path = tmp_path / "last.pt"
    save_checkpoint(tiny_state(), path)
    before = path.read_bytes()

    def full(obj, f):
        f.write(b"PK\x03\x04 the start of a zip")
        try:
            f.write(bytes(1))
            raise OSError(errno.ENOSPC, "No space left on device")  # what the file object raises
        except OSError:
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 0") from None

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(NoSpaceError, match=f"^no space left on device while writing {path}$"):
        save_checkpoint(tiny_state(), path)
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["last.pt"]
    monkeypatch.undo()
    assert load_checkpoint(path).epoch == 0


@pytest.mark.slow
def test_a_checkpoint_past_ulimit_f_in_a_process(tmp_path):
    """A real file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored as the CLI does): torch writes to a
    file object whose EFBIG reaches atomic_path; the old checkpoint stays."""
    import subprocess
    import sys

    path = tmp_path / "last.pt"
    save_checkpoint(tiny_state(), path)
    before = path.read_bytes()
    script = ("import resource, signal, torch\n"
              "from eventpose.atomic import NoSpaceError\n"
              "from eventpose.runs.checkpoint import save_checkpoint\n"
              "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
              "resource.setrlimit(resource.RLIMIT_FSIZE, (65536, resource.RLIM_INFINITY))\n"
              "try:\n"
              f"    save_checkpoint({{'model_state': {{'w': torch.zeros(100_000)}}}}, {str(path)!r})\n"
              "except NoSpaceError as err:\n"
              "    print(err)\n")
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert p.returncode == 0 and p.stdout.startswith(f"no space left on device while writing {path} (file too large"), p
    assert path.read_bytes() == before
