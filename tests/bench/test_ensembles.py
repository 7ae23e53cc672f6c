"""The ensembles of the levers section: the mean pose of several models' recorded predictions,
scored on the windows they share, against each member."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.bench_levers import ensemble_errors, ensemble_lines  # noqa: E402
from benchmarks.evidence import paired_difference, per_window_errors, verdict  # noqa: E402
from eventpose.geometry import axis_angle_to_quaternion, quaternion_multiply  # noqa: E402


def _labels(n: int, rng) -> np.ndarray:
    q = axis_angle_to_quaternion(rng.normal(scale=0.3, size=(n, 3)))
    return np.concatenate([rng.normal(size=(n, 3)), q], axis=1)


def _record(model: str, seed: int, labels: np.ndarray, offset: np.ndarray, turn: np.ndarray, sign: float = 1.0) -> dict:
    """A run whose predictions are the labels moved by ``offset`` and turned by ``turn`` (axis-angle)."""
    from eventpose.evaluation.metrics import pose_errors

    predicted = labels.copy()
    predicted[:, :3] += offset
    predicted[:, 3:] = sign * quaternion_multiply(labels[:, 3:], axis_angle_to_quaternion(np.tile(turn, (len(labels), 1))))
    p, o = pose_errors(predicted, labels)
    return {"model": model, "seed": seed, "sequence": "s", "test": list(range(len(labels))),
            "predicted": predicted.tolist(), "labels": labels.tolist(),
            "errors": {"position_m": p.tolist(), "orientation_deg": o.tolist()}}


def test_opposite_errors_cancel_in_the_mean_pose():
    rng = np.random.default_rng(0)
    labels = _labels(50, rng)
    a = [_record("a", s, labels, np.array([0.1, 0, 0]), np.array([0, 0, 0.05])) for s in (0, 1)]
    # the other model errs the other way, its quaternions of the opposite sign (the same rotations)
    b = [_record("b", s, labels, np.array([-0.1, 0, 0]), np.array([0, 0, -0.05]), sign=-1.0) for s in (0, 1)]
    errors = ensemble_errors([a, b])
    assert errors.shape == (2, 2, 50)
    assert np.allclose(errors[0], 0.0, atol=1e-9) and np.allclose(errors[1], 0.0, atol=1e-4)  # deg: acos near 1
    assert np.allclose(per_window_errors(a)[0], 0.1)
    # only the seeds both ran; none shared, or a record without predictions: nothing to combine
    assert ensemble_errors([a, b[:1]]).shape == (2, 1, 50)
    assert ensemble_errors([a[:1], b[1:]]) is None
    assert ensemble_errors([a, [{k: v for k, v in r.items() if k != "predicted"} for r in b]]) is None
    # scored on other windows: refused
    moved = [{**r, "test": r["test"][1:] + [99]} for r in b]
    assert ensemble_errors([a, moved]) is None


def test_ensemble_lines_compare_with_each_member():
    rng = np.random.default_rng(1)
    labels = _labels(80, rng)
    runs = {"splstm-compact": [_record("splstm-compact", s, labels, np.array([0.1, 0, 0]), np.array([0, 0, 0.05]))
                               for s in (0, 1)],
            "posenet-compact": [_record("posenet-compact", s, labels, np.array([-0.1, 0, 0]), np.array([0, 0, -0.05]))
                                for s in (0, 1)]}
    groups = [{"model": m, "today": True, "predicting": rs} for m, rs in runs.items()]
    lines = ensemble_lines(groups, ["s"], paired_difference, verdict)
    (row,) = [line for line in lines if line.startswith("| posenet-compact + splstm-compact")]
    assert "(2 seeds)" in row and row.count("lower") == 4        # both figures, against both members
    assert "splstm-compact: -0.1000" in row
    # one model alone, a group that is not today's recipe, or one without predictions: no ensemble
    assert ensemble_lines(groups[:1], ["s"], paired_difference, verdict) == []
    assert ensemble_lines([groups[0], {**groups[1], "today": False}], ["s"], paired_difference, verdict) == []
    assert ensemble_lines([groups[0], {**groups[1], "predicting": []}], ["s"], paired_difference, verdict) == []


def test_a_camera_turned_about_a_point_ahead_of_it_places_that_point_exactly():
    """The axis-point diagnostic: a prediction turned about the point 1.5 m down the optical axis
    (its position moved with the turn) errs at the camera and not at that point; a pure translation
    errs the same at every distance."""
    from benchmarks.bench_levers import axis_point_errors
    from eventpose.geometry import quaternion_to_matrix

    rng = np.random.default_rng(3)
    labels = _labels(40, rng)
    turn = axis_angle_to_quaternion(np.tile([0.0, 0.08, 0.0], (40, 1)))  # about the camera's own y axis
    q = quaternion_multiply(labels[:, 3:], turn)
    depth = 1.5
    ahead = labels[:, :3] + depth * quaternion_to_matrix(labels[:, 3:])[:, :, 2]
    predicted = np.concatenate([ahead - depth * quaternion_to_matrix(q)[:, :, 2], q], axis=1)
    errors = axis_point_errors({"predicted": predicted.tolist(), "labels": labels.tolist()}, (0.0, 0.75, depth, 3.0))
    assert errors[0] > 0.1 and errors[2] < 1e-9 and errors[1] < errors[0] and errors[3] > errors[2]
    moved = labels.copy()
    moved[:, :3] += [0.05, 0.0, 0.0]
    flat = axis_point_errors({"predicted": moved.tolist(), "labels": labels.tolist()}, (0.0, 1.0, 2.0))
    np.testing.assert_allclose(flat, 0.05, atol=1e-9)
    assert axis_point_errors({"labels": labels.tolist()}) is None
