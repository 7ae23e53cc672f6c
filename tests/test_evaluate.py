"""evaluate_run on a tiny hand-built run: files, schema, numbers against a direct computation,
the test split only, robustness, data overrides, compare_runs and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import make_sequence
from eventpose.checkpoint import save_checkpoint
from eventpose.cli import main
from eventpose.config import TrainConfig
from eventpose.data import EventWindowDataset, PoseNormalizer
from eventpose.errors import InputError
from eventpose.evaluate import compare_runs, evaluate_run, score_poses
from eventpose.io import read_groundtruth, read_sequence, write_sequence
from eventpose.metrics import pose_errors, summarize_errors
from eventpose.models import create_model
from eventpose.predict import predict_poses
from eventpose.report import SUMMARY_KEYS, format_text
from eventpose.splits import make_split
from eventpose.summary import sequence_windows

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
    from eventpose.checkpoint import load_checkpoint, model_from_checkpoint

    ckpt = load_checkpoint(run)
    model = model_from_checkpoint(ckpt)
    seq = read_sequence(seq_folder)
    windows = sequence_windows(seq)
    test = np.asarray(ckpt["sequences"][0]["split"]["test"])
    ds = EventWindowDataset(seq, windows, test, fraction=fraction, input_size=model.input_size,
                            normalizer=PoseNormalizer.from_dict(ckpt["normalizer"]), channels=1)
    pred = predict_poses(model, ds)
    return ds, pred, pose_errors(pred.poses, ds.poses)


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
    header = (out / "table.csv").read_text().splitlines()[0].split(",")
    assert header == ["sequence", "num_test", *SUMMARY_KEYS]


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


def test_numbers_equal_a_direct_computation(tiny):
    _, seq_folder, run, results = tiny
    ds, _, (pos, ori) = direct_errors(run, seq_folder)
    expected = summarize_errors(pos, ori)
    for key in SUMMARY_KEYS:
        assert results["sequences"][0][key] == pytest.approx(expected[key], rel=1e-12)
        assert results["average"][key] == pytest.approx(expected[key], rel=1e-12)


def test_predictions_file_holds_only_test_windows(tiny):
    _, seq_folder, run, _ = tiny
    from eventpose.checkpoint import load_checkpoint

    ckpt = load_checkpoint(run)
    seq = read_sequence(seq_folder)
    windows = sequence_windows(seq)
    split = ckpt["sequences"][0]["split"]
    written = read_groundtruth(run / "eval" / "tiny_poses.txt")
    expected_t = seq.poses.t[windows.label_index[split["test"]]]
    np.testing.assert_allclose(written.t, expected_t, atol=1e-9)
    train_t = seq.poses.t[windows.label_index[split["train"] + split["val"]]]
    assert not np.isin(np.round(written.t, 9), np.round(train_t, 9)).any()
    _, pred, _ = direct_errors(run, seq_folder)
    np.testing.assert_allclose(written.as_array(), pred.poses, atol=1e-12)


def test_score_of_the_predictions_reproduces_evaluate(tiny):
    _, seq_folder, run, results = tiny
    scored = score_poses(run / "eval" / "tiny_poses.txt", seq_folder / "groundtruth.txt")
    assert scored["num_dropped"] == 0 and scored["num_scored"] == results["sequences"][0]["num_test"]
    for key in SUMMARY_KEYS:
        assert scored[key] == pytest.approx(results["sequences"][0][key], abs=1e-9)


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
