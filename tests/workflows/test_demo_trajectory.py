"""The demo's trajectory plot: position and orientation against the truth, with the mean pose."""

import numpy as np
import pytest

from eventpose.cli import main


@pytest.mark.slow
def test_demo_draws_the_trajectory_with_the_mean_pose(tmp_path, monkeypatch, capsys):
    import eventpose.evaluation.plots as plots

    calls = []
    draw = plots.plot_trajectory

    def recording(t, pred, gt, path, title=None, mean_pose=None):
        calls.append({"t": np.asarray(t), "pred": np.asarray(pred), "gt": np.asarray(gt), "mean_pose": mean_pose})
        return draw(t, pred, gt, path, title=title, mean_pose=mean_pose)

    monkeypatch.setattr(plots, "plot_trajectory", recording)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--duration", "0.6", "--no-progress", "optim.epochs=1",
                 "model.options.channels=[8, 8, 8, 16, 16]", "model.options.hidden_size=16"]) == 0
    (call,) = calls  # evaluate draws it once, with the mean pose of the windows the model trained on
    assert call["mean_pose"] is not None and call["mean_pose"].shape == (7,)
    from eventpose.data.windows import sequence_windows, window_labels
    from eventpose.evaluation.baselines import mean_pose
    from eventpose.io import read_sequence
    from eventpose.runs.checkpoint import load_checkpoint

    (folder,) = (out / "data").iterdir()
    seq = read_sequence(folder)
    split = load_checkpoint(out / "run").sequences[0].split
    labels = window_labels(sequence_windows(seq), seq.poses).as_array()
    np.testing.assert_allclose(call["mean_pose"], mean_pose(labels[split.train]))
    png = next((out / "run" / "eval").glob("*_trajectory.png"))
    assert png.stat().st_size > 1000
