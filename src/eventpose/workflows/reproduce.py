"""`eventpose reproduce`: the paper's whole protocol on a folder of sequences.

Table I: one model per sequence on the random split of shapes_rotation, boxes_translation,
shapes_translation, dynamic_6dof, hdr_poster and poster_translation. Table II: one model per
sequence on the novel split of shapes_rotation, shapes_translation and shapes_6dof. The folder
may hold the real Event Camera Dataset (folders or .zip files named as the dataset names them)
or a simulated suite (``eventpose simulate-suite``); sequences that are missing are skipped and
said so.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from eventpose.config import TrainConfig, default_recipe, load_config
from eventpose.data.splits import PAPER_NOVEL_SPLIT, PAPER_RANDOM_SPLIT, SPLIT_KINDS
from eventpose.errors import InputError
from eventpose.evaluation.evaluate import (
    evaluate_checkpoint,
    merge_evaluations,
    write_evaluation,
)
from eventpose.io import find_source, read_sequence
from eventpose.runs.checkpoint import load_checkpoint
from eventpose.runs.folder import RunFolder, find_checkpoint
from eventpose.training.train import check_model, train

log = logging.getLogger(__name__)

#: the paper's experiments, by the dataset's folder names
RANDOM_SPLIT_SEQUENCES = PAPER_RANDOM_SPLIT
NOVEL_SPLIT_SEQUENCES = PAPER_NOVEL_SPLIT
#: other spellings met in the wild (the paper's table says box_translation)
ALIASES = {"boxes_translation": ("box_translation",)}

#: --quick: what makes the protocol runnable on a CPU in minutes per sequence
QUICK_OVERRIDES = ["optim.epochs=4"]


@dataclass(frozen=True)
class Experiment:
    split: str
    name: str
    path: Path


def find_sequence(data_dir: Path, name: str) -> Path | None:
    """The source of sequence ``name`` in ``data_dir`` (:func:`eventpose.io.find_source`: a
    sequence or ROS 2 bag folder, a .zip, a ROS bag, an HDF5 or a camera file), or of an alias."""
    return next(filter(None, (find_source(data_dir, c) for c in (name, *ALIASES.get(name, ())))), None)


def plan_experiments(data_dir: str | os.PathLike, splits: tuple[str, ...] = SPLIT_KINDS) -> list[Experiment]:
    """The experiments whose sequences are in ``data_dir``; InputError if there are none."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise InputError("not a folder of sequences", path=data_dir)
    plan = []
    for split, names in (("random", RANDOM_SPLIT_SEQUENCES), ("novel", NOVEL_SPLIT_SEQUENCES)):
        if split not in splits:
            continue
        for name in names:
            path = find_sequence(data_dir, name)
            if path is None:
                log.warning("%s: no %s (folder or .zip); skipped", data_dir, name)
            else:
                plan.append(Experiment(split, name, path))
    if not plan:
        raise InputError(f"none of the paper's sequences is here ({', '.join(RANDOM_SPLIT_SEQUENCES + ('shapes_6dof',))})",
                         path=data_dir)
    return plan


def reproduce(
    data_dir: str | os.PathLike,
    model: str,
    out: str | os.PathLike,
    *,
    config: str | os.PathLike | None = None,
    overrides: list[str] | None = None,
    quick: bool = False,
    splits: tuple[str, ...] = SPLIT_KINDS,
    progress: bool = True,
    say: Callable[[str], None] = lambda s: None,
    jobs: int = 1,
) -> dict:
    """Train and evaluate one ``model`` per sequence and split; write ``out/<split>/<seq>/`` run
    folders and the two tables ``out/table_random.*`` and ``out/table_novel.*`` with plots.
    A run whose best checkpoint exists is evaluated again, not retrained (delete it to redo it).
    ``config`` (a recipe's name or a TOML file) trains every run; without it each split takes
    the model's default recipe (:func:`eventpose.config.default_recipe`), as ``train`` does.
    ``jobs`` > 1 trains that many runs at once, one a worker process (:func:`train_runs`).
    Returns {"random": results, "novel": results} in results.json's schema."""

    if jobs < 1:
        raise InputError("--jobs must be at least 1", value=jobs)
    out = Path(out)
    plan = plan_experiments(data_dir, splits)
    extra = (QUICK_OVERRIDES if quick else []) + list(overrides or []) + [f'model.name="{model}"']
    runs: list[RunTask] = []
    for exp in plan:
        run = out / exp.split / exp.name
        if RunFolder.of(run).best.exists():
            say(f"[{exp.split}] {exp.name}: trained already, evaluating {run}")
            continue
        recipe = config if config is not None else default_recipe(model, exp.split)
        cfg = load_config(recipe, extra + [f'split="{exp.split}"'])
        check_model(cfg, source=str(recipe))  # a bad model name or option: before any sequence is read
        say(f"[{exp.split}] {exp.name}: training {model} ({cfg.optim.epochs} epochs) -> {run}")
        runs.append(RunTask(exp.path, cfg.to_dict(), run))
    train_runs(runs, jobs=jobs, progress=progress, say=say)
    results = {}
    for split in splits:
        evaluations = []
        for exp in (e for e in plan if e.split == split):
            seq = read_sequence(exp.path, progress=progress)
            folder, ckpt_path = find_checkpoint(out / split / exp.name)
            evaluation = evaluate_checkpoint(load_checkpoint(ckpt_path), [seq], progress=progress)
            evaluation = dataclasses.replace(evaluation, results=dataclasses.replace(evaluation.results, run=str(folder)))
            paths = RunFolder.of(folder)
            write_evaluation(evaluation, paths.eval, metrics_csv=paths.metrics)
            evaluations.append(evaluation)
        if evaluations:
            merged = merge_evaluations(evaluations)
            files = write_evaluation(merged, out / f"table_{split}")
            results[split] = {**dataclasses.replace(merged.results, files=files).to_dict(),
                              "eval_dir": str(out / f"table_{split}")}
    return results


@dataclass(frozen=True)
class RunTask:
    """One training of the protocol: the sequence, the resolved config (a dict) and the run folder."""

    sequence: Path
    config: dict
    run: Path


def train_runs(runs: list[RunTask], *, jobs: int = 1, progress: bool = True,
               say: Callable[[str], None] = lambda s: None) -> None:
    """Train every run of ``runs`` (each started over: one that did not finish starts again).

    ``jobs`` > 1 trains that many at once, one a spawned worker process: a worker of a CUDA
    config takes the GPU ``cuda:(slot % GPUs)`` (slot: the worker's number), so ``jobs`` equal to
    the number of GPUs puts one training on each; on a CPU each worker gets ``cores // jobs``
    torch threads unless the config sets ``threads``. The runs are independent, so the result is
    the same as one after the other (a run's randomness comes from its config's seeds)."""
    if jobs <= 1 or len(runs) <= 1:
        for task in runs:
            _train_run(task, progress)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    context = multiprocessing.get_context("spawn")
    slots = context.Queue()
    for slot in range(jobs):
        slots.put(slot)
    say(f"training {len(runs)} runs in {min(jobs, len(runs))} worker processes")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context, initializer=_start_worker,
                             initargs=(slots, jobs)) as pool:
        pending = {pool.submit(_train_run, task, False): task for task in runs}
        for done in as_completed(pending):
            done.result()  # a failed training fails the protocol, with its own error
            say(f"trained {pending[done].run}")


#: in a worker process of train_runs: its number (0 .. jobs - 1), which picks its GPU
_worker_slot: int | None = None


def _start_worker(slots, jobs: int) -> None:
    import torch

    global _worker_slot
    _worker_slot = slots.get()
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // jobs))  # a config's threads, if set, wins in train


def _train_run(task: RunTask, progress: bool) -> None:
    cfg = TrainConfig.from_dict(task.config)
    if _worker_slot is not None and cfg.device == "cuda":  # in a worker of train_runs: its own GPU
        import torch

        if torch.cuda.is_available():
            cfg = dataclasses.replace(cfg, device=f"cuda:{_worker_slot % torch.cuda.device_count()}")
    train(cfg, [read_sequence(task.sequence, progress=progress)], task.run, progress=progress, force=True)
