"""evaluate_run on a tiny hand-built run: files, schema, numbers against a direct computation,
the test split only, robustness, data overrides, compare_runs and the CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import make_sequence

from eventpose.cli import main
from eventpose.config import TrainConfig
from eventpose.data.datasets import EventWindowDataset, PoseNormalizer
from eventpose.data.splits import make_split
from eventpose.data.windows import sequence_windows
from eventpose.errors import InputError
from eventpose.evaluation.evaluate import evaluate_run, score_poses
from eventpose.evaluation.metrics import pose_errors, summarize_errors
from eventpose.evaluation.metrics import SUMMARY_KEYS
from eventpose.evaluation.report import compare_runs, format_text
from eventpose.io import read_groundtruth, read_sequence, write_sequence
from eventpose.models import create_model
from eventpose.models.inference import predict_poses
from eventpose.runs.checkpoint import save_checkpoint
from eventpose.runs.records import Checkpoint

FRACTIONS = (0.5, 1.0)
TINY_MODEL = dict(input_size=(18, 24), channels=(4, 8), feature_dim=16, fc_dim=16)


def build_run(root: Path, seq_folder: Path, *, name: str = "run", model_name: str = "posenet-compact",
              model_options: dict | None = None, split_kind: str = "random", seed: int = 0) -> Path:
    """A run folder with a checkpoint holding every contract key (an untrained, seeded model)."""
    seq = read_sequence(seq_folder)
    windows = sequence_windows(seq)
    split = make_split(len(windows), split_kind, seed=seed)
    config = TrainConfig()
    config.model.name = model_name
    config.split = split_kind
    config.seed = seed
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = create_model(model_name, **(TINY_MODEL if model_options is None else model_options))
    normalizer = PoseNormalizer.fit(seq.poses.as_array()[windows.label_index[split.train]])
    run = root / name
    save_checkpoint({
        "model_args": model.model_args, "model_state": model.state_dict(), "config": config.to_dict(),
        "normalizer": normalizer.to_dict(),
        "sequences": [{"name": seq.name, "path": str(Path(seq_folder).resolve()), "split": split.to_dict()}],
        "epoch": 3, "best_val": 1.0,
    }, run / "checkpoints" / "best.pt")
    (run / "metrics.csv").write_text("epoch,train_loss,val_median_position_m,val_median_orientation_deg\n"
                                     "1,2.0,0.5,20\n2,1.0,,\n3,0.5,0.3,10\n")
    return run


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    seq_folder = write_sequence(root / "tiny", make_sequence(num_poses=61, seed=3))
    run = build_run(root, seq_folder)
    results = evaluate_run(run, fractions=FRACTIONS)
    return root, seq_folder, run, results


def direct_errors(run: Path, seq_folder: Path, fraction: float = 1.0):
    """The test-split errors computed here without evaluate.py."""
    from eventpose.runs.checkpoint import load_checkpoint, model_from_checkpoint

    ckpt = load_checkpoint(run)
    model = model_from_checkpoint(ckpt)
    seq = read_sequence(seq_folder)
    windows = sequence_windows(seq)
    test = np.asarray(ckpt.sequences[0].split.test)
    ds = EventWindowDataset(seq, windows, test, fraction=fraction, input_size=model.input_size,
                            normalizer=PoseNormalizer.from_dict(ckpt.normalizer), channels=1)
    pred = predict_poses(model, ds)
    return ds, pred, pose_errors(pred.poses, ds.poses)


@pytest.mark.slow
def test_evaluate_writes_the_eval_folder(tiny):
    _, _, run, results = tiny
    out = run / "eval"
    for name in ("table.md", "table.csv", "results.json", "robustness.csv", "tiny_poses.txt",
                 "errors_boxplot.png", "robustness.png", "tiny_trajectory.png", "training_curves.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert not list(out.glob(".*tmp*"))  # no temporary file left behind
    assert sorted(results["files"]["plots"]) == sorted(
        ["errors_boxplot.png", "robustness.png", "tiny_trajectory.png", "training_curves.png"])
    assert "| tiny |" in (out / "table.md").read_text()
    import pandas as pd

    from eventpose.evaluation.report import ROBUSTNESS_COLUMNS, TIDY_COLUMNS

    table = pd.read_csv(out / "table.csv")  # tidy: one row per method, sequence and figure
    assert tuple(table.columns) == TIDY_COLUMNS and table["value"].dtype.kind == "f"
    model = table[table["kind"] == "model"]
    assert set(model["sequence"]) == {"tiny", "average"} and set(SUMMARY_KEYS) <= set(model["figure"])
    figure = model[(model["sequence"] == "tiny") & (model["figure"] == "median_position_m")]["value"].item()
    assert figure == pytest.approx(results["sequences"][0]["median_position_m"])
    assert {"mean pose", "nearest image", "oracle nearest pose"} <= set(table["method"])
    robustness = pd.read_csv(out / "robustness.csv")
    assert tuple(robustness.columns) == ROBUSTNESS_COLUMNS and robustness["fraction"].dtype.kind == "f"
    assert len(robustness.pivot_table(index=["sequence", "fraction"], columns="figure", values="value")) > 0


@pytest.mark.slow
def test_results_json_schema(tiny):
    _, _, run, results = tiny
    on_disk = json.loads((run / "eval" / "results.json").read_text())
    assert on_disk["model"] == "posenet-compact" and on_disk["split"] == "random"
    assert on_disk["run"] == str(run) and on_disk["epoch"] == 3
    (entry,) = on_disk["sequences"]
    assert set(entry) == {"name", "num_test", *SUMMARY_KEYS}  # no MC keys for a deterministic model
    assert entry["name"] == "tiny" and entry["num_test"] == 18  # 30 % of 60 windows
    assert set(on_disk["average"]) == set(SUMMARY_KEYS)
    assert on_disk["inference_ms_batch1"] > 0
    for key in ("sequences", "average", "robustness", "inference_ms_batch1"):
        assert on_disk[key] == results[key]


@pytest.mark.slow
def test_numbers_equal_a_direct_computation(tiny):
    _, seq_folder, run, results = tiny
    ds, _, (pos, ori) = direct_errors(run, seq_folder)
    expected = summarize_errors(pos, ori)
    for key in SUMMARY_KEYS:
        assert results["sequences"][0][key] == pytest.approx(expected[key], rel=1e-12)
        assert results["average"][key] == pytest.approx(expected[key], rel=1e-12)


@pytest.mark.slow
def test_predictions_file_holds_only_test_windows(tiny):
    _, seq_folder, run, _ = tiny
    from eventpose.runs.checkpoint import load_checkpoint

    ckpt = load_checkpoint(run)
    seq = read_sequence(seq_folder)
    windows = sequence_windows(seq)
    split = ckpt.sequences[0].split.to_dict()
    written = read_groundtruth(run / "eval" / "tiny_poses.txt")
    expected_t = seq.poses.t[windows.label_index[split["test"]]]
    np.testing.assert_allclose(written.t, expected_t, atol=1e-9)
    train_t = seq.poses.t[windows.label_index[split["train"] + split["val"]]]
    assert not np.isin(np.round(written.t, 9), np.round(train_t, 9)).any()
    _, pred, _ = direct_errors(run, seq_folder)
    np.testing.assert_allclose(written.as_array(), pred.poses, atol=1e-12)


@pytest.mark.slow
def test_score_of_the_predictions_reproduces_evaluate(tiny):
    _, seq_folder, run, results = tiny
    scored = score_poses(run / "eval" / "tiny_poses.txt", seq_folder / "groundtruth.txt")
    assert scored["num_dropped"] == 0 and scored["num_scored"] == results["sequences"][0]["num_test"]
    for key in SUMMARY_KEYS:
        assert scored[key] == pytest.approx(results["sequences"][0][key], abs=1e-9)


@pytest.mark.slow
def test_robustness_covers_the_fractions(tiny):
    _, seq_folder, run, results = tiny
    assert [r["fraction"] for r in results["robustness"]] == list(FRACTIONS)
    half = results["robustness"][0]
    _, _, (pos, ori) = direct_errors(run, seq_folder, fraction=0.5)
    assert half["sequences"][0]["median_position_m"] == pytest.approx(float(np.median(pos)))
    assert half["sequences"][0]["median_orientation_deg"] == pytest.approx(float(np.median(ori)))
    full = results["robustness"][-1]
    for key in SUMMARY_KEYS:  # 100 % of the events is the main evaluation
        assert full["sequences"][0][key] == results["sequences"][0][key]
        assert full["average"][key] == results["average"][key]


@pytest.mark.slow
def test_data_override_positional_and_mismatch(tiny, tmp_path):
    root, seq_folder, run, results = tiny
    moved = write_sequence(tmp_path / "elsewhere", read_sequence(seq_folder))
    again = evaluate_run(run, data=[moved], fractions=(), write=False)
    assert again["sequences"][0]["median_position_m"] == pytest.approx(results["sequences"][0]["median_position_m"])
    assert again["robustness"] == [] and "files" not in again
    other = write_sequence(tmp_path / "other", make_sequence(num_poses=31, seed=4))
    with pytest.raises(InputError, match="not the sequence the run was trained on"):
        evaluate_run(run, data=[other], fractions=(), write=False)


def test_bad_run_is_an_input_error_naming_the_path(tmp_path):
    with pytest.raises(InputError, match=str(tmp_path)):
        evaluate_run(tmp_path)
    with pytest.raises(InputError, match="no such run"):
        evaluate_run(tmp_path / "missing")


@pytest.mark.slow
def test_compare_runs_two_runs_side_by_side(tiny, tmp_path):
    root, seq_folder, run, results = tiny
    second = build_run(tmp_path, seq_folder, name="run-b", seed=1)
    other = evaluate_run(second, fractions=(), write=False)
    table = compare_runs([results, other])
    groups = [c.group for c in table.columns]
    assert groups == ["posenet-compact (run)"] * 4 + ["posenet-compact (run-b)"] * 4
    assert [name for name, _ in table.rows] == ["tiny", "Average"]
    assert table.rows[0][1][:4] == tuple(results["sequences"][0][k] for k in SUMMARY_KEYS)
    assert table.rows[1][1][4:] == tuple(other["average"][k] for k in SUMMARY_KEYS)
    text = format_text(table)
    assert "posenet-compact (run-b)" in text and text.splitlines()[-1].startswith("Average")


@pytest.mark.slow
def test_cli_evaluate_json_and_table(tiny, tmp_path, capsys):
    _, seq_folder, run, results = tiny
    assert main(["evaluate", str(run), "--json", "--fractions", "none", "--no-plots"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert isinstance(one, dict) and one["sequences"] == results["sequences"]
    second = build_run(tmp_path, seq_folder, name="run-b", model_name="splstm-compact",
                       model_options=dict(TINY_MODEL, num_rows=4, hidden_size=8, fc_dim=8))
    assert main(["evaluate", str(run), str(second), "--fractions", "none", "--no-plots",
                 "--out", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    assert "posenet-compact" in out and "splstm-compact" in out and "Average" in out
    assert (tmp_path / "cmp" / "comparison.md").is_file() and (tmp_path / "cmp" / "comparison.csv").is_file()
    assert main(["evaluate", str(run), str(second), "--json", "--fractions", "none", "--no-plots"]) == 0
    assert [r["model"] for r in json.loads(capsys.readouterr().out)] == ["posenet-compact", "splstm-compact"]


def test_cli_evaluate_bad_run(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("eventpose: error: ") and str(tmp_path) in err and "Traceback" not in err
    assert main(["evaluate", str(tmp_path), "--fractions", "a,b"]) == 2


def test_monte_carlo_model_reports_its_spread(tmp_path):
    seq_folder = write_sequence(tmp_path / "tiny", make_sequence(num_poses=21, seed=5))
    run = build_run(tmp_path, seq_folder, model_name="bayesian-posenet",
                    model_options=dict(input_size=(32, 32), fc_dim=16, lrn=False))
    results = evaluate_run(run, fractions=(), mc_samples=3, write=False)
    entry = results["sequences"][0]
    assert entry["mean_position_std_m"] > 0 and entry["mean_orientation_std_deg"] > 0


# ------------------------------------------------------------------------------------- floors
FLOOR_NAMES = ("mean pose", "nearest image", "oracle nearest pose")


def direct_floors(seq_folder: Path, train: np.ndarray, test: np.ndarray) -> dict:
    """The three floors computed here from the paper's image and the baselines, without floors.py."""
    from eventpose.data.representations import polarity_image
    from eventpose.evaluation.baselines import (
        downsample_images,
        mean_pose,
        nearest_neighbours,
    )
    from eventpose.geometry import quaternion_angle_deg

    seq = read_sequence(seq_folder)
    windows = sequence_windows(seq)
    poses = seq.poses.as_array()[windows.label_index]
    images = downsample_images(polarity_image(seq.events, windows, seq.shape), 4)
    nearest = train[nearest_neighbours(images[train], images[test])]
    cost = (np.linalg.norm(poses[test][:, None, :3] - poses[train][None, :, :3], axis=2)
            + np.radians(quaternion_angle_deg(poses[test][:, None, 3:], poses[train][None, :, 3:])))
    oracle = train[np.argmin(cost, axis=1)]
    predictions = {"mean pose": np.repeat(mean_pose(poses[train])[None], len(test), axis=0),
                   "nearest image": poses[nearest], "oracle nearest pose": poses[oracle]}
    return {name: summarize_errors(*pose_errors(p, poses[test])) for name, p in predictions.items()}


@pytest.mark.slow
def test_floors_in_results_json_and_tables(tiny):
    _, seq_folder, run, results = tiny
    on_disk = json.loads((run / "eval" / "results.json").read_text())
    from eventpose.runs.checkpoint import load_checkpoint

    split = load_checkpoint(run).sequences[0].split.to_dict()
    expected = direct_floors(seq_folder, np.asarray(split["train"]), np.asarray(split["test"]))
    assert list(on_disk["floors"]) == list(FLOOR_NAMES)
    for name in FLOOR_NAMES:
        floor = on_disk["floors"][name]
        assert floor["oracle"] is (name == "oracle nearest pose")
        (entry,) = floor["sequences"]
        assert set(entry) == {"name", "num_test", *SUMMARY_KEYS} and entry["num_test"] == 18
        assert set(floor["average"]) == set(SUMMARY_KEYS)
        for key in SUMMARY_KEYS:
            assert entry[key] == pytest.approx(expected[name][key], rel=1e-9, abs=1e-12), (name, key)
    # the oracle is the best any lookup of a training pose can do
    assert on_disk["floors"]["oracle nearest pose"]["average"]["median_position_m"] <= \
        on_disk["floors"]["mean pose"]["average"]["median_position_m"]
    solv = on_disk["solvability"]
    (ratios,) = solv["sequences"]
    assert ratios["num_train"] == len(split["train"]) == 38
    assert ratios["oracle_to_mean_position"] == pytest.approx(
        expected["oracle nearest pose"]["median_position_m"] / expected["mean pose"]["median_position_m"])
    assert ratios["oracle_to_mean_orientation"] == pytest.approx(
        expected["oracle nearest pose"]["median_orientation_deg"] / expected["mean pose"]["median_orientation_deg"])
    assert "38 windows the model trained on (validation excluded)" in solv["fitted_on"]
    # the camera's median speed on each part, over 50 ms of the labels at the windows' ends
    seq = read_sequence(seq_folder)
    windows = sequence_windows(seq)
    poses = seq.poses.as_array()[windows.label_index]
    for part in ("val", "test"):
        index = np.asarray(split[part])
        step = np.minimum(np.searchsorted(windows.t_end, windows.t_end[index] + 0.05), len(windows.t_end) - 1)
        ahead = step > index
        back = np.maximum(np.searchsorted(windows.t_end, windows.t_end[index] - 0.05, side="right") - 1, 0)
        other = np.where(ahead, step, back)
        linear = np.linalg.norm(poses[other, :3] - poses[index, :3], axis=1) / np.abs(windows.t_end[other] - windows.t_end[index])
        name = "validation" if part == "val" else "test"
        assert ratios[f"{name}_speed_m_s"] == pytest.approx(float(np.median(linear)), rel=1e-9)
        assert ratios[f"{name}_speed_deg_s"] > 0
    assert solv["extrapolation"] is False and on_disk["notes"] == []  # a random split never carries the note
    table = (run / "eval" / "table.md").read_text()
    for label in ("tiny: mean pose (floor)", "tiny: nearest image (floor)",
                  "tiny: oracle nearest pose (oracle: reads test labels)", "oracle/mean pos.", solv["fitted_on"]):
        assert label in table, label
    assert "extrapolation" not in table
    rows = {tuple(line.split(",")[:3]) for line in (run / "eval" / "table.csv").read_text().splitlines()}
    assert ("oracle nearest pose", "oracle", "tiny") in rows and ("mean pose", "floor", "average") in rows


def test_floors_fit_on_the_windows_the_model_trained_on(tmp_path, monkeypatch):
    """A trained run with a stride: the floors receive exactly the model's training windows."""
    import eventpose.evaluation.evaluate as evaluate_module
    from eventpose.config import load_config
    from eventpose.runs.checkpoint import load_checkpoint
    from eventpose.training.train import build_model, prepare_data, train

    seq_folder = write_sequence(tmp_path / "tiny", make_sequence(num_poses=61, seed=3))
    seq = read_sequence(seq_folder)
    overrides = ['model.name="posenet-compact"', *(f"model.options.{k}={json.dumps(v)}" for k, v in TINY_MODEL.items()),
                 "optim.epochs=1", "optim.batch_size=8", "data.train_stride=3", "split_seed=1", "seed=4"]
    config = load_config(None, overrides)
    train(config, [seq], tmp_path / "run", progress=False)
    model_windows = prepare_data(config, [seq], build_model(config, 1)).train[0].indices
    recorded = load_checkpoint(tmp_path / "run").sequences[0].split.to_dict()
    np.testing.assert_array_equal(model_windows, recorded["train"])
    assert recorded["train_stride"] == 3 and len(model_windows) == 13  # 38 after validation, every 3rd

    seen = []
    real = evaluate_module.score_sequence_floors

    def spy(sequence, windows, train, test, **kw):
        seen.append((np.asarray(train).copy(), np.asarray(test).copy()))
        return real(sequence, windows, train, test, **kw)

    monkeypatch.setattr(evaluate_module, "score_sequence_floors", spy)
    results = evaluate_run(tmp_path / "run", fractions=(), write=False)
    (floor_train, floor_test), = seen
    np.testing.assert_array_equal(floor_train, model_windows)
    np.testing.assert_array_equal(floor_test, recorded["test"])
    assert results["solvability"]["sequences"][0]["num_train"] == 13
    assert "13 windows the model trained on (validation excluded; every 3rd training window)" in \
        results["solvability"]["fitted_on"]
    expected = direct_floors(seq_folder, np.asarray(recorded["train"]), np.asarray(recorded["test"]))
    assert results["floors"]["mean pose"]["average"]["median_position_m"] == \
        pytest.approx(expected["mean pose"]["median_position_m"])


def _sequence_on_path(num_poses: int, position, angle, seed: int = 0):
    """make_sequence's events under another pose path: ``position`` (N, 3) m, ``angle`` (N,) rad
    about y, both functions of the label times t (N,) s."""
    from dataclasses import replace

    from eventpose.types import PoseArray

    seq = make_sequence(num_poses=num_poses, seed=seed)
    t = seq.poses.t
    a = angle(t)
    quaternion = np.stack([np.zeros_like(a), np.sin(a / 2), np.zeros_like(a), np.cos(a / 2)], axis=1)
    return replace(seq, poses=PoseArray(t, position(t), quaternion))


def test_extrapolation_note_for_a_novel_split_with_a_large_ratio_only(tmp_path):
    # a drift: the last 30 % lies beyond every training pose (the oracle is about as far as the mean)
    drift = _sequence_on_path(81, lambda t: np.stack([2.0 * t, 0 * t, 0 * t], 1), lambda t: 2.0 * t)
    # an oscillation of 9.3 Hz over 0.4 s: the test revisits the poses of the training part
    swing = _sequence_on_path(81, lambda t: np.stack([0.2 * np.sin(2 * np.pi * 9.3 * t), 0 * t, 0 * t], 1),
                              lambda t: 0.4 * np.sin(2 * np.pi * 9.3 * t + 0.3))
    found = {}
    for name, seq in (("drift", drift), ("swing", swing)):
        folder = write_sequence(tmp_path / name, seq)
        for kind in ("novel", "random"):
            run = build_run(tmp_path, folder, name=f"{name}-{kind}", split_kind=kind)
            found[name, kind] = evaluate_run(run, fractions=(), write=kind == "novel", plots=False)
    drift_novel = found["drift", "novel"]
    ratios = drift_novel["solvability"]["sequences"][0]
    assert max(ratios["oracle_to_mean_position"], ratios["oracle_to_mean_orientation"]) > 0.25
    assert drift_novel["solvability"]["extrapolation"] is True
    (note,) = drift_novel["notes"]
    assert "this split tests extrapolation rather than relocalization" in note and "drift (" in note
    table = (Path(drift_novel["eval_dir"]) / "table.md").read_text()
    assert "this split tests extrapolation rather than relocalization" in table
    swing_ratios = found["swing", "novel"]["solvability"]["sequences"][0]
    assert max(swing_ratios["oracle_to_mean_position"], swing_ratios["oracle_to_mean_orientation"]) < 0.25
    for key in (("swing", "novel"), ("drift", "random"), ("swing", "random")):
        assert found[key]["notes"] == [] and found[key]["solvability"]["extrapolation"] is False, key
    assert "extrapolation" not in (Path(found["swing", "novel"]["eval_dir"]) / "table.md").read_text()


def test_merge_evaluations_merges_the_floors(tmp_path):
    from dataclasses import replace

    from eventpose.evaluation.evaluate import evaluate_checkpoint, merge_evaluations
    from eventpose.runs.checkpoint import load_checkpoint

    evaluations = []
    for name, seed in (("one", 3), ("two", 4)):
        folder = write_sequence(tmp_path / name, replace(make_sequence(num_poses=41, seed=seed), name=name))
        run = build_run(tmp_path, folder, name=f"run-{name}", split_kind="novel")
        evaluations.append(evaluate_checkpoint(load_checkpoint(run), [read_sequence(folder)], fractions=(),
                                               time_inference_repeats=1))
    merged = merge_evaluations(evaluations).results.to_dict()
    for floor in FLOOR_NAMES:
        parts = [ev.results.floors[floor]["sequences"][0] for ev in evaluations]
        assert merged["floors"][floor]["sequences"] == parts
        for key in SUMMARY_KEYS:
            assert merged["floors"][floor]["average"][key] == pytest.approx(np.mean([p[key] for p in parts]))
    assert [s["name"] for s in merged["solvability"]["sequences"]] == ["one", "two"]
    assert "each sequence's own (25, 25)" in merged["solvability"]["fitted_on"]


@pytest.mark.slow
def test_evaluate_without_floors_and_a_thinned_split_is_valid(tiny, tmp_path):
    from eventpose.evaluation.evaluate import evaluate_checkpoint
    from eventpose.runs.checkpoint import load_checkpoint

    _, seq_folder, run, _ = tiny
    ckpt = load_checkpoint(run)
    bare = evaluate_checkpoint(ckpt, [read_sequence(seq_folder)], fractions=(), floors=False,
                               time_inference_repeats=1).results.to_dict()
    assert "floors" not in bare and "solvability" not in bare
    # a thinned split leaves windows unused: still the run's sequence
    entry = ckpt.sequences[0]
    split = make_split(60, "random", seed=0, train_stride=4)
    thinned = dataclasses.replace(ckpt, sequences=(dataclasses.replace(entry, split=split),))
    results = evaluate_checkpoint(thinned, [read_sequence(seq_folder)], fractions=(), time_inference_repeats=1).results
    assert results.solvability["sequences"][0]["num_train"] == len(split.train) < 38
    # an old split (no num_windows) whose indices exceed the sequence's windows is the wrong sequence
    old = {k: v for k, v in split.to_dict().items() if k in ("kind", "train", "val", "test")}
    old["test"] = old["test"] + [60]
    with pytest.raises(InputError, match="has 60 windows but the run's split of 'tiny' covers"):
        older = Checkpoint.from_dict({**ckpt.to_dict(), "sequences": [{**entry.to_dict(), "split": old}]})
        evaluate_checkpoint(older, [read_sequence(seq_folder)], fractions=())


@pytest.mark.slow
def test_cli_evaluate_prints_the_floors_and_writes_them_beside_the_comparison(tiny, tmp_path, capsys):
    _, _, run, results = tiny
    assert main(["evaluate", str(run), "--fractions", "none", "--no-plots", "--out", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    assert "tiny: oracle nearest pose (oracle: reads test labels)" in out and "Average: mean pose (floor)" in out
    assert f"note: {results['solvability']['fitted_on']}" in out
    comparison = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "posenet-compact median pos. (m)" in comparison and "tiny: nearest image (floor)" in comparison


@pytest.mark.slow
def test_an_old_checkpoint_without_split_seed_or_thinning_keys_evaluates(tiny, tmp_path):
    from eventpose.runs.checkpoint import load_checkpoint

    _, seq_folder, run, results = tiny
    ckpt = load_checkpoint(run)
    config = {k: v for k, v in ckpt.config.to_dict().items() if k != "split_seed"}
    config["data"] = {k: v for k, v in config["data"].items() if k not in ("train_stride", "max_train_images")}
    (entry,) = ckpt.sequences
    split = {k: entry.split.to_dict()[k] for k in ("kind", "train", "val", "test")}
    old = ckpt.to_dict()
    old.update(config=config, sequences=[{"name": entry.name, "path": entry.path, "split": split}])
    save_checkpoint(old, tmp_path / "old" / "checkpoints" / "best.pt")
    again = evaluate_run(tmp_path / "old", fractions=(), write=False)
    assert again["sequences"] == results["sequences"]
    assert again["floors"] == results["floors"] and again["solvability"]["sequences"][0]["num_train"] == 38


@pytest.mark.slow
def test_cli_evaluate_json_carries_the_floors(tiny, capsys):
    _, _, run, results = tiny
    assert main(["evaluate", str(run), "--json", "--fractions", "none", "--no-plots"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["floors"] == results["floors"] and printed["solvability"] == results["solvability"]
    assert printed["notes"] == []


@pytest.mark.slow
def test_max_test_windows_scores_an_evenly_spaced_subset_for_model_and_floors(tiny, tmp_path, capsys):
    import shutil

    from eventpose.data.splits import thin_training
    from eventpose.evaluation.evaluate import evaluate_checkpoint
    from eventpose.runs.checkpoint import load_checkpoint
    from eventpose.runs.folder import find_checkpoint

    _, seq_folder, run, full = tiny
    sub = evaluate_run(run, fractions=(1.0,), write=False, max_test_windows=5)
    assert sub["max_test_windows"] == 5 and full["max_test_windows"] is None
    assert sub["sequences"][0]["num_test"] == 5 < full["sequences"][0]["num_test"]
    for floor in sub["floors"].values():
        assert floor["sequences"][0]["num_test"] == 5
    # the windows are the evenly spaced ones of the recorded test split: the errors equal those
    # of the full evaluation at those windows
    ckpt = load_checkpoint(find_checkpoint(run)[1])
    test = np.asarray(ckpt.sequences[0].split.test)
    pick = thin_training(test, max_images=5)
    position = np.searchsorted(test, pick)
    poses_full = np.loadtxt(run / "eval" / "tiny_poses.txt")
    ev = evaluate_checkpoint(ckpt, [read_sequence(seq_folder)], fractions=(1.0,), max_test_windows=5, floors=False)
    np.testing.assert_allclose(ev.sequences[0].predicted, poses_full[position, 1:], atol=1e-6)
    copy = shutil.copytree(run, tmp_path / "run")  # the CLI rewrites RUN/eval: leave the fixture's alone
    assert main(["evaluate", str(copy), "--max-test", "5", "--json", "--no-plots"]) == 0
    assert json.loads(capsys.readouterr().out)["sequences"][0]["num_test"] == 5


@pytest.mark.slow
def test_gap_closed_is_the_models_share_between_mean_pose_and_oracle(tiny):
    _, _, run, results = tiny
    (entry,) = results["solvability"]["sequences"]
    model = results["sequences"][0]
    mean, oracle = (results["floors"][f]["sequences"][0] for f in ("mean pose", "oracle nearest pose"))
    for key, figure in (("gap_closed_position", "median_position_m"), ("gap_closed_orientation", "median_orientation_deg")):
        gap = mean[figure] - oracle[figure]
        expected = (mean[figure] - model[figure]) / gap if gap > 0 else None
        assert entry[key] == pytest.approx(expected) if expected is not None else entry[key] is None
    assert "of the gap between the mean pose and the oracle" in (run / "eval" / "table.md").read_text()


def test_the_extrapolation_rule_skips_figures_a_sequence_barely_moves_in():
    """A rotation whose camera centre stays within 5 cm of its mean has no position to relocalize:
    its position ratio near 1 is not counted; one that moves is; the note names what was left out."""
    from eventpose.evaluation.floors import extrapolation_note

    ratios = {"rot": {"oracle_to_mean_position": 0.93, "oracle_to_mean_orientation": 0.13},
              "six": {"oracle_to_mean_position": 0.40, "oracle_to_mean_orientation": 0.31}}
    still = {"median_position_m": 0.044, "median_orientation_deg": 19.3}
    moving = {"median_position_m": 0.234, "median_orientation_deg": 13.1}
    assert extrapolation_note("novel", {"rot": ratios["rot"]}, {"rot": still}) is None
    assert extrapolation_note("novel", {"rot": ratios["rot"]}, {"rot": moving}) is not None
    assert extrapolation_note("novel", {"rot": ratios["rot"]}) is not None  # without the mean pose: every figure
    note = extrapolation_note("novel", ratios, {"rot": still, "six": moving})
    assert "six (0.40 in position" in note and "rot (" not in note
    assert "not counted: rot's position, where the mean pose is within 5 cm / 5 deg" in note
    assert extrapolation_note("random", ratios, {"rot": moving, "six": moving}) is None


def test_a_ratio_with_nothing_to_compare_is_none_and_not_counted():
    """A mean pose with no error gives no ratio (None, plain JSON), which no note counts or trips on."""
    from eventpose.evaluation.floors import extrapolation_note, gap_closed, oracle_to_mean

    still = {"median_position_m": 0.0, "median_orientation_deg": 10.0, "mean_position_m": 0.0,
             "mean_orientation_deg": 10.0}
    ratios = oracle_to_mean({"mean pose": still, "oracle nearest pose": {**still, "median_orientation_deg": 9.0}})
    assert ratios == {"oracle_to_mean_position": None, "oracle_to_mean_orientation": 0.9}
    assert "rot (- in position, 0.90 in orientation)" in extrapolation_note("novel", {"rot": ratios})
    assert extrapolation_note("novel", {"rot": {**ratios, "oracle_to_mean_orientation": None}}) is None
    assert gap_closed(1.0, 0.5, 1.0) is None and gap_closed(float("nan"), 0.5, 0.0) is None


@pytest.mark.slow
def test_a_re_evaluation_replaces_the_eval_folder_whole(tiny, tmp_path, capsys):
    """evaluate A B --out cmp --max-test 50 left the full evaluation's plots and robustness.csv
    beside the new tables: the folder is now replaced whole, and a --out folder that holds
    anything is refused before any run is evaluated."""
    import shutil

    run = shutil.copytree(tiny[2], tmp_path / "run")
    evaluate_run(run, fractions=FRACTIONS)  # the full evaluation (other tests rewrite the fixture's)
    assert (run / "eval" / "robustness.csv").is_file() and (run / "eval" / "errors_boxplot.png").is_file()
    (run / "eval" / "notes.txt").write_text("stale")
    assert main(["evaluate", str(run), "--max-test", "5", "--fractions", "none", "--no-plots",
                 "--out", str(tmp_path / "cmp")]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in (run / "eval").iterdir()) == ["results.json", "table.csv", "table.md",
                                                                 "tiny_poses.txt"]
    assert json.loads((run / "eval" / "results.json").read_text())["max_test_windows"] == 5
    assert not [p for p in run.iterdir() if p.name.startswith(".eval")]  # no temporary folder left
    before = (run / "eval" / "results.json").read_bytes()
    assert main(["evaluate", str(run), "--fractions", "none", "--no-plots", "--out", str(tmp_path / "cmp")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{tmp_path / 'cmp'}: holds comparison.csv, comparison.md already" in err[0]
    assert "--force" in err[0] and (run / "eval" / "results.json").read_bytes() == before  # nothing evaluated
    assert main(["evaluate", str(run), "--fractions", "none", "--no-plots", "--out", str(tmp_path / "cmp"),
                 "--force"]) == 0
    assert json.loads((run / "eval" / "results.json").read_text())["max_test_windows"] is None
