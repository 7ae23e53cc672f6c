"""Training: one model on the training split of one or more sequences, checkpoints chosen on
the validation part, resumable.

``train(config, sequences, out)`` writes the run folder of DESIGN.md::

    RUN/config.toml  RUN/split.json  RUN/metrics.csv  RUN/checkpoints/{last,best}.pt

The split comes from ``config.split_seed`` (:func:`run_split`) and the model's randomness
(initialisation, dropout, shuffling) from ``config.seed``, so runs that differ only in ``seed``
train and test on the same windows. The model's randomness runs inside a forked RNG scope, so the
caller's global RNG is untouched, and the RNG state goes into every checkpoint: a resumed run
continues exactly as an uninterrupted one would.

The recorded split (split.json, each checkpoint's "sequences") holds in ``train`` exactly the
windows that trained (after ``data.train_stride`` / ``data.max_train_images``); the target
normaliser and the evaluation's floors are fitted on those.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from eventpose.atomic import atomic_write_text
from eventpose.checkpoint import load_checkpoint, save_checkpoint
from eventpose.config import TrainConfig, resumed_config, save_config
from eventpose.data import EventWindowDataset, PoseNormalizer
from eventpose.device import torch_device
from eventpose.errors import InputError
from eventpose.metrics import pose_errors, summarize_errors
from eventpose.predict import outputs_to_poses
from eventpose.runs import locked_run, start_run
from eventpose.splits import Split, make_split
from eventpose.summary import sequence_windows
from eventpose.types import Sequence

log = logging.getLogger(__name__)

METRICS_FIELDS = ["epoch", "train_loss", "val_median_position_m", "val_median_orientation_deg",
                  "val_mean_position_m", "val_mean_orientation_deg", "val_score", "lr",
                  "images_per_s", "elapsed_s"]


@dataclass
class TrainData:
    """Per-sequence splits and datasets of a run."""

    sequences: list[Sequence]
    splits: list[Split]
    normalizer: PoseNormalizer
    train: list[EventWindowDataset]
    val: list[EventWindowDataset]


def validation_score(summary: dict) -> float:
    """What the best checkpoint minimises: median position error (m) + median orientation
    error (rad), so 0.05 m weighs like 2.9 degrees."""
    return summary["median_position_m"] + math.radians(summary["median_orientation_deg"])


def run_split(config: TrainConfig, num_windows: int, position: int = 0) -> Split:
    """The split a run with ``config`` makes of its ``position``-th sequence (``num_windows``
    windows): kind ``config.split``, seed ``config.split_seed + position``, the data section's
    fractions and thinning. The model's seed plays no part."""
    dc = config.data
    return make_split(num_windows, config.split, seed=config.split_seed + position, train_fraction=dc.train_fraction,
                      val_fraction=dc.val_fraction, train_stride=dc.train_stride,
                      max_train_images=dc.max_train_images)


def prepare_data(config: TrainConfig, sequences: list[Sequence], model: torch.nn.Module,
                 splits: list[Split] | None = None, normalizer: PoseNormalizer | None = None) -> TrainData:
    """Splits (made by :func:`run_split` unless given), the normaliser (fitted on the windows
    that train only, unless given) and the train/val datasets shaped for ``model``."""
    dc = config.data
    windows = [sequence_windows(seq, max_gap_s=dc.max_gap_s) for seq in sequences]
    if splits is None:
        splits = [run_split(config, len(w), i) for i, w in enumerate(windows)]
    for seq, w, split in zip(sequences, windows, splits):
        if len(split.train) == 0:
            raise InputError(f"no training windows ({len(w)} windows in all)", path=seq.path or seq.name)
    if normalizer is None:
        if config.loss.normalize_targets:
            train_poses = np.concatenate([seq.poses.as_array()[w.label_index[s.train]]
                                          for seq, w, s in zip(sequences, windows, splits)])
            normalizer = PoseNormalizer.fit(train_poses)
        else:
            normalizer = PoseNormalizer.identity()
    common = dict(representation=dc.representation, representation_options=dc.representation_options,
                  input_size=model.input_size, normalizer=normalizer, channels=_input_channels(config, model))
    from eventpose.augment import Augmentation

    augmentation = Augmentation.from_dict(dc.augment)
    train = [EventWindowDataset(seq, w, s.train, fraction=dc.fraction, augmentation=augmentation, **common)
             for seq, w, s in zip(sequences, windows, splits)]
    val = [EventWindowDataset(seq, w, s.val, **common) for seq, w, s in zip(sequences, windows, splits) if len(s.val)]
    return TrainData(sequences, splits, normalizer, train, val)


def _input_channels(config: TrainConfig, model: torch.nn.Module) -> int:
    return int(config.data.channels or model.model_args.get("in_channels", 1))


def build_model(config: TrainConfig, sequences_channels: int) -> torch.nn.Module:
    from eventpose.models import create_model

    options = dict(config.model.options)
    options.setdefault("in_channels", config.data.channels or sequences_channels)
    return create_model(config.model.name, **options)


def build_optimizer(config: TrainConfig, params, steps_per_epoch: int):
    oc = config.optim
    if oc.optimizer == "adamw":
        opt = torch.optim.AdamW(params, lr=oc.lr, weight_decay=oc.weight_decay)
    elif oc.optimizer == "sgd":
        opt = torch.optim.SGD(params, lr=oc.lr, momentum=oc.momentum, weight_decay=oc.weight_decay)
    else:
        raise InputError(f"unknown optimizer {oc.optimizer!r}; known: adamw, sgd", path="config")
    total = max(1, oc.epochs * steps_per_epoch)
    if oc.schedule == "onecycle":
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=oc.lr, total_steps=total, pct_start=0.15)
    elif oc.schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total)
    elif oc.schedule == "constant":
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: 1.0)
    else:
        raise InputError(f"unknown schedule {oc.schedule!r}; known: onecycle, cosine, constant", path="config")
    return opt, sched


def _num_batches(num: int, batch_size: int) -> int:
    """How many batches :func:`_batches` yields for ``num`` samples."""
    full, rest = divmod(num, batch_size)
    return full + (1 if rest > 1 or (rest == 1 and full == 0) else 0)


def _batches(datasets: list[EventWindowDataset], batch_size: int, rng: np.random.Generator):
    """Shuffled batches over several datasets: lists of (dataset index, positions)."""
    owner = np.concatenate([np.full(len(d), i) for i, d in enumerate(datasets)])
    position = np.concatenate([np.arange(len(d)) for d in datasets])
    order = rng.permutation(len(owner))
    for start in range(0, len(order), batch_size):
        pick = order[start:start + batch_size]
        if len(pick) == 1 and batch_size > 1 and len(order) > 1:
            continue  # a ragged tail of one breaks BatchNorm: skip it
        yield [(int(i), position[pick][owner[pick] == i]) for i in np.unique(owner[pick])]


def _batch_tensors(datasets, parts, device, rng: np.random.Generator | None = None):
    x = torch.cat([datasets[i].images(pos, rng) for i, pos in parts]).to(device, non_blocking=True)
    y = torch.cat([datasets[i].targets(pos) for i, pos in parts]).to(device, non_blocking=True)
    return x, y


@torch.no_grad()
def validate(model: torch.nn.Module, datasets: list[EventWindowDataset], *, device="cpu", batch_size: int = 64) -> dict:
    """Median/mean errors (m, deg) of ``model`` on ``datasets``' windows (deterministic pass)."""
    model.eval()
    pos, ori = [], []
    for ds in datasets:
        for start in range(0, len(ds), batch_size):
            p = np.arange(start, min(start + batch_size, len(ds)))
            out = model(ds.images(p).to(device)).float().cpu().numpy()
            e_p, e_o = pose_errors(outputs_to_poses(out, ds.normalizer), ds.poses[p])
            pos.append(e_p)
            ori.append(e_o)
    return summarize_errors(np.concatenate(pos), np.concatenate(ori))


def train(
    config: TrainConfig,
    sequences: list[Sequence],
    out: str | os.PathLike,
    *,
    resume: bool = False,
    init: str | os.PathLike | None = None,
    progress: bool = True,
    on_epoch: Callable[[dict], None] | None = None,
    resume_keys: list[str] | None = None,
    force: bool = False,
) -> dict:
    """Train ``config.model`` on ``sequences`` and write the run folder ``out``.

    ``resume`` continues from ``out/checkpoints/last.pt``: its config, split and state win over
    the arguments, except the settings of ``config`` named in ``resume_keys`` (the ones the user
    set explicitly; None: all of them) that differ and that a resumed run may change
    (:data:`eventpose.config.RESUMABLE_KEYS`, such as more ``optim.epochs``; another one is an
    InputError); the result's ``changes`` lists them. ``init`` starts from another
    checkpoint's weights (matching names and shapes; the rest stay initialised). ``on_epoch``
    receives each metrics row. Returns the last metrics row plus the checkpoint paths.

    The run folder is locked while the training writes it (:func:`eventpose.runs.locked_run`: a
    second training on it is an InputError naming the holder). Without ``resume``, a folder that
    holds a run already is an InputError unless ``force``, which starts it over.
    """
    with locked_run(out):
        if not resume:
            start_run(out, force=force)
        return _train_run(config, sequences, Path(out), resume=resume, init=init, progress=progress,
                          on_epoch=on_epoch, resume_keys=resume_keys)


def _train_run(config: TrainConfig, sequences: list[Sequence], out: Path, *, resume: bool,
               init: str | os.PathLike | None, progress: bool, on_epoch: Callable[[dict], None] | None,
               resume_keys: list[str] | None) -> dict:
    """:func:`train`, in the locked folder."""
    ckpt_dir = out / "checkpoints"
    last_path, best_path = ckpt_dir / "last.pt", ckpt_dir / "best.pt"
    state, changes = None, []
    if resume:
        if not last_path.exists():
            raise InputError("no checkpoint to resume from", path=last_path)
        state = load_checkpoint(last_path)
        config, changes = _resumed_config(state, config, resume_keys, last_path)
    if config.threads:
        torch.set_num_threads(int(config.threads))
    device = torch_device(config.device)
    ckpt_dir.mkdir(parents=True, exist_ok=True)

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        from eventpose.representations import num_channels

        model = build_model(config, num_channels(config.data.representation, **config.data.representation_options))
        if init is not None:
            _load_matching_weights(model, load_checkpoint(init))
        splits = normalizer = None
        if state is not None:
            model.load_state_dict(state["model_state"])
            splits = [Split.from_dict(s["split"]) for s in state["sequences"]]
            normalizer = PoseNormalizer.from_dict(state["normalizer"])
        data = prepare_data(config, sequences, model, splits, normalizer)
        model.to(device)

        from eventpose.losses import build_loss

        # the learned weighting has no beta: it learns the balance itself
        loss_options = {"beta": config.loss.beta} if config.loss.beta is not None and config.loss.name != "learned" else {}
        loss_fn = build_loss(config.loss.name, **loss_options).to(device)
        params = list(model.parameters()) + list(loss_fn.parameters())
        steps_per_epoch = max(1, _num_batches(sum(len(d) for d in data.train), config.optim.batch_size))
        optimizer, scheduler = build_optimizer(config, params, steps_per_epoch)
        start_epoch, best = 0, math.inf
        if state is not None:
            optimizer.load_state_dict(state["optimizer_state"])
            scheduler.load_state_dict(state["scheduler_state"])
            if state.get("loss_state"):
                loss_fn.load_state_dict(state["loss_state"])
            torch.set_rng_state(state["rng_state"])
            start_epoch, best = int(state["epoch"]), _reconcile_best(state, best_path)
            _truncate_metrics(out / "metrics.csv", start_epoch)
        else:
            save_config(config, out / "config.toml")
            split_doc = {"sequences": [_sequence_entry(s, sp, config) for s, sp in zip(sequences, data.splits)]}
            atomic_write_text(out / "split.json", json.dumps(split_doc))
            _reset_metrics(out / "metrics.csv")

        row: dict = dict(state.get("metrics") or {}) if state is not None else {}
        board = _tensorboard(out)
        # one bar for the whole run, so its ETA is the run's
        bar = _progress(steps_per_epoch * (config.optim.epochs - start_epoch), progress)
        t_run = time.perf_counter()
        for epoch in range(start_epoch + 1, config.optim.epochs + 1):
            model.train()
            rng = np.random.default_rng([config.seed, epoch])
            batches = list(_batches(data.train, config.optim.batch_size, rng))
            augment_rng = np.random.default_rng([config.seed, epoch, 1])  # its own stream: batches stay as before
            total_loss, seen, t0 = 0.0, 0, time.perf_counter()
            if bar is not None:
                bar.set_description(f"epoch {epoch}/{config.optim.epochs}")
            for parts in batches:
                x, y = _batch_tensors(data.train, parts, device, augment_rng)
                with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=config.amp):
                    loss = loss_fn(model(x), y)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if config.optim.grad_clip:
                    torch.nn.utils.clip_grad_norm_(params, config.optim.grad_clip)
                optimizer.step()
                if scheduler.last_epoch < getattr(scheduler, "total_steps", math.inf):
                    scheduler.step()  # a resumed one-cycle run that was given more epochs holds its last lr
                total_loss += loss.item() * len(x)
                seen += len(x)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{total_loss / seen:.4f}", img_s=f"{seen / (time.perf_counter() - t0):.0f}",
                                    refresh=False)
            elapsed = time.perf_counter() - t0
            row = {"epoch": epoch, "train_loss": total_loss / max(seen, 1), "lr": optimizer.param_groups[0]["lr"],
                   "images_per_s": seen / max(elapsed, 1e-9), "elapsed_s": time.perf_counter() - t_run}
            is_best = False
            if data.val and (epoch % config.eval_every == 0 or epoch == config.optim.epochs):
                summary = validate(model, data.val, device=device)
                score = validation_score(summary)
                row.update({f"val_{k}": v for k, v in summary.items()}, val_score=score)
                is_best = score < best
                best = min(best, score)
            elif not data.val:
                is_best = True  # nothing to choose on: the latest is the best we know
            _append_metrics(out / "metrics.csv", row)
            if board is not None:
                for key, value in row.items():
                    if key != "epoch":
                        board.add_scalar(key, value, epoch)
                board.flush()
            ckpt = {
                "model_args": model.model_args, "model_state": model.state_dict(), "config": config.to_dict(),
                "normalizer": data.normalizer.to_dict(),
                "sequences": [_sequence_entry(s, sp, config) for s, sp in zip(sequences, data.splits)],
                "epoch": epoch, "optimizer_state": optimizer.state_dict(), "scheduler_state": scheduler.state_dict(),
                "loss_state": loss_fn.state_dict() or None, "rng_state": torch.get_rng_state(),
                "best_val": best, "metrics": row,
            }
            if is_best:  # best first: last.pt records this best only once best.pt holds it
                save_checkpoint(ckpt, best_path)
            save_checkpoint(ckpt, last_path)
            if on_epoch is not None:
                on_epoch(row)
            log.info("epoch %d: %s", epoch, row)
        if board is not None:
            board.close()
        if bar is not None:
            bar.close()
    return {**row, "run": str(out), "last": str(last_path), "best": str(best_path), "changes": changes}


def _resumed_config(state: dict, requested: TrainConfig, keys: list[str] | None, last_path: Path):
    """(config, changes) of a resumed run (see :func:`eventpose.config.resumed_config`); more
    epochs than the run has finished, or as many (nothing left to train)."""
    recorded = TrainConfig.from_dict(state["config"], source=str(last_path))
    config, changes = resumed_config(recorded, requested, keys, source=str(last_path))
    if config.optim.epochs < int(state["epoch"]):
        raise InputError(f"the run has finished {state['epoch']} epochs already; optim.epochs must be at least that",
                         path=last_path, value=config.optim.epochs)
    for change in changes:
        log.info("resuming %s with %s", last_path, change)
    return config, changes


def _reconcile_best(state: dict, best_path: Path) -> float:
    """The best validation score a resumed run goes on from: last.pt's record of it, checked
    against what best.pt holds (its own ``best_val``). A run killed while best.pt was written
    (by an older eventpose that wrote last.pt first) records a best that best.pt lacks: when
    last.pt is that best, it becomes best.pt again; otherwise the score of the best.pt there is
    (none: infinity) is the one to beat, so the next better epoch writes best.pt."""
    recorded = float(state["best_val"])
    try:
        on_disk = float(load_checkpoint(best_path).get("best_val", math.inf)) if best_path.exists() else math.inf
    except InputError:
        on_disk = math.inf
    if on_disk <= recorded or not math.isfinite(recorded):
        return recorded
    metrics = state.get("metrics") or {}
    if metrics.get("val_score") is not None and float(metrics["val_score"]) == recorded:
        log.warning("%s lacks the best model last.pt records (epoch %s); writing it again", best_path, state["epoch"])
        save_checkpoint({k: v for k, v in state.items() if k not in ("format", "path")}, best_path)
        return recorded
    log.warning("%s lacks the best model last.pt records (score %.6g); the next better epoch replaces it",
                best_path, recorded)
    return on_disk


def _sequence_entry(seq: Sequence, split: Split, config: TrainConfig) -> dict:
    """What a run records of a training sequence: enough to read it again the same way, its
    ground-truth interval ``window_s`` (the median, s; the relocalizer's default window), the
    run's ``split_seed`` and the split (with the windows that trained and the thinning)."""
    path = None if seq.path is None else str(Path(seq.path).resolve())
    window_s = None
    if seq.poses is not None and len(seq.poses) > 1:
        # to the nanosecond: the float noise of the stamps would make 0.005 into 0.0050000000000000044
        window_s = round(float(np.median(np.diff(seq.poses.t))), 9)
    return {"name": seq.name, "path": path, "width": seq.width, "height": seq.height, "window_s": window_s,
            "split_seed": config.split_seed, "split": split.to_dict()}


def _load_matching_weights(model: torch.nn.Module, ckpt: dict) -> None:
    own = model.state_dict()
    take = {k: v for k, v in ckpt["model_state"].items() if k in own and own[k].shape == v.shape}
    skipped = sorted(set(own) - set(take))
    if not take:
        raise InputError("no weights match this model", path=ckpt.get("path"))
    if skipped:
        log.warning("--init: %d of %d tensors not taken from %s (names or shapes differ)", len(skipped), len(own), ckpt.get("path"))
    model.load_state_dict({**own, **take})


def _tensorboard(out: Path):
    """A TensorBoard writer into RUN/tensorboard when the tensorboard package is installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(log_dir=str(out / "tensorboard"))


def _progress(total_steps: int, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total_steps, unit="batch", dynamic_ncols=True)


def _reset_metrics(path: Path) -> None:
    atomic_write_text(path, ",".join(METRICS_FIELDS) + "\n")


def _truncate_metrics(path: Path, last_epoch: int) -> None:
    """Drop rows after ``last_epoch`` (written by a run killed before its checkpoint)."""
    if not path.exists():
        return _reset_metrics(path)
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(r["epoch"]) <= last_epoch]
    _reset_metrics(path)
    for r in rows:
        _append_metrics(path, r)


def _append_metrics(path: Path, row: dict) -> None:
    with open(path, "a", newline="") as f:
        csv.DictWriter(f, METRICS_FIELDS, extrasaction="ignore").writerow(row)
