import csv
import json

import numpy as np
import pytest
import torch

from eventpose.config import load_config
from eventpose.errors import InputError
from eventpose.runs.checkpoint import load_checkpoint, model_from_checkpoint
from eventpose.training.train import train

TINY = ["model.options.input_size=[18, 24]", "model.options.channels=[8, 8, 16]", "model.options.feature_dim=64",
        "model.options.num_rows=8", "model.options.hidden_size=16", "model.options.fc_dim=32",
        "optim.batch_size=8", "optim.lr=3e-3"]


def tiny_config(*extra):
    return load_config(None, TINY + list(extra))


def test_run_folder_and_checkpoint(tiny_sequence, tmp_path):
    result = train(tiny_config("optim.epochs=2"), [tiny_sequence], tmp_path / "run", progress=False)
    run = tmp_path / "run"
    for name in ("config.toml", "split.json", "metrics.csv", "checkpoints/last.pt", "checkpoints/best.pt"):
        assert (run / name).exists(), name
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert float(rows[-1]["val_median_position_m"]) >= 0
    split = json.loads((run / "split.json").read_text())["sequences"][0]["split"]
    assert split["kind"] == "random" and len(split["test"]) == 12  # 30 % of 40 windows
    ckpt = load_checkpoint(run)  # weights_only=True inside
    assert ckpt.epoch in (1, 2) and ckpt.model_name == "splstm-compact"
    model = model_from_checkpoint(ckpt)
    assert model(torch.zeros(1, 1, 18, 24)).shape == (1, 7)
    assert result["epoch"] == 2


def test_training_lowers_the_loss(tiny_sequence, tmp_path):
    train(tiny_config("optim.epochs=6", "model.options.dropout=0.0"), [tiny_sequence], tmp_path / "r", progress=False)
    rows = list(csv.DictReader(open(tmp_path / "r" / "metrics.csv")))
    assert float(rows[-1]["train_loss"]) < 0.85 * float(rows[0]["train_loss"])


def test_resume_matches_an_uninterrupted_run(tiny_sequence, tmp_path):
    train(tiny_config("optim.epochs=3"), [tiny_sequence], tmp_path / "full", progress=False)
    # the same run, stopped after one epoch and resumed: the checkpoint says 3 epochs in all
    cfg = tiny_config("optim.epochs=3")
    with pytest.raises(_Stop):
        train(cfg, [tiny_sequence], tmp_path / "part", progress=False, on_epoch=_stop_after(1))
    train(tiny_config("optim.epochs=3"), [tiny_sequence], tmp_path / "part", resume=True, progress=False)
    a = load_checkpoint(tmp_path / "full" / "checkpoints" / "last.pt").model_state
    b = load_checkpoint(tmp_path / "part" / "checkpoints" / "last.pt").model_state
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    rows = list(csv.DictReader(open(tmp_path / "part" / "metrics.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]


class _Stop(Exception):
    """Raised from on_epoch: the run dies after a checkpoint, as a killed one would."""


def _stop_after(n):
    def on_epoch(row):
        if row["epoch"] >= n:
            raise _Stop

    return on_epoch


def test_init_from_other_weights_and_novel_split(tiny_sequence, tmp_path):
    train(tiny_config("optim.epochs=1"), [tiny_sequence], tmp_path / "a", progress=False)
    result = train(tiny_config("optim.epochs=1", "split=\"novel\""), [tiny_sequence], tmp_path / "b",
                   init=tmp_path / "a" / "checkpoints" / "last.pt", progress=False)
    split = json.loads((tmp_path / "b" / "split.json").read_text())["sequences"][0]["split"]
    assert split["kind"] == "novel" and min(split["test"]) > max(split["train"] + split["val"])
    assert result["epoch"] == 1


def test_resume_without_a_run_is_an_input_error(tiny_sequence, tmp_path):
    with pytest.raises(InputError, match="no checkpoint"):
        train(tiny_config(), [tiny_sequence], tmp_path / "none", resume=True, progress=False)


def test_bad_config_value_names_the_key():
    with pytest.raises(InputError, match="optim.epochs"):
        load_config(None, ["optim.epochs=\"many\""])
    with pytest.raises(InputError, match="unknown config key"):
        load_config(None, ["optim.speed=3"])


def test_batch_count_matches_the_batches_and_skips_a_tail_of_one():
    from eventpose.training.batches import StepBatches, global_batches, num_batches

    class Sized:
        def __init__(self, n):
            self.n = n

        def __len__(self):
            return self.n

    for n in (1, 2, 5, 32, 33, 34, 65):
        for batch_size in (1, 2, 4, 32):
            batches = global_batches(n, batch_size, np.random.default_rng(0))
            assert len(batches) == num_batches(n, batch_size)
            sizes = [len(b) for b in batches]
            assert 1 not in sizes or batch_size == 1 or n == 1
    # two datasets share batches; every sample appears at most once per epoch
    steps = StepBatches([Sized(5), Sized(7)], seed=0)
    batches = [steps.parts(b) for b in global_batches(len(steps), 4, np.random.default_rng(1))]
    seen = [(i, int(p)) for b in batches for i, pos in b for p in pos]
    assert len(seen) == len(set(seen)) == 12


# ------------------------------------------------------------------ kills, resumes, run folders
def _die_at_write(monkeypatch, name, epoch):
    """Make the checkpoint writer die while it writes ``name`` (last.pt or best.pt) at ``epoch``,
    after the temporary file was written and before it replaces the old one, as a kill would."""
    import eventpose.training.train as train_module

    real = train_module.save_checkpoint

    def save(state, path):
        if path.name == name and state.epoch == epoch:
            raise _Stop
        return real(state, path)

    monkeypatch.setattr(train_module, "save_checkpoint", save)


def test_a_kill_while_best_is_written_keeps_the_best_model(tiny_sequence, tmp_path, monkeypatch):
    train(tiny_config("optim.epochs=2"), [tiny_sequence], tmp_path / "full", progress=False)
    best_full = load_checkpoint(tmp_path / "full" / "checkpoints" / "best.pt")
    for name in ("best.pt", "last.pt"):
        run = tmp_path / name
        with monkeypatch.context() as m:
            _die_at_write(m, name, best_full.epoch)  # at the epoch whose model is the best
            with pytest.raises(_Stop):
                train(tiny_config("optim.epochs=2"), [tiny_sequence], run, progress=False)
        train(tiny_config("optim.epochs=2"), [tiny_sequence], run, resume=True, progress=False)
        best = load_checkpoint(run / "checkpoints" / "best.pt")
        assert best.epoch == best_full.epoch and best.best_val == best_full.best_val
        for k, v in best_full.model_state.items():
            torch.testing.assert_close(best.model_state[k], v, rtol=0, atol=0)


def test_resume_restores_a_best_checkpoint_that_last_records_but_that_is_missing(tiny_sequence, tmp_path):
    run = tmp_path / "run"
    train(tiny_config("optim.epochs=1"), [tiny_sequence], run, progress=False)
    last = load_checkpoint(run / "checkpoints" / "last.pt")
    (run / "checkpoints" / "best.pt").unlink()  # as an older eventpose killed while writing it left it
    result = train(tiny_config("optim.epochs=1"), [tiny_sequence], run, resume=True, progress=False)
    assert result["epoch"] == 1 and result["changes"] == []  # nothing left to train
    best = load_checkpoint(run / "checkpoints" / "best.pt")
    assert best.epoch == 1 and best.best_val == last.best_val
    for k, v in last.model_state.items():
        torch.testing.assert_close(best.model_state[k], v, rtol=0, atol=0)


def test_cli_resume_keeps_the_recorded_settings_and_says_what_it_changed(tiny_sequence, tmp_path, capsys):
    from eventpose.cli import main
    from eventpose.io import write_sequence

    seq = write_sequence(tmp_path / "tiny", tiny_sequence)
    run = tmp_path / "run"
    base = ["train", "--data", str(seq), "--out", str(run), "--no-progress", "--no-cache"]
    assert main(base + TINY + ["--epochs", "1"]) == 0
    before = (run / "checkpoints" / "last.pt").read_bytes()
    capsys.readouterr()
    assert main(base + ["--resume"]) == 0  # no --epochs: the run's own 1, not the default 30
    assert (run / "checkpoints" / "last.pt").read_bytes() == before
    assert "resumed with" not in capsys.readouterr().err
    assert main(base + ["--resume", "--epochs", "2"]) == 0
    assert "resumed with optim.epochs 1 -> 2" in capsys.readouterr().err
    assert load_checkpoint(run / "checkpoints" / "last.pt").epoch == 2
    assert [int(r["epoch"]) for r in csv.DictReader(open(run / "metrics.csv"))] == [1, 2]
    assert main(base + ["--resume", "--lr", "0.5"]) == 2  # not a setting a resumed run may change
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "keeps its recorded settings" in err[0] and "optim.lr 0.003 -> 0.5" in err[0], err
    assert main(base + ["--resume", "--epochs", "1"]) == 2
    assert "finished 2 epochs already" in capsys.readouterr().err


def test_an_existing_run_is_never_overwritten_without_resume_or_force(tiny_sequence, tmp_path):
    run = tmp_path / "run"
    train(tiny_config("optim.epochs=2"), [tiny_sequence], run, progress=False)
    (run / "eval").mkdir()
    (run / "eval" / "table.md").write_text("old model's table\n")
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(InputError, match="holds a run already.*--force"):
        train(tiny_config("optim.epochs=1", "seed=5"), [tiny_sequence], run, progress=False)
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    train(tiny_config("optim.epochs=1", "seed=5"), [tiny_sequence], run, progress=False, force=True)
    assert [int(r["epoch"]) for r in csv.DictReader(open(run / "metrics.csv"))] == [1]
    assert load_checkpoint(run / "checkpoints" / "best.pt").config.seed == 5
    assert not (run / "eval").exists()  # the old model's evaluation went with it
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="is a file, not a run folder"):
        train(tiny_config("optim.epochs=1"), [tiny_sequence], tmp_path / "file", progress=False)


def test_a_run_folder_is_locked_while_a_training_writes_it(tiny_sequence, tmp_path):
    import os
    import socket

    from eventpose.runs.folder import LOCK_NAME, locked_run

    run = tmp_path / "run"
    with locked_run(run):
        text = (run / LOCK_NAME).read_text()
        assert text == f"pid {os.getpid()} on {socket.gethostname()}\n"
        with pytest.raises(InputError) as err:
            train(tiny_config("optim.epochs=1"), [tiny_sequence], run, progress=False)
        assert "in use by another training" in str(err.value) and f"pid {os.getpid()}" in str(err.value)
        assert not (run / "config.toml").exists()
    assert not (run / LOCK_NAME).exists()
    # a lock left by a killed training (its process is gone, so is its flock) is taken over
    (run / LOCK_NAME).write_text("pid 999999999 on elsewhere\n")
    train(tiny_config("optim.epochs=1"), [tiny_sequence], run, progress=False)
    assert not (run / LOCK_NAME).exists()


def test_split_seed_is_separate_from_the_model_seed():
    from eventpose.training.train import run_split

    a = run_split(tiny_config("seed=0", "split_seed=5"), 100)
    b = run_split(tiny_config("seed=7", "split_seed=5"), 100)
    c = run_split(tiny_config("seed=0", "split_seed=6"), 100)
    for part in ("train", "val", "test"):
        np.testing.assert_array_equal(getattr(a, part), getattr(b, part))
    assert not np.array_equal(a.test, c.test)
    # the sequence's position in the run still gives each sequence its own draw
    assert not np.array_equal(run_split(tiny_config("split_seed=5"), 100, 1).test, a.test)


def test_train_stride_and_max_images_are_applied_and_recorded(tiny_sequence, tmp_path):
    from eventpose.data.datasets import PoseNormalizer
    from eventpose.data.splits import thin_training
    from eventpose.data.windows import sequence_windows
    from eventpose.training.train import build_model, prepare_data, run_split

    cfg = tiny_config("optim.epochs=1", "split_seed=2", "data.train_stride=2", "data.max_train_images=10")
    train(cfg, [tiny_sequence], tmp_path / "run", progress=False)
    entry = json.loads((tmp_path / "run" / "split.json").read_text())["sequences"][0]
    split = entry["split"]
    full = run_split(tiny_config("split_seed=2"), 40)
    assert entry["split_seed"] == 2 and split["num_windows"] == 40
    assert split["train_stride"] == 2 and split["max_train_images"] == 10
    assert split["train"] == thin_training(full.train, stride=2, max_images=10).tolist()
    assert len(split["train"]) == 10 and np.isin(split["train"], full.train[::2]).all()
    assert split["val"] == full.val.tolist() and split["test"] == full.test.tolist()
    ckpt = load_checkpoint(tmp_path / "run")
    assert ckpt.sequences[0].split.to_dict() == split and ckpt.config.split_seed == 2
    # the model trained on exactly those windows, and the normaliser was fitted on them
    data = prepare_data(cfg, [tiny_sequence], build_model(cfg, 1))
    np.testing.assert_array_equal(data.train[0].indices, split["train"])
    windows = sequence_windows(tiny_sequence)
    expected = PoseNormalizer.fit(tiny_sequence.poses.as_array()[windows.label_index[split["train"]]])
    assert ckpt.normalizer == expected.to_dict()


def test_cli_train_split_and_thinning_flags(tiny_sequence, tmp_path, capsys):
    from eventpose.cli import main
    from eventpose.io import write_sequence

    folder = write_sequence(tmp_path / "tiny", tiny_sequence)
    args = ["train", "--data", str(folder), "--out", str(tmp_path / "run"), "--epochs", "1", "--no-progress",
            "--seed", "3", "--split-seed", "4", "--train-stride", "3", "--max-train-images", "5", *TINY]
    assert main(args) == 0
    ckpt = load_checkpoint(tmp_path / "run")
    assert (ckpt.config.seed, ckpt.config.split_seed) == (3, 4)
    split = ckpt.sequences[0].split.to_dict()
    assert (split["train_stride"], split["max_train_images"], len(split["train"])) == (3, 5, 5)
    assert main(args[:-len(TINY)] + ["--train-stride", "0", "--out", str(tmp_path / "bad"), *TINY]) == 2
    assert "--train-stride must be a positive integer (at most 2147483647), got 0" in capsys.readouterr().err


def test_the_novel_recipe_loads_and_trains_with_its_augmentations(tiny_sequence, tmp_path, capsys):
    from eventpose.cli import main
    from eventpose.io import write_sequence
    config = load_config("novel", TINY + ["optim.epochs=1", "data.train_stride=2"])
    assert config.split == "novel" and config.data.augment["drop_max"] > 0
    result = train(config, [tiny_sequence], tmp_path / "lib", progress=False)
    assert np.isfinite(result["train_loss"])
    # `train --split novel` without --config takes it, and the run records it
    folder = write_sequence(tmp_path / "tiny", tiny_sequence)
    assert main(["train", "--data", str(folder), "--split", "novel", "--out", str(tmp_path / "cli"), "--epochs", "1",
                 "--train-stride", "2", "--no-progress", *TINY]) == 0
    assert "novel.toml" in capsys.readouterr().err
    recorded = load_checkpoint(tmp_path / "cli").config.to_dict()
    assert recorded["split"] == "novel" and recorded["data"]["augment"] == config.data.augment
    assert "[data.augment]" in (tmp_path / "cli" / "config.toml").read_text()


def test_train_picks_the_points_recipes_for_a_point_model(tiny_sequence, tmp_path, capsys):
    from eventpose.cli import main
    from eventpose.io import write_sequence

    folder = write_sequence(tmp_path / "tiny", tiny_sequence)
    small = ["--epochs", "1", "--no-progress", "data.representation_options.num_points=256",
             "model.options.num_points=256", "optim.batch_size=8"]
    for split, recipe in (("novel", "points-novel.toml"), ("random", "points.toml")):
        run = tmp_path / split
        assert main(["train", "--data", str(folder), "--split", split, "--model", "pep-tiny", "--out", str(run),
                     *small]) == 0
        assert f"training with {recipe}" in capsys.readouterr().err
        recorded = load_checkpoint(run).config.to_dict()
        assert (recorded["model"]["name"], recorded["split"]) == ("pep-tiny", split)
        assert recorded["data"]["representation"] == "points"
    # an image model on the random split takes the random recipe, as reproduce does
    assert main(["train", "--data", str(folder), "--out", str(tmp_path / "image"), "--epochs", "1", "--no-progress",
                 *TINY]) == 0
    assert "training with random.toml" in capsys.readouterr().err


@pytest.mark.slow
def test_the_cuda_generators_are_saved_and_restored_beside_the_cpus(tiny_sequence, tmp_path, monkeypatch):
    """A run on a CUDA machine records each GPU's generator state in its checkpoints, and a
    resume puts it back (dropout on a GPU draws from it): torch.cuda stubbed, the run on the CPU."""
    stub = [torch.arange(16, dtype=torch.uint8), torch.arange(16, 32, dtype=torch.uint8)]
    restored, seeded = [], []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "get_rng_state_all", lambda: [s.clone() for s in stub])
    monkeypatch.setattr(torch.cuda, "set_rng_state", lambda state, device: restored.append((device, state.tolist())))
    monkeypatch.setattr(torch.cuda, "manual_seed_all", seeded.append)
    with pytest.raises(_Stop):
        train(tiny_config("optim.epochs=2"), [tiny_sequence], tmp_path / "run", progress=False,
              on_epoch=_stop_after(1))
    ckpt = load_checkpoint(tmp_path / "run")
    assert [[s.tolist() for s in gpus] for gpus in ckpt.cuda_rng_states] == [[s.tolist() for s in stub]]
    seeded.clear()
    train(tiny_config("optim.epochs=2"), [tiny_sequence], tmp_path / "run", resume=True, progress=False)
    # torch.manual_seed(config.seed) seeds the GPUs too (0); the recorded states then replace that
    assert restored == [(0, stub[0].tolist()), (1, stub[1].tolist())] and set(seeded) == {0}
    # GPU generators that do not fit the GPUs here (or none recorded: an older file, a CPU run): a fresh stream
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    restored.clear()
    seeded.clear()
    train(tiny_config("optim.epochs=3"), [tiny_sequence], tmp_path / "run", resume=True, progress=False)
    assert restored == [] and seeded[0] == 0 and len(seeded) == 2 and seeded[1] != 0


@pytest.mark.parametrize("validation", ["matched", "matched-speed"])
def test_a_matched_validation_is_chosen_from_the_labels_and_recorded(tiny_sequence, tmp_path, validation):
    """``data.validation = "matched"`` (or ``"matched-speed"``) on a novel split: the run's split
    is the one make_split chooses from the windows' label poses (and their times, the windows'
    ends), recorded in split.json and the checkpoint; the gaps around the block train nowhere."""
    from eventpose.data.splits import make_split
    from eventpose.data.windows import sequence_windows, window_labels

    cfg = tiny_config("optim.epochs=1", 'split="novel"', f'data.validation="{validation}"', "data.val_fraction=0.2")
    train(cfg, [tiny_sequence], tmp_path / "run", progress=False)
    split = json.loads((tmp_path / "run" / "split.json").read_text())["sequences"][0]["split"]
    windows = sequence_windows(tiny_sequence)
    expected = make_split(len(windows), "novel", val_fraction=0.2, validation=validation,
                          poses=window_labels(windows, tiny_sequence.poses).as_array(), times=windows.t_end)
    assert split["validation"] == validation and split == expected.to_dict()
    assert len(split["train"]) + len(split["val"]) < round(0.7 * len(windows))  # the gaps
    assert load_checkpoint(tmp_path / "run").sequences[0].split.validation == validation


def _full_disk_at_the_first_save(monkeypatch):
    import errno

    from eventpose.training import train as train_module

    real = train_module.save_checkpoint

    def full(ckpt, path):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(train_module, "save_checkpoint", full)
    return lambda: monkeypatch.setattr(train_module, "save_checkpoint", real)


@pytest.mark.parametrize("failure", ["seed", "lr", "disk"])
@pytest.mark.parametrize("folder_before", [False, True])
def test_a_start_that_fails_before_its_first_checkpoint_leaves_no_run(tiny_sequence, tmp_path, monkeypatch,
                                                                       failure, folder_before):
    """A run folder is a resumable run or absent: what a failed start wrote goes (the folder too
    when the start made it), so a new train into it works and --resume says there is no run."""
    out = tmp_path / "run"
    if folder_before:
        out.mkdir()
        (out / "notes.txt").write_text("mine\n")  # the user's own file stays
    settings = {"seed": ["seed=100000000000000000000000"], "lr": ["optim.lr=1e308"], "disk": []}[failure]
    restore = _full_disk_at_the_first_save(monkeypatch) if failure == "disk" else lambda: None
    with pytest.raises((InputError, ValueError, RuntimeError, OSError, OverflowError)):
        train(tiny_config("optim.epochs=1", *settings), [tiny_sequence], out, progress=False)
    if folder_before:
        assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    else:
        assert not out.exists()
    restore()
    with pytest.raises(InputError, match="no checkpoint"):
        train(tiny_config("optim.epochs=1"), [tiny_sequence], out, resume=True, progress=False)
    train(tiny_config("optim.epochs=1"), [tiny_sequence], out, progress=False)  # a new run starts
    assert (out / "checkpoints" / "last.pt").exists()


@pytest.mark.slow
def test_resume_on_other_data_than_the_run_trained_on_is_one_line(tiny_sequence, tmp_path, capsys):
    from conftest import make_sequence

    from eventpose.cli import main
    from eventpose.io import write_sequence

    train(tiny_config("optim.epochs=1"), [tiny_sequence], tmp_path / "run", progress=False)
    other = make_sequence(num_poses=81, seed=4)  # another recording: 80 windows, the split indexes 40
    with pytest.raises(InputError, match=r"has 80 windows; the run's split of .* covers 40: resume with the data"):
        train(tiny_config("optim.epochs=2"), [other], tmp_path / "run", resume=True, progress=False)
    with pytest.raises(InputError, match=r"trained on 1 sequence\(s\) .* the data given has 2"):
        train(tiny_config("optim.epochs=2"), [tiny_sequence, other], tmp_path / "run", resume=True, progress=False)
    folder = write_sequence(tmp_path / "other", other)
    assert main(["train", "--data", str(folder), "--out", str(tmp_path / "run"), "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has 80 windows" in err and str(folder) in err


# ------------------------------------------------------------------------------- SIGTERM
def _sigterm_self():
    import os
    import signal

    os.kill(os.getpid(), signal.SIGTERM)


def test_sigterm_stops_the_training_after_the_last_checkpoint_which_resumes(tiny_sequence, tmp_path):
    """SIGTERM after epoch 1's checkpoint: StoppedBySignal (a KeyboardInterrupt, as Ctrl-C)
    naming epoch 1 and the run; last.pt is epoch 1's and the run resumes from it."""
    import signal

    from eventpose.training.train import StoppedBySignal

    out = tmp_path / "run"
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(StoppedBySignal) as stop:
        train(tiny_config("optim.epochs=3"), [tiny_sequence], out, progress=False,
              on_epoch=lambda row: _sigterm_self() if row["epoch"] == 1 else None)
    assert (stop.value.epoch, stop.value.run, stop.value.signal_number) == (1, out, 15)
    assert str(stop.value) == (f"stopped by SIGTERM after epoch 1; resume with eventpose train --resume --out {out} "
                               "--data <the same data>")
    assert signal.getsignal(signal.SIGTERM) is before  # put back
    assert load_checkpoint(out).epoch == 1
    result = train(tiny_config("optim.epochs=3"), [tiny_sequence], out, resume=True, progress=False)
    assert result["epoch"] == 3


def test_a_sigterm_while_a_checkpoint_is_written_waits_for_it(tiny_sequence, tmp_path, monkeypatch):
    """The signal lands inside the first save (best.pt, then last.pt to come): the stop comes
    once both are written, and names that epoch; a new run stopped before any checkpoint leaves
    no folder and says there is nothing to resume."""
    from eventpose.training import train as train_module
    from eventpose.training.train import StoppedBySignal

    real = train_module.save_checkpoint
    saves = []

    def save(ckpt, path):
        saves.append(path.name)
        if len(saves) == 1:
            _sigterm_self()
        return real(ckpt, path)

    monkeypatch.setattr(train_module, "save_checkpoint", save)
    out = tmp_path / "run"
    with pytest.raises(StoppedBySignal) as stop:
        train(tiny_config("optim.epochs=3"), [tiny_sequence], out, progress=False)
    assert saves == ["best.pt", "last.pt"] and stop.value.epoch == 1
    assert load_checkpoint(out / "checkpoints" / "last.pt").epoch == 1
    assert load_checkpoint(out / "checkpoints" / "best.pt").epoch == 1
    monkeypatch.setattr(train_module, "train_epoch", lambda *a: _sigterm_self())
    with pytest.raises(StoppedBySignal, match="before the run's first checkpoint: nothing to resume") as stop:
        train(tiny_config("optim.epochs=3"), [tiny_sequence], tmp_path / "new", progress=False)
    assert stop.value.epoch is None and not (tmp_path / "new").exists()


@pytest.mark.slow
def test_sigterm_during_train_at_the_cli_is_one_line_and_exit_143(tiny_sequence, tmp_path):
    """A real SIGTERM to ``eventpose train`` (it was exit 143 with nothing said): one line naming
    the epoch and how to resume, exit 143 (128 + 15), the checkpoint intact."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from eventpose.io import write_sequence

    folder = tmp_path / "seq"
    write_sequence(folder, tiny_sequence, write_header=True)
    out = tmp_path / "run"
    last = out / "checkpoints" / "last.pt"
    (tmp_path / "defaults.toml").write_text("")  # the defaults, as tiny_config has them
    proc = subprocess.Popen([sys.executable, "-m", "eventpose", "train", "--data", str(folder), "--out", str(out),
                             "--config", str(tmp_path / "defaults.toml"), "--no-progress", *TINY, "optim.epochs=1000", "threads=1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1", "EVENTPOSE_CACHE_DIR": str(tmp_path / "cache")})
    try:
        deadline = time.monotonic() + 300
        while not last.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert last.exists(), proc.communicate(timeout=60)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines = stderr.splitlines()
    assert proc.returncode == 143 and lines, stderr
    assert lines[-1].startswith("eventpose: stopped by SIGTERM after epoch ") and "Traceback" not in stderr, stderr
    epoch = int(lines[-1].split("after epoch ")[1].split(";")[0])
    assert lines[-1].endswith(f"resume with eventpose train --resume --out {out} --data <the same data>")
    assert load_checkpoint(last).epoch == epoch >= 1


def test_the_view_rotation_trains_and_is_off_for_a_recording_without_calibration(tiny_sequence, tmp_path, caplog):
    import dataclasses

    from eventpose.types import Calibration
    calibrated = dataclasses.replace(tiny_sequence, calibration=Calibration(20.0, 20.0, 12.0, 9.0))
    config = load_config(None, TINY + ["optim.epochs=1", "data.augment.rotate_deg=8.0"])
    result = train(config, [calibrated], tmp_path / "run", progress=False)
    assert np.isfinite(result["train_loss"])
    assert load_checkpoint(tmp_path / "run").config.data.augment == {"rotate_deg": 8.0}
    # without calib.txt the run trains unturned, says so, and records what it ran
    with caplog.at_level("WARNING"):
        train(config, [tiny_sequence], tmp_path / "bare", progress=False)
    assert "no calibration (calib.txt), so the view rotation (data.augment.rotate_deg = 8) is off" in caplog.text
    assert load_checkpoint(tmp_path / "bare").config.data.augment == {"rotate_deg": 0.0}


RETRIEVAL_TINY = ["model.name=\"retrieval-compact\"", "model.options={input_size=[18, 24], channels=[8, 8, 16], "
                  "feature_dim=64, descriptor_dim=16, embedding_dim=16, fc_dim=32}", "optim.batch_size=8"]


@pytest.mark.parametrize("model", ["splstm-compact", "retrieval-compact"])
def test_validating_less_often_trains_the_same_weights(tiny_sequence, tmp_path, model):
    # eval_every is a cost setting: validation draws no random number and changes no weight, so a
    # run validated every 2nd epoch ends with the weights of one validated every epoch (the
    # random recipe validates every 4th); only the epochs best.pt is chosen among differ
    options = TINY if model == "splstm-compact" else RETRIEVAL_TINY
    for every in (1, 2):
        train(load_config(None, options + ["optim.epochs=3", f"eval_every={every}"]), [tiny_sequence],
              tmp_path / f"every{every}", progress=False)
    a = load_checkpoint(tmp_path / "every1" / "checkpoints" / "last.pt").model_state
    b = load_checkpoint(tmp_path / "every2" / "checkpoints" / "last.pt").model_state
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    rows = list(csv.DictReader(open(tmp_path / "every2" / "metrics.csv")))
    assert [bool(r.get("val_score")) for r in rows] == [False, True, True]  # the 2nd and the last
