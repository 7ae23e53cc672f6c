"""Evaluation of a trained run on its test split, and scoring of any poses file.

``evaluate_run(RUN)`` rebuilds the model and data pipeline from the run's checkpoint, predicts
the pose of every TEST window of each sequence (never a train or validation one), and writes
RUN/eval/ (DESIGN.md, "Runs, checkpoints and reports"), whole: a re-evaluation replaces the folder,
so nothing of an earlier one (its plots, its robustness.csv) is left beside the new files::

    results.json          the figures (schema below), robustness study, timing
    table.md, table.csv   the per-sequence table and the floors (table.csv tidy: one row per
                          method, sequence and figure, columns report.TIDY_COLUMNS; table.md: the models beside the
                          floors with the ratio oracle / mean pose, then the robustness table)
    robustness.csv        errors vs fraction of events used (tidy: report.ROBUSTNESS_COLUMNS)
    <seq>_poses.txt       the test predictions in groundtruth.txt format (t px py pz qx qy qz qw)
    errors_boxplot.png    error distributions (the paper's Fig. 5)
    robustness.png        median error vs % of events (Fig. 6)
    <seq>_trajectory.png  predicted vs true x, y, z and rotation about x, y, z over time, the mean pose (floor) dashed, and the orientation error
    training_curves.png   from RUN/metrics.csv, when there is one
                          (the plots need matplotlib, the ``plots`` extra: without it a warning says so)

results.json (:class:`eventpose.runs.records.Results`, made by :func:`build_results` for one
run and for merged runs alike): {"model", "split", "run", "checkpoint", "epoch" (merged: one per
run), "max_test_windows", "point_draws" (one run's settings; merged results have neither),
"sequences": [{"name", "num_test", "median_position_m", "median_orientation_deg",
"mean_position_m", "mean_orientation_deg"[, "mean_position_std_m", "mean_orientation_std_deg"]}],
"average": {the four figures, each the mean over sequences}, "inference_ms_batch1", "robustness": [{"fraction",
"sequences": [{"name", the four figures}], "average"}], "floors", "solvability", "notes",
"files": {paths relative to RUN/eval}}; "floors", "solvability" and "notes" only where
the floors were computed.

The floors (:mod:`eventpose.evaluation.floors`) are fitted per sequence on exactly the windows the model
trained on (the split's "train": validation excluded, thinning applied) and scored on the same
test windows: "floors": {"mean pose" | "nearest image" | "oracle nearest pose": {"oracle",
"sequences": [{"name", "num_test", the four figures}], "average"}}, and for a retrieval run
"learned nearest image" (its own descriptor's nearest training window, k = 1); "solvability": {"fitted_on"
(the line the tables print), "sequences": [{"name", "num_train", "oracle_to_mean_position",
"oracle_to_mean_orientation", "validation" (how the validation part was chosen),
"validation_oracle_to_mean_position", "validation_oracle_to_mean_orientation" (the validation
part's ratios against the same training windows: as hard as the test part, or easier),
"validation_speed_m_s", "validation_speed_deg_s", "test_speed_m_s", "test_speed_deg_s" (the
camera's median speed on each part: as fast as the test part, or slower)}], "average" (the ratios of the average figures),
"extrapolation_threshold", "extrapolation" (true on a novel split with a ratio above it)};
"notes": sentences every table of these results prints (the extrapolation one).

``score_poses(POSES, GT)`` compares any poses file (e.g. from ``eventpose relocalize``) with
ground truth interpolated at the pose times: the same four figures.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eventpose.atomic import atomic_folder, atomic_write_text
from eventpose.config import window_options
from eventpose.data.datasets import EventWindowDataset
from eventpose.data.representations import draw_options
from eventpose.data.shards import ShardSpec, existing_shard
from eventpose.data.splits import Split, part_speeds, solvability, thin_training
from eventpose.data.windows import sequence_windows, window_labels
from eventpose.device import torch_device
from eventpose.errors import InputError
from eventpose.evaluation import plots
from eventpose.evaluation.baselines import mean_pose
from eventpose.evaluation.floors import (
    EXTRAPOLATION_RATIO,
    FLOORS,
    LEARNED_FLOOR,
    ORACLE_FLOOR,
    RATIO_KEYS,
    extrapolation_note,
    fitted_on_text,
    floor_names,
    gap_closed_shares,
    oracle_to_mean,
    score_sequence_floors,
)
from eventpose.evaluation.metrics import pose_errors, summarize_errors
from eventpose.evaluation.report import (
    ROBUSTNESS_COLUMNS,
    TIDY_COLUMNS,
    average_summaries,
    floors_table,
    format_markdown,
    format_tidy_csv,
    results_table,
    robustness_table,
    tidy_results,
    tidy_robustness,
    write_json,
)
from eventpose.geometry import interpolate_poses, mean_poses
from eventpose.io import read_groundtruth, read_sequence, source_name, text
from eventpose.io.ecd import format_pose_lines
from eventpose.models.inference import predict_nearest_poses, predict_poses, time_inference
from eventpose.runs.checkpoint import load_checkpoint, pipeline_from_checkpoint
from eventpose.runs.folder import RunFolder, find_checkpoint
from eventpose.runs.records import Checkpoint, Results
from eventpose.types import PoseArray

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_FRACTIONS",
    "Evaluation",
    "SequenceEvaluation",
    "build_results",
    "evaluate_checkpoint",
    "evaluate_run",
    "floors_results",
    "merge_evaluations",
    "score_poses",
    "write_evaluation",
    "write_poses",
]

#: the paper's robustness study: the last 10 %, 20 %, ..., 100 % of each window's events
DEFAULT_FRACTIONS = tuple(round(0.1 * k, 1) for k in range(1, 11))


@dataclass(frozen=True, eq=False)
class SequenceEvaluation:
    """One sequence's test predictions and errors (arrays kept for the plots).

    ``t`` (N,) float64 s label times; ``predicted``, ``groundtruth`` (N, 7) [p (m), q unit
    canonical]; ``position_error_m``, ``orientation_error_deg`` (N,); ``position_std_m``,
    ``orientation_std_deg`` (N,) the Monte-Carlo spread or None; ``robustness`` maps a fraction of
    events to the four figures; ``floors`` maps each floor's name to its four figures on the same
    test windows ({} when not computed); ``split`` the run's split of the sequence.
    """

    name: str
    t: np.ndarray
    predicted: np.ndarray
    groundtruth: np.ndarray
    position_error_m: np.ndarray
    orientation_error_deg: np.ndarray
    position_std_m: np.ndarray | None = None
    orientation_std_deg: np.ndarray | None = None
    robustness: dict[float, dict[str, float]] = field(default_factory=dict)
    floors: dict[str, dict[str, float]] = field(default_factory=dict)
    split: Split | None = None
    #: the validation part's ratios oracle / mean pose (position, orientation) against the
    #: training windows, as the test part's in the floors (:func:`eventpose.data.splits.solvability`)
    val_solvability: tuple[float | None, float | None] | None = None
    #: the camera's median speed on the validation and test parts (:func:`eventpose.data.splits.motion_speeds`):
    #: "validation_speed_m_s", "validation_speed_deg_s", "test_speed_m_s", "test_speed_deg_s"
    part_speeds: dict[str, float] = field(default_factory=dict)
    #: (7,) the mean pose of the windows the model trained on (the mean-pose floor's answer), or None
    mean_pose: np.ndarray | None = None
    #: a retrieval run's learned nearest image (:data:`~eventpose.evaluation.floors.LEARNED_FLOOR`):
    #: per-window (position m (N,), orientation degrees (N,)) errors on the same test windows, or
    #: None (another model); computed with or without the other floors
    learned_errors: tuple[np.ndarray, np.ndarray] | None = None

    def summary(self) -> dict:
        """The results.json entry: name, num_test, the four figures, MC spread means if any."""
        entry = {"name": self.name, "num_test": int(len(self.t)),
                 **summarize_errors(self.position_error_m, self.orientation_error_deg)}
        if self.position_std_m is not None:
            entry["mean_position_std_m"] = float(np.mean(self.position_std_m))
            entry["mean_orientation_std_deg"] = float(np.mean(self.orientation_std_deg))
        return entry


@dataclass(frozen=True, eq=False)
class Evaluation:
    """``results`` (results.json's record, without "files": :func:`build_results`) and the
    per-sequence arrays."""

    results: Results
    sequences: list[SequenceEvaluation]


# ------------------------------------------------------------------------------------ locating
def _resolve_sequence_paths(ckpt: Checkpoint, data: list | None) -> list[Path]:
    """One path per checkpoint sequence: the checkpoint's own, or from ``data`` matched by name
    (a folder's name or a zip's stem), or positionally when the run has one sequence and ``data``
    one path."""
    entries = ckpt.sequences
    if not data:
        paths = []
        for e in entries:
            if not e.path:
                raise InputError(f"the checkpoint does not record where sequence {e.name!r} is; "
                                 "give it with --data", path=ckpt.path)
            paths.append(Path(e.path))
        return paths
    data = [Path(p) for p in data]
    if len(entries) == 1 and len(data) == 1:
        return data
    by_name = {}
    for p in data:
        by_name[source_name(p)] = p
    unknown = sorted(set(by_name) - {e.name for e in entries})
    if unknown:
        raise InputError(f"not a sequence of this run (it has {', '.join(e.name for e in entries)})",
                         path=by_name[unknown[0]])
    paths = []
    for e in entries:
        path = by_name.get(e.name) or (Path(e.path) if e.path else None)
        if path is None:
            raise InputError(f"no path for sequence {e.name!r}: give it with --data", path=ckpt.path)
        paths.append(path)
    return paths


def _resolve_groundtruth_paths(ckpt: Checkpoint, data: list | None, paths: list[Path], groundtruth: list | None,
                               groundtruth_topic: str | None = None) -> list[tuple[Path | None, str | None]]:
    """One separate ground-truth file (or None: the sequence's own) and its pose topic (None:
    the bag readers' choice) per resolved sequence path: ``groundtruth[i]`` for ``data[i]`` (or
    for run sequence i without ``data``), else the file and topic the checkpoint records for
    that sequence; ``groundtruth_topic``, when given, is the topic of every such file."""
    recorded = [(Path(e.groundtruth), e.groundtruth_topic) if e.groundtruth else (None, None)
                for e in ckpt.sequences]
    if groundtruth:
        given = list(data) if data else [str(p) for p in paths]
        if len(groundtruth) != len(given):
            raise InputError(f"--groundtruth needs one file per {'--data path' if data else 'sequence of the run'} "
                             f"({len(given)}), got {len(groundtruth)}", path="command line",
                             value=" ".join(map(str, groundtruth)))
        chosen = {Path(d): (Path(g), None) for d, g in zip(given, groundtruth)}
        recorded = [chosen.get(Path(p), r) for p, r in zip(paths, recorded)]
    if groundtruth_topic is None:
        return recorded
    if all(gt is None for gt, _ in recorded):
        raise InputError("--groundtruth-topic names the pose topic of a ground-truth bag: give one with --groundtruth "
                         "(this run recorded none)", path="command line", value=groundtruth_topic)
    return [(gt, None if gt is None else groundtruth_topic) for gt, _ in recorded]


# ---------------------------------------------------------------------------------- evaluating
def _check_split(seq, windows, split, name: str) -> None:
    """The run's split must have been made for ``windows``: the window count it records (an older
    split's: :func:`eventpose.runs.records.upgrade_checkpoint`) and no index beyond the last
    window. A split that leaves windows unused (a thinned training part) is valid."""
    covered = split.num_windows
    highest = max((int(part.max()) for part in (split.train, split.val, split.test) if len(part)), default=-1)
    if covered != len(windows) or highest >= len(windows):
        raise InputError(f"has {len(windows)} windows but the run's split of {name!r} covers {covered}: "
                         "not the sequence the run was trained on", path=seq.path or seq.name)


def evaluate_checkpoint(
    ckpt: Checkpoint,
    sequences: list,
    *,
    fractions=DEFAULT_FRACTIONS,
    device: str = "cpu",
    mc_samples: int | None = None,
    batch_size: int = 64,
    progress: bool = False,
    time_inference_repeats: int = 20,
    floors: bool = True,
    max_test_windows: int | None = None,
    point_draws: int = 1,
) -> Evaluation:
    """Evaluate a loaded checkpoint on ``sequences`` (:class:`~eventpose.types.Sequence`, one per
    ``ckpt.sequences`` entry, in that order) over each one's test split.

    ``fractions``: the robustness study (each in (0, 1]; empty to skip it); 1.0 reuses the main
    prediction. ``mc_samples``: Monte-Carlo passes for a model with MC dropout (None: 40, 0: one
    deterministic pass). ``floors``: also score the three floors per sequence, fitted on the
    windows the model trained on (the split's "train"), from the sequences given here (no second
    read). ``max_test_windows``: score at most that many test windows per sequence, evenly spaced
    over the test split (the model and the floors alike; results.json records it), for long
    recordings whose thousands of test windows say no more than a few hundred. Numbers are in
    metres and degrees. No file is written. A run trained with ``data.shards`` reads the test
    windows from the shards its training prepared (whole windows; a fraction's where one exists),
    the others from the events: the same figures either way. ``point_draws``: for a point model,
    the mean pose of that many independent draws of each window's points
    (:func:`~eventpose.data.representations.draw_options`, :func:`~eventpose.geometry.mean_poses`);
    its inference time is then that of a batch of ``point_draws`` point sets, one pose.
    """

    entries = ckpt.sequences
    if len(sequences) != len(entries):
        raise ValueError(f"{len(sequences)} sequences for a run of {len(entries)}")
    fractions = sorted({float(f) for f in fractions})
    for f in fractions:
        if not 0.0 < f <= 1.0:
            raise InputError("a fraction of events must lie in (0, 1]", value=f)
    pipeline = pipeline_from_checkpoint(ckpt, device=device)
    device = torch_device(device)  # the model's device (a name the pipeline has checked)
    model, config, dc = pipeline.model, pipeline.config, pipeline.config.data

    draws = draw_options(pipeline.representation, pipeline.representation_options, point_draws)

    def predict(datasets):
        """The first draw's Prediction (with the MC spread, where there is one) and the poses
        (the mean over the draws)."""
        preds = [predict_poses(model, ds, batch_size=batch_size, device=device, mc_samples=mc_samples,
                               seed=config.seed, progress=progress) for ds in datasets]
        return preds[0], preds[0].poses if len(preds) == 1 else mean_poses(np.stack([p.poses for p in preds]))

    evaluations = []
    for entry, seq in zip(entries, sequences):
        name, split = entry.name, entry.recorded_split(ckpt.path)
        windows = sequence_windows(seq, **window_options(dc))
        _check_split(seq, windows, split, name)
        if len(split.test) == 0:
            raise InputError(f"the run's split of {name!r} has no test windows", path=ckpt.path)
        test = split.test if max_test_windows is None else thin_training(split.test, max_images=max_test_windows)

        def datasets(fraction: float):
            out = []
            for options in draws:
                spec = ShardSpec(pipeline.representation, options, fraction)
                shard = existing_shard(seq, windows, spec, dc.shards_dir) if dc.shards else None
                out.append(EventWindowDataset(seq, windows, test, representation=pipeline.representation,
                                              representation_options=options, fraction=fraction,
                                              input_size=pipeline.input_size, normalizer=pipeline.normalizer,
                                              channels=pipeline.channels, shard=shard))
            return out

        dss = datasets(1.0)
        ds = dss[0]
        pred, predicted = predict(dss)
        pos_err, ori_err = pose_errors(predicted, ds.poses)
        robustness = {}
        for f in fractions:
            if f == 1.0:
                robustness[f] = summarize_errors(pos_err, ori_err)
            else:
                subs = datasets(f)
                robustness[f] = summarize_errors(*pose_errors(predict(subs)[1], subs[0].poses))
        floor_figures, val_ratios, speeds = {}, None, {}
        labels = window_labels(windows, seq.poses).as_array()
        train_mean = mean_pose(labels[split.train]) if len(split.train) else None
        learned = predict_nearest_poses(model, ds, batch_size=batch_size, device=device)
        learned_errors = None if learned is None else pose_errors(learned, ds.poses)
        if floors:
            floor_figures = score_sequence_floors(seq, windows, split.train, test,
                                                  train_fraction=dc.fraction)[1.0]
            if learned_errors is not None:  # a retrieval run: its own descriptor's nearest training window
                floor_figures[LEARNED_FLOOR] = summarize_errors(*learned_errors)
            if len(split.val) and len(split.train):
                val_ratios = solvability(labels[split.train], labels[split.val])
            speeds = part_speeds(labels, windows.t_end, {"validation": split.val, "test": split.test})
        evaluations.append(SequenceEvaluation(name, ds.t.copy(), predicted, ds.poses.copy(), pos_err, ori_err,
                                              pred.position_std_m, pred.orientation_std_deg, robustness,
                                              floor_figures, split, val_ratios, speeds, train_mean,
                                              learned_errors))
        log.info("%s: %d test windows, median %.3f m %.2f deg", name, len(ds), np.median(pos_err), np.median(ori_err))

    inference_ms = time_inference(model, (pipeline.channels, *pipeline.input_size), batch_size=len(draws),
                                  repeats=time_inference_repeats, device=device)
    results = build_results(evaluations, model=ckpt.model_name, split=config.split, checkpoint=ckpt.path,
                            epoch=ckpt.epoch, inference_ms_batch1=inference_ms, fractions=fractions,
                            max_test_windows=max_test_windows, point_draws=len(draws))
    return Evaluation(results, evaluations)


def build_results(evaluations: list[SequenceEvaluation], *, model: str, split: str, checkpoint, epoch,
                  inference_ms_batch1: float, fractions, run: str | None = None,
                  max_test_windows: int | None = None, point_draws: int | None = None) -> Results:
    """results.json's record (module docstring; no "files" yet) of the sequences' evaluations:
    their summaries and average, the robustness study at ``fractions`` (each sequence must
    have them all), the floors where the sequences have them. ``checkpoint`` and ``epoch``:
    the run's (or one per run, merged); ``max_test_windows`` and ``point_draws``: one run's
    evaluation settings (None: a merged evaluation, which records neither)."""
    summaries = [e.summary() for e in evaluations]
    robustness = [{"fraction": f, "sequences": [{"name": e.name, **e.robustness[f]} for e in evaluations],
                   "average": average_summaries([e.robustness[f] for e in evaluations])} for f in fractions]
    return Results(model=model, split=split, run=run, checkpoint=checkpoint, epoch=epoch,
                   max_test_windows=max_test_windows, point_draws=point_draws, sequences=summaries,
                   average=average_summaries(summaries), inference_ms_batch1=inference_ms_batch1,
                   robustness=robustness, **floors_results(evaluations, split))


def floors_results(evaluations: list[SequenceEvaluation], split: str) -> dict:
    """results.json's "floors", "solvability" and "notes" (module docstring) from the sequences'
    floor figures; {} when no sequence has them. ``split``: the split's kind (the extrapolation
    note is for a novel split)."""
    scored = [e for e in evaluations if e.floors]
    if not scored:
        return {}
    floors = {}
    names = [name for name in floor_names(scored[0].floors) if all(name in e.floors for e in scored)]
    for name in names:
        entries = [{"name": e.name, "num_test": int(len(e.t)), **e.floors[name]} for e in scored]
        floors[name] = {"oracle": name == ORACLE_FLOOR, "sequences": entries, "average": average_summaries(entries)}
    ratios = {e.name: oracle_to_mean(e.floors) for e in scored}
    note = extrapolation_note(split, ratios, {e.name: e.floors["mean pose"] for e in scored})
    splits = [e.split for e in scored]
    thinning = {(s.train_stride, s.max_train_images) for s in splits}
    stride, maximum = thinning.pop() if len(thinning) == 1 else (None, None)
    fitted_on = fitted_on_text([len(s.train) for s in splits], train_stride=stride, max_train_images=maximum)
    model_average = average_summaries([e.summary() for e in scored])
    average_floors = {name: floors[name]["average"] for name in FLOORS}
    solvability = {
        "fitted_on": fitted_on,
        "sequences": [{"name": e.name, "num_train": int(len(e.split.train)), **ratios[e.name],
                       **_validation_ratios(e), **gap_closed_shares(e.summary(), e.floors)} for e in scored],
        "average": {**oracle_to_mean(average_floors), **gap_closed_shares(model_average, average_floors)},
        "extrapolation_threshold": EXTRAPOLATION_RATIO,
        "extrapolation": note is not None,
    }
    return {"floors": floors, "solvability": solvability, "notes": [] if note is None else [note]}


def _validation_ratios(evaluation: SequenceEvaluation) -> dict:
    """A solvability entry's "validation" (how the part was chosen) and its ratios oracle / mean
    pose ("validation_oracle_to_mean_position", "..._orientation"), beside the test part's."""
    ratios = evaluation.val_solvability or (None, None)
    return {"validation": evaluation.split.validation,
            **{f"validation_{key}": value for key, value in zip(RATIO_KEYS, ratios)}, **evaluation.part_speeds}


def merge_evaluations(evaluations: list[Evaluation]) -> Evaluation:
    """One evaluation of several runs of one model and split, one sequence each (the paper's
    protocol trains a model per sequence): their sequences side by side, the average over all of
    them, the robustness study per fraction, the floors of every sequence. "checkpoint" becomes
    the list of checkpoints."""
    if not evaluations:
        raise ValueError("no evaluations to merge")
    first = evaluations[0].results
    sequences = [e for ev in evaluations for e in ev.sequences]
    results = build_results(
        sequences, model=first.model, split=first.split, checkpoint=[ev.results.checkpoint for ev in evaluations],
        epoch=[ev.results.epoch for ev in evaluations],
        inference_ms_batch1=float(np.median([ev.results.inference_ms_batch1 for ev in evaluations])),
        fractions=[r["fraction"] for r in first.robustness])
    return Evaluation(results, sequences)


# ------------------------------------------------------------------------------------- writing
def _file_stem(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "sequence"


def write_poses(path: str | os.PathLike, t: np.ndarray, poses: np.ndarray) -> Path:
    """Poses (N, 7) at times ``t`` (N,) s, in groundtruth.txt format (``t px py pz qx qy qz qw``,
    t with 9 decimals, the rest exact), atomically."""
    return text.write_atomic(path, [format_pose_lines(PoseArray.from_array(t, poses))])


def write_evaluation(evaluation: Evaluation, out_dir: str | os.PathLike, *, plots: bool = True,
                     metrics_csv: str | os.PathLike | None = None) -> dict:
    """Write an evaluation's files into the folder ``out_dir`` (see the module docstring), which
    appears whole when complete and replaces an earlier evaluation whole, so that no file of
    the old one (plots, robustness.csv) is left beside the new
    (:func:`eventpose.atomic.atomic_folder`); returns ``{"results_json", "table_md",
    "table_csv", "robustness_csv", "predictions": {seq: file}, "plots": [files]}``, file names
    relative to ``out_dir``. Without matplotlib (the ``plots`` extra) there are no plots, and a
    warning says so once."""

    with atomic_folder(out_dir, force=True) as out:
        return _write_evaluation_files(evaluation, out, plots=plots, metrics_csv=metrics_csv)


def _write_evaluation_files(evaluation: Evaluation, out: Path, *, plots: bool, metrics_csv) -> dict:
    results = evaluation.results.to_dict()
    files: dict = {"results_json": "results.json", "table_md": "table.md", "table_csv": "table.csv",
                   "predictions": {}, "plots": []}
    stems = {e.name: _file_stem(e.name) for e in evaluation.sequences}
    for e in evaluation.sequences:
        name = f"{stems[e.name]}_poses.txt"
        write_poses(out / name, e.t, e.predicted)
        files["predictions"][e.name] = name
    markdown = format_markdown(results_table(results))
    floors = floors_table([results])
    if floors is not None:
        markdown += "\n" + format_markdown(floors)
    if results.get("robustness"):
        rtable = robustness_table(results)
        markdown += "\n" + format_markdown(rtable)
        atomic_write_text(out / "robustness.csv", format_tidy_csv(ROBUSTNESS_COLUMNS, tidy_robustness(results)))
        files["robustness_csv"] = "robustness.csv"
    markdown += f"\ninference: {results['inference_ms_batch1']:.2f} ms per image (batch 1)\n"
    atomic_write_text(out / "table.md", markdown)
    atomic_write_text(out / "table.csv", format_tidy_csv(TIDY_COLUMNS, tidy_results(results)))
    if plots and _can_plot():
        files["plots"] = _write_plots(evaluation, out, stems, metrics_csv)
    write_json(dataclasses.replace(evaluation.results, files=files).to_dict(), out / "results.json")
    return files


def _can_plot() -> bool:
    """True where matplotlib imports; else False, and a warning (once a process) naming the extra."""
    missing = plots.missing_matplotlib()
    if missing is not None:
        _warn_once(f"{missing}; the tables are written without the plots")
    return missing is None


@functools.cache
def _warn_once(message: str) -> None:
    log.warning("%s", message)


def _write_plots(evaluation: Evaluation, out: Path, stems: dict, metrics_csv) -> list[str]:
    results = evaluation.results
    label = f"{results.model}, {results.split} split"
    written = []
    errors = {e.name: (e.position_error_m, e.orientation_error_deg) for e in evaluation.sequences}
    plots.plot_error_boxplots(errors, out / "errors_boxplot.png", title=f"test errors: {label}")
    written.append("errors_boxplot.png")
    fractions = [r["fraction"] for r in results.robustness]
    if fractions:
        medians = {e.name: (np.array([e.robustness[f]["median_position_m"] for f in fractions]),
                            np.array([e.robustness[f]["median_orientation_deg"] for f in fractions]))
                   for e in evaluation.sequences}
        plots.plot_robustness(fractions, medians, out / "robustness.png", title=f"robustness: {label}")
        written.append("robustness.png")
    for e in evaluation.sequences:
        name = f"{stems[e.name]}_trajectory.png"
        plots.plot_trajectory(e.t, e.predicted, e.groundtruth, out / name, mean_pose=e.mean_pose,
                              title=f"{e.name}: {label}, {len(e.t)} test windows"
                                    + ("; the mean pose (floor) dashed" if e.mean_pose is not None else ""))
        written.append(name)
    if metrics_csv is not None and Path(metrics_csv).is_file():
        try:
            plots.plot_training_curves(metrics_csv, out / "training_curves.png", title=f"training: {label}")
            written.append("training_curves.png")
        except ValueError as err:  # a run killed before its first epoch has only a header
            log.warning("no training curves: %s", err)
    return written


def evaluate_run(
    run: str | os.PathLike,
    *,
    data: list | None = None,
    fractions=DEFAULT_FRACTIONS,
    device: str = "cpu",
    mc_samples: int | None = None,
    batch_size: int = 64,
    write: bool = True,
    plots: bool = True,
    progress: bool = False,
    max_test_windows: int | None = None,
    groundtruth: list | None = None,
    groundtruth_topic: str | None = None,
    point_draws: int = 1,
) -> dict:
    """Evaluate the run folder (or checkpoint file) ``run`` on its test split (at most
    ``max_test_windows`` of its windows, evenly spaced, when given); results.json's
    dict (see the module docstring). ``data`` overrides the checkpoint's sequence paths (matched
    by name; positionally for a one-sequence run). A sequence trained with a separate
    ground-truth file reads that file again, with the pose topic it was read with (the checkpoint
    records both); ``groundtruth`` names others, one per ``data`` path in its order (without
    ``data``: one per run sequence), and ``groundtruth_topic`` the pose topic of every
    ground-truth bag, given or recorded. ``point_draws``: as in :func:`evaluate_checkpoint`. With
    ``write``, RUN/eval/ is written and the
    dict gains "files" (relative to RUN/eval) and "eval_dir". InputError for a run without a
    checkpoint or data that does not match the run."""

    folder, ckpt_path = find_checkpoint(run)
    ckpt = load_checkpoint(ckpt_path)
    if point_draws != 1:
        try:
            draw_options(ckpt.config.data.representation, {}, point_draws)
        except ValueError as err:
            raise InputError(str(err), path=ckpt_path) from None
    paths = _resolve_sequence_paths(ckpt, data)
    truths = _resolve_groundtruth_paths(ckpt, data, paths, groundtruth, groundtruth_topic)
    sizes = [(e.width, e.height) for e in ckpt.sequences]
    sequences = [read_sequence(p, sensor_size=size if None not in size else None, groundtruth=gt,
                               groundtruth_topic=topic) for p, size, (gt, topic) in zip(paths, sizes, truths)]
    evaluation = evaluate_checkpoint(ckpt, sequences, fractions=fractions, device=device, mc_samples=mc_samples,
                                     batch_size=batch_size, progress=progress, max_test_windows=max_test_windows,
                                     point_draws=point_draws)
    evaluation = dataclasses.replace(evaluation, results=dataclasses.replace(evaluation.results, run=str(folder)))
    results = evaluation.results.to_dict()
    if write:
        paths = RunFolder.of(folder)
        results["files"] = write_evaluation(evaluation, paths.eval, plots=plots, metrics_csv=paths.metrics)
        results["eval_dir"] = str(paths.eval)
    return results


# ------------------------------------------------------------------------------------- scoring
def score_poses(poses_path: str | os.PathLike, gt_path: str | os.PathLike) -> dict:
    """Score a poses file (groundtruth.txt format) against ground truth interpolated at its
    times (linear position, slerp rotation). Poses outside the ground truth's time span are
    dropped and counted. Returns {"poses", "groundtruth", "num_poses", "num_scored",
    "num_dropped", the four figures (m, deg)}; InputError when no pose can be scored."""

    poses = read_groundtruth(poses_path)
    gt = read_groundtruth(gt_path)
    inside = (poses.t >= gt.t[0]) & (poses.t <= gt.t[-1])
    if not inside.any():
        raise InputError(f"no pose lies within the ground truth's span [{gt.t[0]:.6f}, {gt.t[-1]:.6f}] s "
                         f"(poses span [{poses.t[0]:.6f}, {poses.t[-1]:.6f}] s)", path=poses_path)
    scored = poses.take(inside)
    reference = interpolate_poses(gt, scored.t)
    pos_err, ori_err = pose_errors(scored.as_array(), reference.as_array())
    return {
        "poses": os.fspath(poses_path),
        "groundtruth": os.fspath(gt_path),
        "num_poses": int(len(poses)),
        "num_scored": int(inside.sum()),
        "num_dropped": int((~inside).sum()),
        **summarize_errors(pos_err, ori_err),
    }
