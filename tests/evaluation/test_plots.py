"""Plots: each writes a non-empty PNG atomically, leaves no figure open, and rejects bad shapes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from eventpose.evaluation import plots
from eventpose.runs.folder import read_metrics_csv

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    data = Path(path).read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 2000
    assert not list(Path(path).parent.glob(".*.tmp"))  # the temporary file was renamed, not left


def no_open_figures() -> bool:
    import matplotlib.pyplot as plt

    return plt.get_fignums() == []


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def test_error_boxplots(tmp_path, rng):
    errors = {name: (rng.gamma(2.0, 0.02, 50), rng.gamma(2.0, 1.5, 50)) for name in ("shapes", "boxes", "poster")}
    path = plots.plot_error_boxplots(errors, tmp_path / "box.png", title="test errors")
    assert path == tmp_path / "box.png"
    assert_png(path)
    assert no_open_figures()
    with pytest.raises(ValueError):
        plots.plot_error_boxplots({}, tmp_path / "empty.png")


def test_robustness(tmp_path):
    fractions = np.round(np.arange(1, 11) / 10, 1)
    medians = {"shapes": (0.2 / fractions, 10 / fractions), "boxes": (0.1 / fractions, 5 / fractions)}
    assert_png(plots.plot_robustness(fractions, medians, tmp_path / "rob.png"))
    with pytest.raises(ValueError, match="medians"):
        plots.plot_robustness(fractions, {"shapes": (np.ones(3), np.ones(3))}, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_trajectory(tmp_path, rng):
    t = np.sort(rng.uniform(0, 5, 40))
    gt = np.zeros((40, 7))
    gt[:, 0], gt[:, 1], gt[:, 2] = np.cos(t), np.sin(t), 1.0 + 0.1 * t
    gt[:, 6] = 1.0
    pred = gt + np.concatenate([rng.normal(0, 0.05, (40, 3)), np.zeros((40, 4))], axis=1)
    pred[:, 5] = 0.1
    assert_png(plots.plot_trajectory(t[::-1], pred[::-1], gt[::-1], tmp_path / "traj.png"))  # any order
    with pytest.raises(ValueError, match=r"\(40, 7\)"):
        plots.plot_trajectory(t, pred[:, :3], gt, tmp_path / "bad.png")


def test_training_curves(tmp_path):
    csv = tmp_path / "metrics.csv"
    csv.write_text("epoch,train_loss,val_median_position_m,val_median_orientation_deg,val_score,lr\n"
                   "1,2.0,0.5,20,0.8,0.001\n2,1.0,,,,0.001\n3,0.5,0.3,10,0.5,0.0005\n")
    assert np.isnan(read_metrics_csv(csv)["val_median_position_m"][1])  # an epoch without validation
    assert_png(plots.plot_training_curves(csv, tmp_path / "curves.png"))
    header_only = tmp_path / "empty.csv"
    header_only.write_text("epoch,train_loss\n")
    with pytest.raises(ValueError, match="no rows"):
        plots.plot_training_curves(header_only, tmp_path / "none.png")
    assert no_open_figures()
