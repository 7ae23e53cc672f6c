"""Figures of an evaluation, as PNG files: the paper's error box plots (Fig. 5) and robustness
curves (Fig. 6), a predicted-vs-true trajectory, and training curves from RUN/metrics.csv.

matplotlib (the ``plots`` extra) is imported inside each function, and figures are built with
``matplotlib.figure.Figure`` (Agg canvas) rather than pyplot: no global backend switch, no
figure registry to leak, nothing shown. Each file is written atomically. Without matplotlib each
function raises one :class:`~eventpose.errors.MissingExtraError` line naming the extra, and
:func:`missing_matplotlib` says so beforehand (evaluate writes its tables without the plots).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from eventpose.atomic import atomic_path
from eventpose.errors import MissingExtraError, require_extra
from eventpose.evaluation.metrics import orientation_error_deg
from eventpose.geometry import mean_quaternion
from eventpose.runs.folder import read_metrics_csv

_POSITION_LABEL = "position error (m)"
_ORIENTATION_LABEL = "orientation error (deg)"


def missing_matplotlib() -> MissingExtraError | None:
    """None where matplotlib imports; else the error the plotting functions would raise."""
    try:
        require_extra("matplotlib.figure", "plots", "drawing plots")
    except MissingExtraError as err:
        return err
    return None


def _figure(width_in: float, height_in: float, **subplots):
    Figure = require_extra("matplotlib.figure", "plots", "drawing plots").Figure

    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    axes = fig.subplots(**subplots)
    return fig, axes


def _save(fig, path: str | os.PathLike, dpi: int = 120) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    fig.clear()
    return path


def plot_error_boxplots(errors_by_sequence: dict[str, tuple[np.ndarray, np.ndarray]],
                        path: str | os.PathLike, title: str | None = None) -> Path:
    """Box plots of the errors of each sequence (the paper's Fig. 5): left the position error
    (m), right the orientation error (deg). ``errors_by_sequence`` maps a sequence's name to
    ``(position_error_m (N,), orientation_error_deg (N,))``. Boxes span the quartiles, the line is
    the median, whiskers reach 1.5 IQR, points beyond are drawn small."""
    if not errors_by_sequence:
        raise ValueError("no sequences to plot")
    names = list(errors_by_sequence)
    fig, (ax_p, ax_o) = _figure(max(6.0, 1.2 * len(names) + 3.0), 4.0, ncols=2)
    for ax, which, label in ((ax_p, 0, _POSITION_LABEL), (ax_o, 1, _ORIENTATION_LABEL)):
        data = [np.asarray(errors_by_sequence[n][which], dtype=np.float64).reshape(-1) for n in names]
        ax.boxplot(data, tick_labels=names, flierprops={"markersize": 2, "alpha": 0.5},
                   medianprops={"color": "tab:red"})
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
        ax.grid(axis="y", alpha=0.3)
        if len(names) > 3:
            for tick in ax.get_xticklabels():
                tick.set(rotation=30, ha="right", rotation_mode="anchor")
        ax.set_title("position" if which == 0 else "orientation")
    fig.suptitle(title or "error distribution on the test split")
    return _save(fig, path)


def plot_robustness(fractions, medians_by_sequence: dict[str, tuple[np.ndarray, np.ndarray]],
                    path: str | os.PathLike, title: str | None = None) -> Path:
    """Median error vs the percentage of each window's events used (the paper's Fig. 6): left
    position (m), right orientation (deg), one line per sequence, plus their mean (dashed) when
    there are several. ``fractions`` (F,) in (0, 1]; ``medians_by_sequence`` maps a name to
    ``(median_position_m (F,), median_orientation_deg (F,))``."""
    percent = 100.0 * np.asarray(fractions, dtype=np.float64)
    if not medians_by_sequence or percent.size == 0:
        raise ValueError("nothing to plot: no sequences or no fractions")
    fig, (ax_p, ax_o) = _figure(10.0, 4.0, ncols=2)
    for ax, which, label in ((ax_p, 0, "median " + _POSITION_LABEL), (ax_o, 1, "median " + _ORIENTATION_LABEL)):
        curves = []
        for name, values in medians_by_sequence.items():
            y = np.asarray(values[which], dtype=np.float64)
            if y.shape != percent.shape:
                raise ValueError(f"{name}: {y.size} medians for {percent.size} fractions")
            curves.append(y)
            ax.plot(percent, y, marker="o", markersize=4, label=name)
        if len(curves) > 1:
            ax.plot(percent, np.mean(curves, axis=0), "k--", linewidth=2, label="mean")
        ax.set_xlabel("events used (% of each window, the latest)")
        ax.set_ylabel(label)
        ax.set_xticks(percent)
        ax.set_xticklabels([f"{p:.0f}" for p in percent])
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    ax_o.legend(fontsize="small", loc="best")
    fig.suptitle(title or "robustness to the number of events")
    return _save(fig, path)


def rotation_from_reference_deg(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(N, 3) degrees: each rotation ``q`` (N, 4) (qx qy qz qw) as its rotation vector from
    ``reference`` (4,), ``log(reference^-1 q)``, in the reference's axes: the rotation about x,
    y and z away from it. Continuous while a rotation stays within 180 deg of the reference (no
    gimbal lock or wrap of Euler angles), and 0 at the reference.

    >>> s = np.sin(np.radians(15)); c = np.cos(np.radians(15))
    >>> rotation_from_reference_deg(np.array([[0, 0, s, c]]), np.array([0.0, 0, 0, 1])).round(6).tolist()
    [[0.0, 0.0, 30.0]]
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    r = np.asarray(reference, dtype=np.float64).reshape(4)
    r = r / np.linalg.norm(r)
    # reference^-1 * q, the Hamilton product with the conjugate (scalar last)
    rv, rw = -r[:3], r[3]
    v, w = q[:, :3], q[:, 3]
    rel_w = rw * w - v @ rv
    rel_v = rw * v + w[:, None] * rv + np.cross(np.broadcast_to(rv, v.shape), v)
    sign = np.where(rel_w < 0, -1.0, 1.0)  # the shorter way round
    rel_w, rel_v = rel_w * sign, rel_v * sign[:, None]
    norm = np.linalg.norm(rel_v, axis=1)
    angle = 2.0 * np.arctan2(norm, rel_w)
    scale = np.where(norm > 1e-12, angle / np.maximum(norm, 1e-300), 2.0)
    return np.degrees(rel_v * scale[:, None])


def plot_trajectory(t: np.ndarray, pred: np.ndarray, gt: np.ndarray, path: str | os.PathLike,
                    title: str | None = None, mean_pose: np.ndarray | None = None) -> Path:
    """Predicted vs ground-truth pose over time, in seven stacked panels: x, y, z (m); the
    orientation as the rotation about x, y and z (deg, :func:`rotation_from_reference_deg`) from
    the mean pose's orientation (without ``mean_pose``: from the ground truth's mean orientation);
    the truth as a line, the predictions as dots; and the orientation error (deg) below.
    ``mean_pose`` (7,), the mean-pose floor (the mean training pose), is drawn as a dashed line in
    every panel (0 in the orientation panels: their reference). ``t`` (N,) s; ``pred``, ``gt``
    (N, 7) [p (m), q (qx qy qz qw)] at those times."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != (len(t), 7) or gt.shape != (len(t), 7):
        raise ValueError(f"pred and gt must be ({len(t)}, 7), got {pred.shape} and {gt.shape}")
    if mean_pose is not None:
        mean_pose = np.asarray(mean_pose, dtype=np.float64).reshape(-1)
        if mean_pose.shape != (7,):
            raise ValueError(f"mean_pose must be (7,), got {mean_pose.shape}")
    order = np.argsort(t, kind="stable")
    t, pred, gt = t[order], pred[order], gt[order]
    fig, axes = _figure(9.0, 13.0, nrows=7, sharex=True)
    if mean_pose is not None:
        reference, against = mean_pose[3:], "the mean pose"
    elif len(t):
        reference, against = mean_quaternion(gt[:, 3:]), "the mean ground truth"
    else:
        reference, against = np.array([0.0, 0.0, 0.0, 1.0]), "identity"
    if len(t):
        gt_rot, pred_rot = rotation_from_reference_deg(gt[:, 3:], reference), rotation_from_reference_deg(
            pred[:, 3:], reference)
    else:
        gt_rot = pred_rot = np.zeros((0, 3))
    panels = [(gt[:, i], pred[:, i], None if mean_pose is None else mean_pose[i], f"{axis} (m)")
              for i, axis in enumerate("xyz")]
    panels += [(gt_rot[:, i], pred_rot[:, i], None if mean_pose is None else 0.0, f"about {axis} (deg)")
               for i, axis in enumerate("xyz")]
    for ax, (truth, predicted, mean, label) in zip(axes, panels):
        ax.plot(t, truth, "-", color="0.2", linewidth=1.2, label="ground truth")
        ax.plot(t, predicted, ".", color="tab:blue", markersize=3, label="predicted")
        if mean is not None:
            ax.axhline(mean, linestyle="--", color="tab:orange", linewidth=1.0, label="mean pose (floor)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize="small")
    axes[3].set_title(f"orientation: rotation from {against}'s, about its axes", fontsize="small")
    if len(t):
        err = orientation_error_deg(pred[:, 3:], gt[:, 3:])
        axes[6].plot(t, err, ".", color="tab:red", markersize=3, label="predicted")
        if mean_pose is not None:
            axes[6].plot(t, orientation_error_deg(np.repeat(mean_pose[None, 3:], len(t), axis=0), gt[:, 3:]),
                         "--", color="tab:orange", linewidth=1.0, label="mean pose (floor)")
            axes[6].legend(loc="upper right", fontsize="small")
    axes[6].set_ylabel(_ORIENTATION_LABEL.replace(" error", "\nerror"))
    axes[6].set_ylim(bottom=0)
    axes[6].set_xlabel("time (s)")
    axes[6].grid(alpha=0.3)
    fig.suptitle(title or "predicted vs ground-truth pose on the test split")
    return _save(fig, path)


def plot_training_curves(metrics_csv: str | os.PathLike, path: str | os.PathLike,
                         title: str | None = None) -> Path:
    """Training curves from a run's metrics.csv (one row per epoch): the losses (every column
    whose name holds "loss", log scale), then the validation position and orientation errors
    (columns holding "position" / "orientation"), against the "epoch" column (else the row
    number). Epochs without validation (empty cells) are skipped, not drawn as zero."""
    columns = read_metrics_csv(metrics_csv)
    if not columns or not len(next(iter(columns.values()))):
        raise ValueError(f"{metrics_csv} has no rows to plot")
    num_rows = len(next(iter(columns.values())))
    epoch = columns.get("epoch", np.arange(1, num_rows + 1, dtype=np.float64))
    panels = [
        ("loss", [k for k in columns if "loss" in k], "loss"),
        ("position", [k for k in columns if "position" in k and "loss" not in k], "validation position error (m)"),
        ("orientation", [k for k in columns if "orientation" in k and "loss" not in k],
         "validation orientation error (deg)"),
    ]
    panels = [p for p in panels if any(np.isfinite(columns[k]).any() for k in p[1])]
    if not panels:
        raise ValueError(f"{metrics_csv} has no loss, position or orientation columns")
    fig, axes = _figure(8.0, 2.6 * len(panels) + 0.6, nrows=len(panels), sharex=True, squeeze=False)
    for ax, (kind, keys, label) in zip(axes[:, 0], panels):
        for key in keys:
            y = columns[key]
            ok = np.isfinite(y)
            if ok.any():
                ax.plot(epoch[ok], y[ok], marker="o", markersize=3, label=key)
        if kind == "loss":
            finite = np.concatenate([columns[k][np.isfinite(columns[k])] for k in keys])
            if finite.size and finite.min() > 0 and finite.max() / finite.min() > 10:
                ax.set_yscale("log")  # only when the losses span more than a decade
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    from matplotlib.ticker import MaxNLocator

    axes[-1, 0].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[-1, 0].set_xlabel("epoch")
    fig.suptitle(title or "training curves")
    return _save(fig, path)
