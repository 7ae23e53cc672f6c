"""The trajectory plot shows the orientation too (predicted against ground truth) and the mean pose
as a line: a sequence that rotates is seen rotating."""

import numpy as np
import pytest

from eventpose.evaluation import plots


def _quat_z(deg):
    half = np.radians(np.asarray(deg, dtype=np.float64)) / 2
    return np.stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)], axis=1)


@pytest.fixture
def drawn(monkeypatch):
    """The figure plot_trajectory builds, kept before it is saved."""
    figures = []
    save = plots._save

    def keep(fig, path, dpi=120):
        figures.append([(ax.get_ylabel(), [(line.get_xdata(), line.get_ydata(), line.get_label())
                                           for line in ax.get_lines()]) for ax in fig.axes])
        return save(fig, path, dpi)

    monkeypatch.setattr(plots, "_save", keep)
    return figures


def test_the_orientation_is_drawn_against_the_truth_with_the_mean_pose(tmp_path, drawn):
    pytest.importorskip("matplotlib")
    t = np.linspace(0, 2, 30)
    gt = np.zeros((30, 7))
    gt[:, 0] = 0.1 * t
    gt[:, 3:] = _quat_z(40 * np.sin(t))  # swings about z
    pred = gt.copy()
    pred[:, 3:] = _quat_z(40 * np.sin(t) + 5)  # 5 deg off, about z
    mean = np.array([0.05, 0, 0, *_quat_z([10.0])[0]])
    path = plots.plot_trajectory(t, pred, gt, tmp_path / "traj.png", mean_pose=mean)
    assert path.read_bytes()[:4] == b"\x89PNG"
    (panels,) = drawn
    labels = [label for label, _ in panels]
    assert labels[:6] == ["x (m)", "y (m)", "z (m)", "about x (deg)", "about y (deg)", "about z (deg)"]
    lines = dict(panels)
    truth, predicted, floor = lines["about z (deg)"]
    np.testing.assert_allclose(truth[1], 40 * np.sin(t) - 10, atol=1e-9)  # from the mean pose's orientation
    np.testing.assert_allclose(predicted[1], 40 * np.sin(t) - 5, atol=1e-9)
    assert floor[2] == "mean pose (floor)" and np.allclose(floor[1], 0.0)
    np.testing.assert_allclose(lines["about x (deg)"][0][1], 0.0, atol=1e-9)
    assert lines["x (m)"][2][2] == "mean pose (floor)" and np.allclose(lines["x (m)"][2][1], 0.05)


def test_without_a_mean_pose_the_reference_is_the_truths_mean(tmp_path, drawn):
    pytest.importorskip("matplotlib")
    t = np.linspace(0, 1, 11)
    gt = np.zeros((11, 7))
    gt[:, 3:] = _quat_z(np.linspace(0, 20, 11))
    plots.plot_trajectory(t, gt, gt, tmp_path / "traj.png")
    lines = dict(drawn[0])
    truth = lines["about z (deg)"][0][1]
    np.testing.assert_allclose(truth, np.linspace(-10, 10, 11), atol=1e-6)
    assert all(label != "mean pose (floor)" for _, _, label in lines["about z (deg)"])
    with pytest.raises(ValueError, match="mean_pose"):
        plots.plot_trajectory(t, gt, gt, tmp_path / "bad.png", mean_pose=np.zeros(3))
