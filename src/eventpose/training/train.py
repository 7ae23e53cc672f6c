"""Training: one model on the training split of one or more sequences, checkpoints chosen on
the validation part, resumable.

``train(config, sequences, out)`` writes the run folder (:mod:`eventpose.runs.folder`)::

    RUN/config.toml  RUN/split.json  RUN/metrics.csv  RUN/checkpoints/{last,best}.pt

The split comes from ``config.split_seed`` (:func:`run_split`) and the model's randomness
(initialisation, dropout, shuffling) from ``config.seed``, so runs that differ only in ``seed``
train and test on the same windows. The model's randomness runs inside a forked RNG scope, so the
caller's global RNGs are untouched, and the RNG states (the CPU's and, on CUDA, each GPU's) go
into every checkpoint: a resumed run continues exactly as an uninterrupted one would (on a GPU
bit for bit with ``deterministic = true`` only: cuDNN's fastest kernels are not deterministic).

The recorded split (split.json, each checkpoint's "sequences") holds in ``train`` exactly the
windows that trained (after ``data.train_stride`` / ``data.max_train_images``); the target
normaliser and the evaluation's floors are fitted on those.

A run is :func:`restore_or_start` (a new run, or the one in the folder from its last.pt), then
:func:`train_epoch` and :func:`make_checkpoint` once an epoch. Under torchrun it is one
DistributedDataParallel training (:mod:`eventpose.training.distributed`): the global batch is
``optim.batch_size``, split across the processes (:mod:`eventpose.training.batches`), so the steps and
the schedule do not depend on how many there are, and a run resumes on another number.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from eventpose.config import (
    TrainConfig,
    resumed_config,
    save_config,
    speed_augmentation,
    window_options,
)
from eventpose.data.augment import Augmentation
from eventpose.data.datasets import EventWindowDataset, PoseNormalizer
from eventpose.data.representations import num_channels
from eventpose.data.shards import ShardSpec, prepare_shards
from eventpose.data.splits import Split, make_split
from eventpose.data.windows import sequence_windows, shared_events, window_labels
from eventpose.device import configure_backends, torch_device
from eventpose.errors import InputError, require_extra
from eventpose.evaluation.metrics import pose_errors, summarize_errors
from eventpose.models import create_model, list_models, resolve_model_args
from eventpose.models.inference import outputs_to_poses
from eventpose.progress import progress_bar
from eventpose.runs.checkpoint import input_channels, load_checkpoint, save_checkpoint
from eventpose.runs.folder import (
    RunFolder,
    append_metrics,
    discard_unstarted_run,
    locked_run,
    reset_metrics,
    start_run,
    truncate_metrics,
    write_split,
)
from eventpose.runs.records import Checkpoint, SequenceEntry
from eventpose.training.batches import GlobalBatchSampler, StepBatches
from eventpose.training.distributed import (
    ProcessGroup,
    broadcast_buffers,
    process_device,
    process_group,
)
from eventpose.training.losses import build_loss
from eventpose.types import Sequence

log = logging.getLogger(__name__)

#: the progress bar shows the epoch's running loss every this many steps (reading it syncs a GPU)
BAR_LOSS_EVERY = 25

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


def run_split(config: TrainConfig, num_windows: int, position: int = 0, poses: np.ndarray | None = None,
              times: np.ndarray | None = None) -> Split:
    """The split a run with ``config`` makes of its ``position``-th sequence (``num_windows``
    windows): kind ``config.split``, seed ``config.split_seed + position``, the data section's
    fractions, validation choice and thinning; ``poses`` (num_windows, 7), the windows' labels,
    is read by a matched validation (``data.validation = "matched"`` or ``"matched-speed"``) only,
    ``times`` (num_windows,), the labels' times (the windows' ends), by ``"matched-speed"`` only.
    The model's seed plays no part."""
    dc = config.data
    return make_split(num_windows, config.split, seed=config.split_seed + position, train_fraction=dc.train_fraction,
                      val_fraction=dc.val_fraction, train_stride=dc.train_stride,
                      max_train_images=dc.max_train_images, validation=dc.validation, val_gap=dc.val_gap,
                      poses=poses, times=times)


#: the share of their events the test (or validation) windows may share with the windows that
#: train, on average, before a run says its scores do not measure relocalization
#: (:func:`shared_with_training`)
SHARED_EVENTS_LIMIT = 0.01


def shared_with_training(config: TrainConfig, seq: Sequence, windows, split: Split) -> dict[str, float]:
    """{"val", "test"}: the share of the events of ``split``'s validation and test windows that
    also lie in a window ``seq`` trains on, averaged over the windows, each reaching back as far as the config's
    ``data.augment.duration_jitter`` lets it (:func:`eventpose.data.windows.shared_events`). 0 for
    the paper's windows; above :data:`SHARED_EVENTS_LIMIT`, the scores partly measure recall of
    the training inputs (long count windows on the random split)."""
    reach = Augmentation.from_dict(config.data.augment).duration_jitter
    return {part: float(np.mean(shared_events(seq.events.t, windows, split.train, idx, reach=reach)))
            if len(idx) else 0.0 for part, idx in (("val", split.val), ("test", split.test))}


def turnable_views(config: TrainConfig, sequences: list[Sequence]) -> TrainConfig:
    """``config`` as a training of ``sequences`` runs it: the view rotation
    (``data.augment.rotate_deg``) moves events through the recording's lens, so where a sequence
    has no calibration it is off for the run, said on the log, and the run records
    ``rotate_deg = 0`` (a recipe that turns views still trains a recording without calib.txt)."""
    turn = config.data.augment.get("rotate_deg", 0.0)
    bare = [seq.path or seq.name for seq in sequences if seq.calibration is None]
    if not turn or not bare:
        return config
    log.warning("%s: no calibration (calib.txt), so the view rotation (data.augment.rotate_deg = %g) is off for "
                "this run, which records 0; give the recording its calib.txt (fx fy cx cy k1 k2 p1 p2 k3) to "
                "train with it", bare[0], turn)
    d = config.to_dict()
    d["data"]["augment"] = {**d["data"]["augment"], "rotate_deg": 0.0}
    return TrainConfig.from_dict(d)


def prepare_data(config: TrainConfig, sequences: list[Sequence], model: torch.nn.Module,
                 splits: list[Split] | None = None, normalizer: PoseNormalizer | None = None,
                 group: ProcessGroup | None = None, *, progress: bool = False) -> TrainData:
    """Splits (made by :func:`run_split` unless given), the normaliser (fitted on the windows
    that train only, unless given) and the train/val datasets shaped for ``model``. With
    ``data.shards`` the datasets read prepared shards (:func:`training_shards`; ``group``: the
    training's processes; ``progress``: a bar while any are prepared): validation always,
    training where it is not augmented."""
    dc = config.data
    windows = [sequence_windows(seq, **window_options(dc)) for seq in sequences]
    if splits is None:
        splits = [run_split(config, len(w), i, window_labels(w, seq.poses).as_array(), w.t_end)
                  for i, (seq, w) in enumerate(zip(sequences, windows))]
    for seq, w, split in zip(sequences, windows, splits):
        if len(split.train) == 0:
            raise InputError(f"no training windows ({len(w)} windows in all)", path=seq.path or seq.name)
        shared = shared_with_training(config, seq, w, split)
        if max(shared.values()) > SHARED_EVENTS_LIMIT:
            log.warning("%s: its test windows share %.0f %% of their events with training windows on average "
                        "(validation %.0f %%; %s windows on the %s split): their scores partly measure recall of "
                        "training inputs, not relocalization; use windows between the stamps (data.window = "
                        "\"time\") or the novel split", seq.path or seq.name, 100 * shared["test"],
                        100 * shared["val"], dc.window, config.split)
    if normalizer is None:
        if config.loss.normalize_targets:
            train_poses = np.concatenate([seq.poses.as_array()[w.label_index[s.train]]
                                          for seq, w, s in zip(sequences, windows, splits)])
            normalizer = PoseNormalizer.fit(train_poses)
        else:
            normalizer = PoseNormalizer.identity()
    common = dict(representation=dc.representation, representation_options=dc.representation_options,
                  input_size=model.input_size, normalizer=normalizer, channels=input_channels(config.data.channels, model.model_args))

    augmentation = Augmentation.from_dict(dc.augment)
    speed = speed_augmentation(dc)
    train_shards = val_shards = [None] * len(sequences)
    if dc.shards:
        train_shards, val_shards = training_shards(config, sequences, windows, group, progress=progress)
    train = [EventWindowDataset(seq, w, s.train, fraction=dc.fraction, augmentation=augmentation, shard=shard,
                                speed=speed, **common)
             for seq, w, s, shard in zip(sequences, windows, splits, train_shards)]
    val = [EventWindowDataset(seq, w, s.val, shard=shard, **common)
           for seq, w, s, shard in zip(sequences, windows, splits, val_shards) if len(s.val)]
    return TrainData(sequences, splits, normalizer, train, val)


def training_shards(config: TrainConfig, sequences: list[Sequence], windows: list | None = None,
                    group: ProcessGroup | None = None, *, progress: bool = False) -> tuple[list, list]:
    """The shards (:func:`eventpose.data.shards.prepare_shards`) a training with ``config`` reads of
    ``sequences`` (their windows: ``windows``, else cut by the data section's rule), prepared
    where missing in ``data.shards_dir`` with ``data.shard_jobs`` processes: ``(train, val)``,
    a path (or None) per sequence. Validation reads whole windows; training reads
    ``data.fraction`` of them, and no shard at all when it is augmented (its windows are drawn
    anew from the events every time). Under several processes (``group``) rank 0 prepares them
    first; the others then find them (or, on a machine that does not share the folder, prepare
    their own). ``progress``: a bar on rank 0."""

    dc = config.data
    if windows is None:
        windows = [sequence_windows(seq, **window_options(dc)) for seq in sequences]
    items = list(zip(sequences, windows))
    group = group or ProcessGroup()

    def prepare(fraction: float, show: bool) -> list[Path]:
        spec = ShardSpec(dc.representation, dict(dc.representation_options), fraction)
        return prepare_shards(items, spec, shards_dir=dc.shards_dir, jobs=dc.shard_jobs, progress=show)

    augmented = Augmentation.from_dict(dc.augment).active or speed_augmentation(dc).active
    fractions = {1.0} if augmented else {1.0, dc.fraction}

    def prepare_all(show: bool) -> dict[float, list[Path]]:
        return {f: prepare(f, show) for f in sorted(fractions, reverse=True)}

    group.on_main(lambda: prepare_all(progress))
    found = prepare_all(False)  # rank 0's, or this machine's own
    return ([None] * len(sequences) if augmented else found[dc.fraction]), found[1.0]


def check_model(config: TrainConfig, *, source: str = "config") -> None:
    """InputError naming ``source`` and ``model.name`` (or ``model.options``) when the registry
    has no such model or its builder does not take those options: the part of the config that
    :func:`eventpose.config.load_config` cannot check without torch, checked before any data is read."""
    try:
        resolve_model_args(config.model.name, **config.model.options)
    except ValueError as err:
        key = "model.name" if config.model.name not in list_models() else "model.options"
        raise InputError(f"{key}: {err}", path=source) from None


def build_model(config: TrainConfig, sequences_channels: int) -> torch.nn.Module:
    """The config's model, reading ``sequences_channels`` channels unless the config says;
    InputError when its builder refuses the options with the data's (a point model on images)."""
    options = dict(config.model.options)
    options.setdefault("in_channels", config.data.channels or sequences_channels)
    try:
        return create_model(config.model.name, **options)
    except ValueError as err:
        raise InputError(f"model {config.model.name}: {err}", path="config") from None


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


@torch.no_grad()
def validate(model: torch.nn.Module, datasets: list[EventWindowDataset], *, device="cpu", batch_size: int = 64,
             group: ProcessGroup | None = None) -> dict:
    """Median/mean errors (m, deg) of ``model`` on ``datasets``' windows (deterministic pass).

    Under a ``group`` of several processes each evaluates every ``world_size``-th window and the
    errors are gathered, in window order, on every process: the same figures as one process
    computing them all (give every process the same model: :func:`broadcast_buffers`)."""
    group = group or ProcessGroup()
    model.eval()
    offsets = np.cumsum([0] + [len(ds) for ds in datasets])
    mine = np.arange(offsets[-1])[group.rank::group.world_size]
    ids, pos, ori = [np.zeros(0, np.int64)], [np.zeros(0)], [np.zeros(0)]
    for ds, first in zip(datasets, offsets):
        local = mine[(mine >= first) & (mine < first + len(ds))] - first
        for start in range(0, len(local), batch_size):
            p = local[start:start + batch_size]
            out = model(ds.images(p).to(device)).float().cpu().numpy()
            e_p, e_o = pose_errors(outputs_to_poses(out, ds.normalizer), ds.poses[p])
            ids.append(p + first)
            pos.append(e_p)
            ori.append(e_o)
    gathered = group.all_gather((np.concatenate(ids), np.concatenate(pos), np.concatenate(ori)))
    order = np.argsort(np.concatenate([g[0] for g in gathered]), kind="stable")
    return summarize_errors(np.concatenate([g[1] for g in gathered])[order],
                            np.concatenate([g[2] for g in gathered])[order])


class Objective(torch.nn.Module):
    """The model and its loss as one module, ``(images, targets) -> loss``: the module
    DistributedDataParallel wraps, so it averages the gradients of both (the learned loss has
    weights of its own)."""

    def __init__(self, model: torch.nn.Module, loss_fn: torch.nn.Module) -> None:
        super().__init__()
        self.model = model
        self.loss_fn = loss_fn

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        model_loss = getattr(self.model, "training_loss", None)  # a model that defines its own loss
        if model_loss is not None:
            return model_loss(x, y, self.loss_fn)
        return self.loss_fn(self.model(x), y)


def model_hook(model: torch.nn.Module, name: str, *args) -> None:
    """Call ``model``'s optional training hook ``name`` with ``args`` where the model has one.
    The hooks (:mod:`eventpose.models.retrieval`'s model has them all): ``training_loss(x, y,
    loss_fn)``, the loss of a batch in place of ``loss_fn(model(x), y)`` (:class:`Objective`);
    ``set_target_normalizer(normalizer)``, once the run's normaliser is known; ``build_index(
    train datasets, device)``, before each validation and the last epoch's checkpoint (a model
    that answers from an index of the training windows it holds)."""
    hook = getattr(model, name, None)
    if callable(hook):
        hook(*args)


@dataclass
class Training:
    """What the epochs of a run work on: made by :func:`restore_or_start`, advanced by
    :func:`train_epoch`, saved by :func:`make_checkpoint`. ``model`` is the bare model (its
    state_dict is what checkpoints hold); ``objective`` the model and loss as trained (wrapped in
    DistributedDataParallel under torchrun, compiled when asked)."""

    config: TrainConfig
    group: ProcessGroup
    device: torch.device
    model: torch.nn.Module
    loss_fn: torch.nn.Module
    objective: torch.nn.Module
    params: list
    optimizer: torch.optim.Optimizer
    scheduler: object
    data: TrainData
    sampler: GlobalBatchSampler
    loader: torch.utils.data.DataLoader
    start_epoch: int = 0
    best: float = math.inf
    row: dict = field(default_factory=dict)
    changes: list[str] = field(default_factory=list)

    @property
    def steps_per_epoch(self) -> int:
        return len(self.sampler)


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
    InputError); the result's ``changes`` lists them, and another number of processes than the
    run had. ``init`` starts from another checkpoint's weights (matching names and shapes; the
    rest stay initialised). ``on_epoch`` receives each metrics row. Returns the last metrics row
    plus the checkpoint paths.

    The run folder is locked while the training writes it (:func:`eventpose.runs.folder.locked_run`: a
    second training on it is an InputError naming the holder). Without ``resume``, a folder that
    holds a run already is an InputError unless ``force``, which starts it over.

    Under torchrun (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` in the environment) this is one
    process of one DistributedDataParallel training (:mod:`eventpose.training.distributed`): every
    process computes its part of each global batch of ``optim.batch_size`` samples
    (:mod:`eventpose.training.batches`), validation is shared out and gathered, and rank 0 alone holds
    the lock and writes the folder, the progress bar and TensorBoard; ``on_epoch`` runs on
    every process with the same row. The run records ``world_size``.
    """
    TrainConfig.from_dict(config.to_dict())  # a config made in code is checked as a loaded one is
    check_model(config)
    config = turnable_views(config, sequences)
    out = Path(out)
    with _stop_on_sigterm(out), process_group() as group, _run_folder(out, group, resume=resume, force=force):
        # the caller's generators are kept: the CPU's, and the GPUs' where the caller has used CUDA
        gpus = list(range(torch.cuda.device_count())) if torch.cuda.is_initialized() else []
        with torch.random.fork_rng(devices=gpus):
            training = restore_or_start(config, sequences, out, group, resume=resume, init=init,
                                        resume_keys=resume_keys, progress=progress)
            result = _run_epochs(training, sequences, out, progress=progress, on_epoch=on_epoch)
            del training  # its DataLoader workers end before the lock goes
        group.barrier()  # when train returns on any process, rank 0 has written the folder
    return result


class StoppedBySignal(KeyboardInterrupt):
    """A training stopped by SIGTERM (a scheduler's, ``kill``'s, a container's stop): raised in
    the main thread as Ctrl-C's KeyboardInterrupt is, so it unwinds the same way (the step in
    progress abandoned, a checkpoint being written finished first). ``epoch`` is the epoch of
    the run's last.pt (None: the run had none, and a new run's folder is removed as after any
    failed start), ``run`` the run folder, ``signal_number`` 15; ``str()`` is the CLI's line,
    whose exit status is ``128 + signal_number``."""

    def __init__(self, run: Path, epoch: int | None, signal_number: int = 15, signal_name: str = "SIGTERM") -> None:
        self.run, self.epoch, self.signal_number, self.signal_name = run, epoch, signal_number, signal_name
        if epoch is None:
            text = (f"stopped by {signal_name} before the run's first checkpoint: nothing to resume in {run}")
        else:
            text = (f"stopped by {signal_name} after epoch {epoch}; resume with eventpose train --resume --out {run} "
                    "--data <the same data>")
        super().__init__(text)


class _SigtermStop:
    """SIGTERM, while a training runs: StoppedBySignal at once, or, while a checkpoint is being
    written (:meth:`saving`), when it is written."""

    def __init__(self, run: Path) -> None:
        self.run, self.epoch, self.pending, self.depth = run, None, False, 0

    def handler(self, signum, frame) -> None:
        if self.depth:
            self.pending = True
        else:
            raise StoppedBySignal(self.run, self.epoch)

    @contextlib.contextmanager
    def saving(self, epoch: int):
        self.depth += 1
        try:
            yield
            self.epoch = epoch
        finally:
            self.depth -= 1
        if self.pending and not self.depth:
            raise StoppedBySignal(self.run, self.epoch)


_sigterm: _SigtermStop | None = None


@contextlib.contextmanager
def _stop_on_sigterm(run: Path):
    """SIGTERM stops the training in the block (:class:`StoppedBySignal`) where the process's main
    thread runs it; elsewhere (another thread) SIGTERM keeps its handler."""
    global _sigterm
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread() or _sigterm is not None:
        yield
        return
    stop = _SigtermStop(run)
    previous = signal.signal(signal.SIGTERM, stop.handler)
    _sigterm = stop
    try:
        yield
    finally:
        _sigterm = None
        signal.signal(signal.SIGTERM, previous)


def _saving(epoch: int):
    """The checkpoint writes of ``epoch``: a SIGTERM waits for them (see :class:`_SigtermStop`)."""
    return _sigterm.saving(epoch) if _sigterm is not None else contextlib.nullcontext()


def _resumed_from(epoch: int) -> None:
    if _sigterm is not None:
        _sigterm.epoch = epoch


@contextlib.contextmanager
def _run_folder(out: Path, group: ProcessGroup, *, resume: bool, force: bool):
    """Rank 0 holds the run folder's lock for the block (and starts a new run in it); a
    failure to (a folder in use, a run there already) stops every process. A new run that fails
    before its first checkpoint (a bad seed, an overflowing learning rate, a full disk at the
    first save, an interrupt) removes what it wrote, the folder too when it made it
    (:func:`eventpose.runs.folder.discard_unstarted_run`): the folder is a resumable run or absent."""
    with contextlib.ExitStack() as stack:
        started = []

        def take() -> None:
            made_folder = not out.exists()
            stack.enter_context(locked_run(out))
            if not resume:
                start_run(out, force=force)
                started.append(made_folder)

        group.on_main(take)
        try:
            yield
        except BaseException:
            if started:  # rank 0 of a new run, the lock still held
                with contextlib.suppress(OSError):
                    discard_unstarted_run(out, made_folder=started[0])
            raise


def restore_or_start(config: TrainConfig, sequences: list[Sequence], out: Path, group: ProcessGroup, *,
                     resume: bool, init: str | os.PathLike | None, resume_keys: list[str] | None,
                     progress: bool = False) -> Training:
    """The :class:`Training` of a new run (rank 0 writes its config.toml, split.json and an
    empty metrics.csv) or of the run in ``out`` restored from its last.pt (model, optimiser,
    schedule and loss state, the position in the schedule, each process's RNG). Call it in a
    forked RNG scope: it seeds torch's global generator."""
    folder = RunFolder.of(out)
    last_path = folder.last
    state, changes = None, []
    if resume:
        if not last_path.exists():
            raise InputError("no checkpoint to resume from", path=last_path)
        state = load_checkpoint(last_path)
        recorded_world = state.world_size  # a record, not a setting: never asked for
        config, changes = _resumed_config(state, dataclasses.replace(config, world_size=recorded_world), resume_keys,
                                          last_path)
    else:
        recorded_world = group.world_size
    config = dataclasses.replace(config, world_size=group.world_size)
    if recorded_world != group.world_size:
        changes.append(f"world_size {recorded_world} -> {group.world_size}")
        if group.is_main:
            log.info("resuming %s with %d processes (it had %d): same global batch %d, %.4g per process",
                     last_path, group.world_size, recorded_world, config.optim.batch_size,
                     config.optim.batch_size / group.world_size)
    _check_options(config, group)
    if config.threads:
        torch.set_num_threads(int(config.threads))
    device = process_device(group, torch_device(config.device))
    configure_backends(device, deterministic=config.deterministic)

    torch.manual_seed(config.seed)

    model = build_model(config, num_channels(config.data.representation, **config.data.representation_options))
    if config.channels_last and len(model.input_size) != 2:
        raise InputError(f"channels_last = true is a memory format of images (B, C, H, W); {config.model.name} reads "
                         "point sets (B, C, N): leave channels_last false", path="config", value=config.channels_last)
    if init is not None:
        _load_matching_weights(model, load_checkpoint(init))
    splits = normalizer = None
    if state is not None:
        model.load_state_dict(state.model_state)
        splits = [e.recorded_split(state.path) for e in state.sequences]
        _check_resumed_data(state, splits, sequences, config, last_path)
        normalizer = PoseNormalizer.from_dict(state.normalizer)
    data = prepare_data(config, sequences, model, splits, normalizer, group, progress=progress)
    model_hook(model, "set_target_normalizer", data.normalizer)
    if config.sync_batchnorm and group.distributed:
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    model.to(device)
    if config.channels_last:
        model.to(memory_format=torch.channels_last)


    # the learned weighting has no beta: it learns the balance itself
    loss_options = {"beta": config.loss.beta} if config.loss.beta is not None and config.loss.name != "learned" else {}
    loss_fn = build_loss(config.loss.name, **loss_options).to(device)
    params = list(model.parameters()) + list(loss_fn.parameters())
    num_train = sum(len(d) for d in data.train)
    sampler = GlobalBatchSampler(num_train, config.optim.batch_size, config.seed, rank=group.rank,
                                 world_size=group.world_size)
    optimizer, scheduler = build_optimizer(config, params, max(1, len(sampler)))
    training = Training(config, group, device, model, loss_fn, _objective(model, loss_fn, config, group, device),
                        params, optimizer, scheduler, data, sampler, _loader(data, config, sampler, device),
                        changes=changes)
    if state is not None:
        optimizer.load_state_dict(state.optimizer_state)
        scheduler.load_state_dict(state.scheduler_state)
        if state.loss_state:
            loss_fn.load_state_dict(state.loss_state)
        _restore_rng(state, config, group)
        training.start_epoch = state.epoch
        training.best = group.broadcast(group.on_main(lambda: _reconcile_best(state, folder.best)))
        training.row = dict(state.metrics)
        group.on_main(lambda: _resumed_files(out, training, changes))
    else:
        if group.rank > 0:  # rank 0 goes on with the model's stream; the others draw their own dropout
            torch.manual_seed(_rank_seed(config.seed, group.rank))
        group.on_main(lambda: _new_run_files(out, config, sequences, data))
    return training


def _check_options(config: TrainConfig, group: ProcessGroup) -> None:
    """InputError for GPU options where they cannot work, for a bad number of workers and for
    tensorboard = true without the tensorboard package."""
    device_type = torch_device(config.device).type
    if config.compile and device_type != "cuda":
        raise InputError("compile = true needs a CUDA device (torch.compile is not used on a CPU here)",
                         path="config", value=config.device)
    if config.sync_batchnorm and group.distributed and device_type != "cuda":
        raise InputError("sync_batchnorm = true needs CUDA (torch's SyncBatchNorm has no CPU kernel); on a CPU "
                         "BatchNorm statistics are per process", path="config", value=config.device)
    if config.num_workers < 0:
        raise InputError("num_workers must be 0 or more", path="config", value=config.num_workers)
    if config.tensorboard:
        _summary_writer()  # before the first epoch: MissingExtraError naming the extra


def _rank_seed(seed: int, rank: int, epoch: int = 0) -> int:
    """The torch seed of process ``rank`` > 0 (its dropout), from the model's seed."""
    return int(np.random.SeedSequence([seed, rank, epoch]).generate_state(1)[0])


def rng_snapshot() -> tuple:
    """This process's random state: ``(CPU generator state, [CUDA generator state per GPU])``,
    the list empty without CUDA (dropout and augmentation on a GPU draw from its generator)."""
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []
    return torch.get_rng_state(), list(cuda)


def _restore_rng(state: Checkpoint, config: TrainConfig, group: ProcessGroup) -> None:
    """Each process's torch RNGs (the CPU's and, on CUDA, each GPU's) as the checkpoint left
    them; a process or GPU the run did not record (more processes than before, a run that
    trained on a CPU, an older checkpoint) draws a fresh stream from the seed, the rank and the
    epoch."""
    fresh = _rank_seed(config.seed, group.rank, state.epoch)
    if group.rank < len(state.rng_states):
        torch.set_rng_state(state.rng_states[group.rank])
    else:
        torch.manual_seed(fresh)
    if not torch.cuda.is_available():
        return
    recorded = state.cuda_rng_states[group.rank] if group.rank < len(state.cuda_rng_states) else ()
    if len(recorded) == torch.cuda.device_count():
        for index, gpu_state in enumerate(recorded):
            torch.cuda.set_rng_state(gpu_state, index)
    else:
        if recorded:
            log.warning("the checkpoint records %d GPU generators and there are %d GPUs here: they start from "
                        "the seed", len(recorded), torch.cuda.device_count())
        torch.cuda.manual_seed_all(fresh)


def _objective(model, loss_fn, config: TrainConfig, group: ProcessGroup, device: torch.device) -> torch.nn.Module:
    objective: torch.nn.Module = Objective(model, loss_fn)
    if group.distributed:
        from torch.nn.parallel import DistributedDataParallel

        device_ids = [device.index] if device.type == "cuda" else None
        objective = DistributedDataParallel(objective, device_ids=device_ids)
    if config.compile:
        objective = torch.compile(objective)
    return objective


def _loader(data: TrainData, config: TrainConfig, sampler: GlobalBatchSampler,
            device: torch.device) -> torch.utils.data.DataLoader:
    """The batches of each epoch, made by ``config.num_workers`` worker processes (0: here),
    in pinned memory on CUDA."""
    workers = int(config.num_workers)
    return torch.utils.data.DataLoader(StepBatches(data.train, config.seed), batch_size=None, sampler=sampler,
                                       num_workers=workers, pin_memory=device.type == "cuda",
                                       persistent_workers=workers > 0)


def _new_run_files(out: Path, config: TrainConfig, sequences: list[Sequence], data: TrainData) -> None:
    folder = RunFolder.of(out)
    save_config(config, folder.config)
    write_split(folder.split, _sequence_entries(sequences, data.splits, config))
    reset_metrics(folder.metrics)


def _resumed_files(out: Path, training: Training, changes: list[str]) -> None:
    folder = RunFolder.of(out)
    truncate_metrics(folder.metrics, training.start_epoch)
    if changes:  # config.toml is the config the run goes on with
        save_config(training.config, folder.config)


def train_epoch(training: Training, epoch: int, bar=None) -> dict:
    """One epoch of ``training`` (its optimiser steps, in place); the metrics row's training
    part: epoch, train_loss (mean over the epoch's samples, all processes), lr, images_per_s."""
    config, objective = training.config, training.objective
    objective.train()
    training.sampler.set_epoch(epoch)
    seen, t0 = 0, time.perf_counter()
    # the loss is summed where it is computed: reading it every step would wait for the GPU
    total_loss = torch.zeros((), dtype=torch.float32 if training.device.type == "mps" else torch.float64,
                             device=training.device)
    scaled = training.group.distributed
    for x, y, weight in training.loader:
        x = x.to(training.device, non_blocking=True)
        y = y.to(training.device, non_blocking=True)
        if config.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.autocast(device_type=training.device.type, dtype=torch.bfloat16, enabled=config.amp):
            loss = objective(x, y)
        training.optimizer.zero_grad(set_to_none=True)
        (loss * weight if scaled else loss).backward()
        if config.optim.grad_clip:
            torch.nn.utils.clip_grad_norm_(training.params, config.optim.grad_clip)
        training.optimizer.step()
        scheduler = training.scheduler
        if scheduler.last_epoch < getattr(scheduler, "total_steps", math.inf):
            scheduler.step()  # a resumed one-cycle run that was given more epochs holds its last lr
        num = len(x) if weight > 0 else 0
        total_loss += loss.detach().to(total_loss.dtype) * num
        seen += num
        if bar is not None:
            bar.update(1)
            if bar.n % BAR_LOSS_EVERY == 1:  # the loss shown waits for the GPU: now and then only
                bar.set_postfix(loss=f"{total_loss.item() / max(seen, 1):.4f}",
                                img_s=f"{seen / (time.perf_counter() - t0):.0f}", refresh=False)
    total_loss, seen = training.group.sum([total_loss.item(), seen])
    return {"epoch": epoch, "train_loss": total_loss / max(seen, 1), "lr": training.optimizer.param_groups[0]["lr"],
            "images_per_s": seen / max(time.perf_counter() - t0, 1e-9)}


def make_checkpoint(training: Training, sequences: list[Sequence], epoch: int, rng_states: list) -> Checkpoint:
    """What last.pt and best.pt hold after ``epoch`` (see :mod:`eventpose.runs.records`):
    ``rng_states`` every process's :func:`rng_snapshot`, rank 0's first."""
    config = training.config
    return Checkpoint(
        model_args=training.model.model_args, model_state=training.model.state_dict(), config=config,
        normalizer=training.data.normalizer.to_dict(),
        sequences=_sequence_entries(sequences, training.data.splits, config), epoch=epoch,
        optimizer_state=training.optimizer.state_dict(), scheduler_state=training.scheduler.state_dict(),
        loss_state=training.loss_fn.state_dict() or None, rng_states=tuple(cpu for cpu, _ in rng_states),
        cuda_rng_states=tuple(tuple(cuda) for _, cuda in rng_states), best_val=training.best,
        metrics=dict(training.row),
    )


def _run_epochs(training: Training, sequences: list[Sequence], out: Path, *, progress: bool,
                on_epoch: Callable[[dict], None] | None) -> dict:
    """The epochs left of ``training``: validation, metrics.csv, TensorBoard and checkpoints."""
    config, group, data = training.config, training.group, training.data
    folder = RunFolder.of(out)
    last_path, best_path = folder.last, folder.best
    board = _tensorboard(out) if config.tensorboard and group.is_main else None
    # one bar for the whole run, so its ETA is the run's
    bar = progress_bar(training.steps_per_epoch * (config.optim.epochs - training.start_epoch), unit="batch",
                       enabled=progress and group.is_main, leave=True)
    t_run = time.perf_counter()
    if training.start_epoch:
        _resumed_from(training.start_epoch)
    for epoch in range(training.start_epoch + 1, config.optim.epochs + 1):
        if bar is not None:
            bar.set_description(f"epoch {epoch}/{config.optim.epochs}")
        row = {**train_epoch(training, epoch, bar), "elapsed_s": time.perf_counter() - t_run}
        is_best = False
        validates = bool(data.val) and (epoch % config.eval_every == 0 or epoch == config.optim.epochs)
        if validates or not data.val or epoch == config.optim.epochs:
            model_hook(training.model, "build_index", data.train, training.device)
        if validates:
            broadcast_buffers(training.model)  # every process validates the model rank 0 saves
            summary = validate(training.model, data.val, device=training.device, group=group)
            score = validation_score(summary)
            row.update({f"val_{k}": v for k, v in summary.items()}, val_score=score)
            is_best = score < training.best
            training.best = min(training.best, score)
        elif not data.val:
            is_best = True  # nothing to choose on: the latest is the best we know
        training.row = row
        ckpt = make_checkpoint(training, sequences, epoch, group.all_gather(rng_snapshot()))
        if group.is_main:
            with _saving(epoch):  # a SIGTERM here stops the run once these are written
                append_metrics(folder.metrics, row)
                if board is not None:
                    for key, value in row.items():
                        if key != "epoch":
                            board.add_scalar(key, value, epoch)
                    board.flush()
                if is_best:  # best first: last.pt records this best only once best.pt holds it
                    save_checkpoint(ckpt, best_path)
                save_checkpoint(ckpt, last_path)
            log.info("epoch %d: %s", epoch, row)
        if on_epoch is not None:
            on_epoch(row)
    if board is not None:
        board.close()
    if bar is not None:
        bar.close()
    return {**training.row, "run": str(out), "last": str(last_path), "best": str(best_path),
            "changes": training.changes}


def _check_resumed_data(state: Checkpoint, splits: list[Split], sequences: list[Sequence], config: TrainConfig,
                        last_path: Path) -> None:
    """InputError when the data a run resumes on is not the data it trained on: another number of
    sequences, or a sequence whose windows are not those its recorded split indexes (another
    recording, or the same one cut otherwise)."""
    recorded = [e.name for e in state.sequences]
    if len(sequences) != len(recorded):
        raise InputError(f"the run trained on {len(recorded)} sequence(s) ({', '.join(recorded)}); the data given "
                         f"has {len(sequences)}: resume with the data it trained on", path=last_path)
    for seq, entry, split in zip(sequences, state.sequences, splits):
        num = len(sequence_windows(seq, **window_options(config.data)))
        parts = [np.asarray(p) for p in (split.train, split.val, split.test)]
        largest = max((int(p.max()) for p in parts if len(p)), default=-1)
        if (split.num_windows is not None and split.num_windows != num) or largest >= num:
            covers = split.num_windows if split.num_windows is not None else f"more than {largest}"
            raise InputError(f"sequence {seq.name!r} has {num} windows; the run's split of {entry.name!r} covers "
                             f"{covers}: resume with the data it trained on", path=seq.path or seq.name)


def _resumed_config(state: Checkpoint, requested: TrainConfig, keys: list[str] | None, last_path: Path):
    """(config, changes) of a resumed run (see :func:`eventpose.config.resumed_config`); more
    epochs than the run has finished, or as many (nothing left to train)."""
    config, changes = resumed_config(state.config, requested, keys, source=str(last_path))
    if config.optim.epochs < state.epoch:
        raise InputError(f"the run has finished {state.epoch} epochs already; optim.epochs must be at least that",
                         path=last_path, value=config.optim.epochs)
    for change in changes:
        log.info("resuming %s with %s", last_path, change)
    return config, changes


def _reconcile_best(state: Checkpoint, best_path: Path) -> float:
    """The best validation score a resumed run goes on from: last.pt's record of it, checked
    against what best.pt holds (its own ``best_val``). A run killed while best.pt was written
    (by an older eventpose that wrote last.pt first) records a best that best.pt lacks: when
    last.pt is that best, it becomes best.pt again; otherwise the score of the best.pt there is
    (none: infinity) is the one to beat, so the next better epoch writes best.pt."""
    recorded = state.best_val
    try:
        on_disk = load_checkpoint(best_path).best_val if best_path.exists() else math.inf
    except InputError:
        on_disk = math.inf
    if on_disk <= recorded or not math.isfinite(recorded):
        return recorded
    if state.metrics.get("val_score") is not None and float(state.metrics["val_score"]) == recorded:
        log.warning("%s lacks the best model last.pt records (epoch %s); writing it again", best_path, state.epoch)
        save_checkpoint(state, best_path)
        return recorded
    log.warning("%s lacks the best model last.pt records (score %.6g); the next better epoch replaces it",
                best_path, recorded)
    return on_disk


def _sequence_entries(sequences: list[Sequence], splits: list[Split], config: TrainConfig) -> tuple[SequenceEntry, ...]:
    """What a run records of its training sequences (:meth:`SequenceEntry.from_sequence`): the
    run's ``split_seed`` and each one's split (with the windows that trained and the thinning)."""
    return tuple(SequenceEntry.from_sequence(s, sp, config.split_seed) for s, sp in zip(sequences, splits))


def _load_matching_weights(model: torch.nn.Module, ckpt: Checkpoint) -> None:
    own = model.state_dict()
    take = {k: v for k, v in ckpt.model_state.items() if k in own and own[k].shape == v.shape}
    skipped = sorted(set(own) - set(take))
    if not take:
        raise InputError("no weights match this model", path=ckpt.path)
    if skipped:
        log.warning("--init: %d of %d tensors not taken from %s (names or shapes differ)", len(skipped), len(own), ckpt.path)
    model.load_state_dict({**own, **take})


def _summary_writer():
    """torch's SummaryWriter class; MissingExtraError naming the ``tensorboard`` extra without the package."""
    require_extra("tensorboard", "tensorboard", "tensorboard = true")
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter


def _tensorboard(out: Path):
    """A TensorBoard writer into RUN/tensorboard (``tensorboard = true``)."""
    return _summary_writer()(log_dir=str(RunFolder.of(out).tensorboard))


