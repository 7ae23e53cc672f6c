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
    first, last = calls[0], calls[-1]
    assert first["mean_pose"] is None and last["mean_pose"] is not None and last["mean_pose"].shape == (7,)
    # the same test windows as evaluate's plot: the predictions read back from SEQ_poses.txt
    np.testing.assert_allclose(np.sort(last["t"]), np.sort(first["t"]))
    np.testing.assert_allclose(last["gt"][np.argsort(last["t"])], first["gt"][np.argsort(first["t"])], atol=1e-9)
    png = next((out / "run" / "eval").glob("*_trajectory.png"))
    assert png.stat().st_size > 1000
