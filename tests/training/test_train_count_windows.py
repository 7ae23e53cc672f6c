"""A run on count windows with speed augmentation, end to end: the setting is saved with the run,
evaluation cuts the windows the run trained on, the predictors carry the count, and the training
reads no shard for its augmented windows."""

import numpy as np
import pytest
from test_train import tiny_config

from eventpose.config import load_config, window_options
from eventpose.data.datasets import EventWindowDataset
from eventpose.data.windows import sequence_windows
from eventpose.deploy.predictors import TorchPredictor
from eventpose.deploy.stream import Relocalizer
from eventpose.evaluation.evaluate import evaluate_checkpoint
from eventpose.models.inference import predict_poses
from eventpose.runs.checkpoint import (
    checkpoint_window_events,
    load_checkpoint,
    pipeline_from_checkpoint,
)
from eventpose.training.train import build_model, prepare_data, train, training_shards


def test_a_count_window_run_trains_evaluates_and_streams(tiny_sequence, tmp_path):
    config = tiny_config("optim.epochs=1", 'data.window="count"', "data.window_events=30", "data.speed_min=0.5",
                         "data.speed_max=2.0")
    train(config, [tiny_sequence], tmp_path / "run", progress=False)
    saved = load_config(tmp_path / "run" / "config.toml")
    assert (saved.data.window, saved.data.window_events, saved.data.speed_max) == ("count", 30, 2.0)
    ckpt = load_checkpoint(tmp_path / "run")
    assert ckpt.config.data.window == "count" and checkpoint_window_events(ckpt) == 30
    evaluation = evaluate_checkpoint(ckpt, [tiny_sequence], fractions=(), floors=False, time_inference_repeats=1)
    seq_eval = evaluation.sequences[0]
    windows = sequence_windows(tiny_sequence, **window_options(ckpt.config.data))
    assert windows.num_events[1:].tolist() == [30] * (len(windows) - 1)
    np.testing.assert_array_equal(seq_eval.t, windows.t_end[seq_eval.split.test])
    # the evaluation's poses are those of the count windows, not of the time windows
    pipeline = pipeline_from_checkpoint(ckpt)

    def predicted(w):
        ds = EventWindowDataset(tiny_sequence, w, seq_eval.split.test, input_size=pipeline.input_size,
                                normalizer=pipeline.normalizer, channels=pipeline.channels)
        return predict_poses(pipeline.model, ds).poses

    np.testing.assert_allclose(seq_eval.predicted, predicted(windows), rtol=0, atol=1e-6)
    assert not np.allclose(seq_eval.predicted, predicted(sequence_windows(tiny_sequence)), rtol=0, atol=1e-6)
    predictor = TorchPredictor(ckpt)
    assert predictor.window_events == 30
    relocalizer = Relocalizer(predictor)
    poses = [relocalizer.push(tiny_sequence.events), relocalizer.flush()]
    t = np.concatenate([p.t for p in poses])
    assert relocalizer.last_events == 30 and len(t) > 0
    # no pose before 30 events: the first stamped end has at least 30 events at or before it
    assert np.searchsorted(tiny_sequence.events.t, t[0], side="right") >= 30


def test_speed_augmentation_trains_without_shards_and_validates_with_them(tiny_sequence, tmp_path):
    config = tiny_config("data.shards=true", f"data.shards_dir=\"{tmp_path / 'shards'}\"", "data.speed_min=0.5",
                         "data.speed_max=3.0")
    train_shards, val_shards = training_shards(config, [tiny_sequence])
    assert train_shards == [None] and val_shards[0] is not None
    data = prepare_data(config, [tiny_sequence], build_model(config, 1))
    assert data.train[0].shard is None and data.train[0].speed is not None
    assert data.val[0].shard is not None and data.val[0].speed is None


def test_an_export_carries_the_count_and_an_older_export_reads_as_time_windows(tiny_sequence, tmp_path, monkeypatch):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from eventpose.deploy.export import export_onnx
    from eventpose.deploy.predictors import OnnxPredictor, read_onnx_metadata

    train(tiny_config("optim.epochs=1", 'data.window="count"', "data.window_events=30"), [tiny_sequence],
          tmp_path / "run", progress=False)
    out = tmp_path / "m.onnx"
    export_onnx(tmp_path / "run", out, check=False)
    assert read_onnx_metadata(out)["window_events"] == 30
    predictor = OnnxPredictor(out)
    assert predictor.window_events == 30 and Relocalizer(predictor).last_events == 30
    # an export of before count windows has no window_events in its metadata
    from eventpose.deploy import predictors

    read = predictors._metadata
    monkeypatch.setattr(predictors, "_metadata", lambda *a: {k: v for k, v in read(*a).items() if k != "window_events"})
    older = OnnxPredictor(out)
    assert older.window_events is None and Relocalizer(older).last_events is None
