"""The run contract's records: round trips to and from dict, the one upgrade of older checkpoints,
results.json read and written back byte for byte, a newer format refused in one line."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from conftest import expect_input_error as expect
from conftest import make_sequence

from eventpose.config import TrainConfig, load_config
from eventpose.data.splits import make_split
from eventpose.evaluation.evaluate import evaluate_checkpoint, merge_evaluations, write_evaluation
from eventpose.evaluation.report import write_json
from eventpose.io import write_sequence
from eventpose.models import create_model
from eventpose.runs.checkpoint import load_checkpoint, save_checkpoint
from eventpose.runs.folder import RunFolder
from eventpose.runs.records import (
    CHECKPOINT_FORMAT,
    Checkpoint,
    Results,
    SequenceEntry,
    upgrade_checkpoint,
)
from eventpose.training.train import train

TINY = ["model.options.input_size=[18, 24]", "model.options.channels=[8, 8, 16]", "model.options.feature_dim=64",
        "model.options.num_rows=8", "model.options.hidden_size=16", "model.options.fc_dim=32",
        "optim.batch_size=8", "optim.epochs=1"]


#: what two processes of a CUDA run record of their GPU generators: one state per GPU (a stub of
#: torch.cuda.get_rng_state_all's ByteTensors; this machine may have no GPU)
CUDA_STUB = ((torch.arange(16, dtype=torch.uint8),), (torch.arange(16, 32, dtype=torch.uint8),))


def tiny_checkpoint(**changes) -> Checkpoint:
    torch.manual_seed(0)
    model = create_model("posenet-compact", input_size=(18, 24), channels=(4, 8), feature_dim=16, fc_dim=16)
    split = make_split(40, "random", seed=3, train_stride=2)
    entries = (SequenceEntry("a", "/data/a", 240, 180, 0.005, 3, split),
               SequenceEntry("b", None, 240, 180, None, 3, split, groundtruth="/gt/b.bag", groundtruth_topic="/pose"))
    config = dataclasses.replace(TrainConfig(), world_size=2)
    return Checkpoint(model_args=model.model_args, model_state=model.state_dict(), config=config,
                      normalizer={"kind": "identity"}, sequences=entries, epoch=4,
                      rng_states=(torch.get_rng_state(), torch.get_rng_state()), cuda_rng_states=CUDA_STUB,
                      best_val=0.25,
                      metrics={"epoch": 4, "val_score": 0.25}, **changes)


def assert_same_state(a: dict, b: dict) -> None:
    """Two checkpoint dicts alike, tensors compared exactly."""
    assert a.keys() == b.keys()
    for key in a:
        if key == "model_state":
            assert a[key].keys() == b[key].keys()
            for name in a[key]:
                torch.testing.assert_close(a[key][name], b[key][name], rtol=0, atol=0)
        elif key == "rng_states":
            assert all(torch.equal(x, y) for x, y in zip(a[key], b[key])) and len(a[key]) == len(b[key])
        elif key == "cuda_rng_states":
            assert [[s.tolist() for s in p] for p in a[key]] == [[s.tolist() for s in p] for p in b[key]]
        else:
            assert a[key] == b[key], key


def test_a_sequence_entry_round_trips_and_writes_groundtruth_only_when_it_has_one():
    split = make_split(20, "novel", seed=1)
    entry = SequenceEntry("a", "/data/a", 346, 260, 0.004, 7, split, groundtruth="/gt.bag", groundtruth_topic="/t")
    d = entry.to_dict()
    assert list(d) == ["name", "path", "width", "height", "window_s", "split_seed", "split", "groundtruth",
                       "groundtruth_topic"]
    assert SequenceEntry.from_dict(d).to_dict() == d and d["split"] == split.to_dict()
    plain = SequenceEntry("b", split=split).to_dict()
    assert "groundtruth" not in plain and "groundtruth_topic" not in plain
    assert SequenceEntry("c", groundtruth_topic="/t").to_dict().keys() == {"name", "path", "width", "height",
                                                                          "window_s", "split_seed"}
    assert SequenceEntry.from_dict({"name": "old"}).split is None  # a hand-made entry without a split


def test_a_checkpoint_round_trips_through_its_dict_and_its_file(tmp_path):
    ckpt = tiny_checkpoint()
    d = ckpt.to_dict()
    assert d["format"] == CHECKPOINT_FORMAT and "path" not in d
    assert d["config"]["world_size"] == ckpt.world_size == 2 and "world_size" not in d  # one value, in one place
    assert "rng_state" not in d and len(d["rng_states"]) == 2
    assert [len(p) for p in d["cuda_rng_states"]] == [1, 1] and torch.equal(d["cuda_rng_states"][1][0], CUDA_STUB[1][0])
    again = Checkpoint.from_dict(d)
    assert_same_state(again.to_dict(), d)
    assert again.config == ckpt.config and again.sequences[1].groundtruth_topic == "/pose"
    path = save_checkpoint(ckpt, tmp_path / "checkpoints" / "last.pt")
    loaded = load_checkpoint(tmp_path)
    assert loaded.path == str(path) and loaded.model_name == "posenet-compact"
    assert_same_state(loaded.to_dict(), d)
    assert loaded.sequences[0].split.to_dict() == ckpt.sequences[0].split.to_dict()


def test_a_checkpoint_holds_a_ranged_augmentation_and_an_older_fixed_one_loads(tmp_path):
    ranged = load_config("novel", ["data.augment.noise_events=[5.0, 60.0]", "data.augment.hot_pixels=[0, 4]"])
    save_checkpoint(dataclasses.replace(tiny_checkpoint(), config=ranged), tmp_path / "checkpoints" / "last.pt")
    loaded = load_checkpoint(tmp_path)  # torch.load(weights_only=True): plain lists load
    assert loaded.config == ranged and loaded.config.data.augment["hot_pixels"] == [0, 4]
    # a checkpoint written before ranges holds numbers: read as they were
    fixed = load_config("novel", ["data.augment.noise_events=20.0", "data.augment.hot_pixels=2"])
    old = dataclasses.replace(tiny_checkpoint(), config=fixed).to_dict()
    assert Checkpoint.from_dict(upgrade_checkpoint(old)).config.data.augment["noise_events"] == 20.0


def test_an_older_checkpoint_is_upgraded_in_one_place(tmp_path):
    current = tiny_checkpoint().to_dict()
    old = {k: v for k, v in current.items() if k not in ("rng_states", "cuda_rng_states", "best_val", "metrics",
                                                      "loss_state", "epoch")}
    old["rng_state"] = current["rng_states"][0]  # as older checkpoints held rank 0's state
    old["config"] = {k: v for k, v in current["config"].items() if k != "world_size"}
    old["sequences"] = [{"name": e["name"], "path": e["path"],
                         "split": {k: e["split"][k] for k in ("kind", "train", "val", "test")}}
                        for e in current["sequences"]]
    before = json.dumps({k: v for k, v in old.items() if "state" not in k}, sort_keys=True, default=str)
    up = upgrade_checkpoint(old, path="old.pt")
    assert json.dumps({k: v for k, v in old.items() if "state" not in k}, sort_keys=True, default=str) == before
    assert [torch.equal(s, current["rng_states"][0]) for s in up["rng_states"]] == [True]
    assert up["config"]["world_size"] == 1 and "world_size" not in up and "rng_state" not in up
    assert up["cuda_rng_states"] == []  # no CUDA states recorded: a resume on CUDA draws from the seed
    assert (up["epoch"], up["best_val"], up["metrics"], up["loss_state"]) == (0, math.inf, {}, None)
    for e in up["sequences"]:
        assert (e["width"], e["height"], e["window_s"], e["split_seed"]) == (None, None, None, None)
        parts = [e["split"][k] for k in ("train", "val", "test")]
        assert e["split"]["num_windows"] == sum(map(len, parts)) < 40  # what an unthinned split would cover
    # a world_size recorded only beside the config (as the first distributed runs wrote it) is the run's
    ckpt = Checkpoint.from_dict({**old, "world_size": 2})
    assert ckpt.world_size == ckpt.config.world_size == 2 and ckpt.to_dict()["config"]["world_size"] == 2
    # and the file the same: loaded, it is the record of the upgraded dict
    loaded = load_checkpoint(save_checkpoint({k: v for k, v in old.items() if k != "format"}, tmp_path / "old.pt"))
    assert loaded.epoch == 0 and loaded.sequences[0].width is None and len(loaded.rng_states) == 1


def test_a_checkpoint_of_a_newer_format_or_of_none_is_one_line_naming_the_file(tmp_path):
    state = tiny_checkpoint().to_dict()
    newer = save_checkpoint({**state, "format": "eventpose-checkpoint/2"}, tmp_path / "newer.pt")
    expect(lambda: load_checkpoint(newer), str(newer), "newer eventpose", "eventpose-checkpoint/2",
           "reads up to 'eventpose-checkpoint/1'")
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else/1", **{k: v for k, v in state.items() if k != "format"}}, other)
    expect(lambda: load_checkpoint(other), str(other), "not an eventpose checkpoint")
    expect(lambda: Checkpoint.from_dict({**state, "sequences": [{"path": "/x"}]}, path="x.pt"), "x.pt",
           "sequences are not a list of entries with a name")


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    root = tmp_path_factory.mktemp("records")
    seq = make_sequence(num_poses=61, seed=3)
    write_sequence(root / "tiny", seq)
    train(load_config(None, TINY), [seq], root / "run", progress=False)
    ckpt = load_checkpoint(root / "run")
    evaluation = evaluate_checkpoint(ckpt, [seq], fractions=(0.5, 1.0), time_inference_repeats=1)
    return root, evaluation


def test_results_json_reads_back_and_writes_the_same_bytes(evaluated, tmp_path):
    root, evaluation = evaluated
    evaluation = dataclasses.replace(evaluation, results=dataclasses.replace(evaluation.results, run=str(root / "run")))
    write_evaluation(evaluation, tmp_path / "one", plots=False)
    merged = merge_evaluations([evaluation, evaluation])
    write_evaluation(merged, tmp_path / "merged", plots=False)
    for name, absent in (("one", set()), ("merged", {"max_test_windows", "point_draws"})):
        text = (tmp_path / name / "results.json").read_text()
        record = Results.from_dict(json.loads(text), path=name)
        write_json(record.to_dict(), tmp_path / f"{name}.json")
        assert (tmp_path / f"{name}.json").read_text() == text
        assert list(json.loads(text)) == [k for k in ("model", "split", "run", "checkpoint", "epoch",
                                                       "max_test_windows", "point_draws", "sequences", "average",
                                                       "inference_ms_batch1", "robustness", "floors",
                                                       "solvability", "notes", "files") if k not in absent]
    one = json.loads((tmp_path / "one" / "results.json").read_text())
    assert (one["max_test_windows"], one["point_draws"], one["run"]) == (None, 1, str(root / "run"))
    assert json.loads((tmp_path / "merged" / "results.json").read_text())["epoch"] == [1, 1]


def test_results_of_another_schema_or_with_unknown_keys_are_refused(evaluated):
    _, evaluation = evaluated
    d = evaluation.results.to_dict()
    assert "files" not in d  # until written
    assert Results.from_dict({**d, "schema": 1}).to_dict() == d
    expect(lambda: Results.from_dict({**d, "schema": 2}, path="r.json"), "r.json", "schema 2",
           "reads schema 1")
    expect(lambda: Results.from_dict({**d, "extra": 1}, path="r.json"), "r.json", "unknown keys", "extra")


def test_the_run_folder_names_every_file_a_training_writes(evaluated):
    root, _ = evaluated
    folder = RunFolder.of(root / "run")
    for path in (folder.config, folder.split, folder.metrics, folder.last, folder.best):
        assert path.is_file(), path
    entries = json.loads(folder.split.read_text())["sequences"]
    assert [SequenceEntry.from_dict(e).to_dict() for e in entries] == entries
    assert np.array_equal(load_checkpoint(folder.last).sequences[0].split.test, entries[0]["split"]["test"])


def test_a_record_that_does_not_say_has_the_identity_normaliser():
    from eventpose.data.datasets import PoseNormalizer

    assert Checkpoint().normalizer == PoseNormalizer.identity().to_dict()


def test_an_entry_without_a_split_says_so_when_its_split_is_needed():
    expect(lambda: SequenceEntry("old").recorded_split("x.pt"), "x.pt", "does not record the split of sequence 'old'")
