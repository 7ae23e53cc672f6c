"""Pose error metrics in numpy, as the SP-LSTM paper reports them: the Euclidean position error in
metres and the angle between predicted and true rotation in degrees, summarised by median and mean.

Quaternions are (qx, qy, qz, qw); predictions need not be unit (they are normalised first) and
q vs -q counts as the same rotation (see :func:`eventpose.geometry.quaternion_angle_deg`).

>>> import numpy as np
>>> gt = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
>>> pred = np.array([[0.0, 3.0, 4.0, 0.0, 0.0, 2.0, 2.0]])  # 5 m away, 90 degrees about z
>>> pos_err, ori_err = pose_errors(pred, gt)
>>> float(pos_err[0]), round(float(ori_err[0]), 6)
(5.0, 90.0)
"""

from __future__ import annotations

import math

import numpy as np

from eventpose.geometry import quaternion_angle_deg

#: the four figures the paper reports, in its column order: the keys of :func:`summarize_errors`
SUMMARY_KEYS = ("median_position_m", "median_orientation_deg", "mean_position_m", "mean_orientation_deg")
#: the two medians among them, position then orientation (what the ratios and the robustness table use)
MEDIAN_KEYS = SUMMARY_KEYS[:2]


def _as_rows(a, width: int, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name} must be (N, {width}), got {a.shape}")
    return a


def position_error_m(pred_p: np.ndarray, gt_p: np.ndarray) -> np.ndarray:
    """(N,) Euclidean distances in metres between positions ``pred_p`` and ``gt_p`` (N, 3)."""
    pred_p, gt_p = _as_rows(pred_p, 3, "pred_p"), _as_rows(gt_p, 3, "gt_p")
    if len(pred_p) != len(gt_p):
        raise ValueError(f"pred_p has {len(pred_p)} rows, gt_p {len(gt_p)}")
    return np.linalg.norm(pred_p - gt_p, axis=1)


def orientation_error_deg(pred_q: np.ndarray, gt_q: np.ndarray) -> np.ndarray:
    """(N,) angles in degrees, in [0, 180], between rotations ``pred_q`` and ``gt_q`` (N, 4):
    2 acos |<q^/|q^|, q/|q|>|, clamped; invariant to the sign of either quaternion."""
    pred_q, gt_q = _as_rows(pred_q, 4, "pred_q"), _as_rows(gt_q, 4, "gt_q")
    if len(pred_q) != len(gt_q):
        raise ValueError(f"pred_q has {len(pred_q)} rows, gt_q {len(gt_q)}")
    return quaternion_angle_deg(pred_q, gt_q)


def pose_errors(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(position_error_m (N,), orientation_error_deg (N,))`` of poses ``pred`` vs ``gt`` (N, 7)
    = [px, py, pz, qx, qy, qz, qw]."""
    pred, gt = _as_rows(pred, 7, "pred"), _as_rows(gt, 7, "gt")
    return position_error_m(pred[:, :3], gt[:, :3]), orientation_error_deg(pred[:, 3:], gt[:, 3:])


def summarize_errors(position_err_m: np.ndarray, orientation_err_deg: np.ndarray) -> dict[str, float]:
    """The four figures (:data:`SUMMARY_KEYS`) as plain floats: median_position_m,
    median_orientation_deg, mean_position_m, mean_orientation_deg. Raises ValueError on empty or
    mismatched inputs."""
    pos = np.asarray(position_err_m, dtype=np.float64).reshape(-1)
    ori = np.asarray(orientation_err_deg, dtype=np.float64).reshape(-1)
    if len(pos) == 0 or len(pos) != len(ori):
        raise ValueError(f"need as many position as orientation errors, at least one; got {len(pos)} and {len(ori)}")
    figures = (np.median(pos), np.median(ori), np.mean(pos), np.mean(ori))
    return {key: float(value) for key, value in zip(SUMMARY_KEYS, figures)}


def ratio(numerator: float, denominator: float) -> float | None:
    """``numerator / denominator`` as a plain float; None where it says nothing: a denominator
    that is not above 0 (no error, no motion, no gap to compare with) or either one not finite
    (NaN, inf). None, not NaN, so a dict of ratios is plain JSON and reads back the same.

    >>> ratio(1.0, 4.0), ratio(1.0, 0.0), ratio(0.0, 0.0), ratio(float("nan"), 2.0), ratio(1.0, -2.0)
    (0.25, None, None, None, None)
    """
    a, b = float(numerator), float(denominator)
    return a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else None
