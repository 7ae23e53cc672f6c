"""score_poses against hand-computed errors: a 0.1 m offset and a 90 degree turn about z, q vs -q,
poses outside the ground truth dropped and counted, and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eventpose.cli import main
from eventpose.errors import InputError
from eventpose.evaluation.evaluate import score_poses, write_poses


def rotation_z(angle_deg: np.ndarray) -> np.ndarray:
    half = np.radians(np.asarray(angle_deg, dtype=np.float64)) / 2
    return np.stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)], axis=-1)


@pytest.fixture
def files(tmp_path):
    """Ground truth: x = t m, a turn about z of 60 t degrees, t = 0, 0.1, ..., 1 s (linear
    position and slerp about one axis interpolate exactly); poses in between the stamps, 0.1 m
    off along y and turned 90 degrees further about z, plus two poses outside the span."""
    t_gt = np.linspace(0.0, 1.0, 11)
    gt = np.zeros((11, 7))
    gt[:, 0] = t_gt
    gt[:, 3:] = rotation_z(60 * t_gt)
    write_poses(tmp_path / "gt.txt", t_gt, gt)
    t = np.array([-0.5, 0.05, 0.33, 0.5, 0.97, 1.5])
    pred = np.zeros((6, 7))
    pred[:, 0], pred[:, 1] = t, 0.1
    pred[:, 3:] = rotation_z(60 * t + 90)
    write_poses(tmp_path / "poses.txt", t, pred)
    return tmp_path, t, pred


def test_offset_and_quarter_turn(files):
    root, _, _ = files
    result = score_poses(root / "poses.txt", root / "gt.txt")
    assert result["num_poses"] == 6 and result["num_scored"] == 4 and result["num_dropped"] == 2
    for key in ("median_position_m", "mean_position_m"):
        assert result[key] == pytest.approx(0.1, abs=1e-9)
    for key in ("median_orientation_deg", "mean_orientation_deg"):
        assert result[key] == pytest.approx(90.0, abs=1e-6)


def test_q_and_minus_q_score_the_same(files):
    root, t, pred = files
    flipped = pred.copy()
    flipped[:, 3:] *= -1
    write_poses(root / "flipped.txt", t, flipped)
    a = score_poses(root / "poses.txt", root / "gt.txt")
    b = score_poses(root / "flipped.txt", root / "gt.txt")
    assert {k: v for k, v in a.items() if k != "poses"} == {k: v for k, v in b.items() if k != "poses"}


def test_perfect_poses_score_zero(files):
    root, _, _ = files
    result = score_poses(root / "gt.txt", root / "gt.txt")
    assert result["median_position_m"] == 0.0 and result["mean_orientation_deg"] == pytest.approx(0.0, abs=1e-5)


def test_no_pose_inside_the_span(files):
    root, _, _ = files
    write_poses(root / "late.txt", np.array([5.0, 6.0]), np.tile([0, 0, 0, 0, 0, 0, 1.0], (2, 1)))
    with pytest.raises(InputError, match="late.txt"):
        score_poses(root / "late.txt", root / "gt.txt")


def test_cli_score(files, capsys):
    root, _, _ = files
    assert main(["score", str(root / "poses.txt"), "--groundtruth", str(root / "gt.txt"), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["num_dropped"] == 2 and result["median_position_m"] == pytest.approx(0.1)
    assert main(["score", str(root / "poses.txt"), "--groundtruth", str(root / "gt.txt")]) == 0
    assert "num_dropped: 2" in capsys.readouterr().out
    (root / "bad.txt").write_text("0.0 1 2 3\n")
    assert main(["score", str(root / "bad.txt"), "--groundtruth", str(root / "gt.txt")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("eventpose: error: ") and "bad.txt:1" in err
