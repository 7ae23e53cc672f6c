"""The run contract as frozen, typed records: a checkpoint, its sequence entries, results.json.

Every file a run writes and every reader of it go through these records; the dicts on disk are
made by ``to_dict`` and read by ``from_dict``, and every older file is brought up to the current
schema in one place, :func:`upgrade_checkpoint`. A checkpoint, as ``torch.save`` holds it (plain
types and tensors, so it loads with ``weights_only=True``)::

    format            "eventpose-checkpoint/1" (:data:`CHECKPOINT_FORMAT`)
    model_args        {"name": ..., every builder argument}  -> create_model(**model_args)
    model_state       the model's state_dict
    config            TrainConfig.to_dict() (its world_size: how many processes trained)
    normalizer        PoseNormalizer.to_dict()
    sequences         one SequenceEntry.to_dict() per training sequence (below)
    epoch             last finished epoch (1-based; 0 before training)
    optimizer_state, scheduler_state, loss_state (learned loss weights, or None)
    rng_states        every process's torch RNG state (the CPU generator's), rank 0's first
    cuda_rng_states   every process's CUDA generator states, one per GPU it saw ([] without CUDA)
    best_val          best validation score so far (lower is better), metrics (last epoch's row)
    content_hash      blake2b of all the above, checked and removed by load_checkpoint

A sequence entry: {"name", "path" (absolute, or None), "width", "height" (the sensor, pixels),
"window_s" (the median ground-truth interval, s, or None), "split_seed", "split":
Split.to_dict(), and "groundtruth" (absolute) when its poses came from a separate file, with
"groundtruth_topic" when a pose topic of that bag was asked for}; the split's "train" holds the
windows that trained. split.json is ``{"sequences": [entry, ...]}``.

Older checkpoints lack the sequences' width, height, window_s and split_seed, their splits'
num_windows, every process's rng_states, the cuda_rng_states and the world_size, and hold rank 0's state as
``rng_state`` and the world size beside the config: :func:`upgrade_checkpoint` reads them as
None, the windows train + val + test cover (a split made before thinning existed uses them all),
``[rng_state]``, no CUDA states (a resume on CUDA then draws a fresh stream from the seed, the
rank and the epoch) and the top-level ``world_size`` (else 1), each then held once. A config
of before count windows has no ``data.window``: it cut the paper's time windows, and reads as
``window = "time"``. Older
checkpoints hold no ``content_hash`` either: they load unchecked (the key, where present, is
checked and removed before the upgrade). A checkpoint of a newer format than this eventpose reads is refused.

results.json is :class:`Results` (its keys: :mod:`eventpose.evaluation.evaluate`).

Nothing here imports torch: reading what a checkpoint says costs none.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eventpose.config import TrainConfig
from eventpose.data.splits import Split
from eventpose.errors import InputError
from eventpose.types import Sequence

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "RESULTS_VERSION", "REQUIRED_KEYS", "Checkpoint", "Results",
           "SequenceEntry", "upgrade_checkpoint"]

#: the checkpoint schema this eventpose writes and the newest it reads
CHECKPOINT_VERSION = 1
CHECKPOINT_FORMAT = f"eventpose-checkpoint/{CHECKPOINT_VERSION}"
#: the results.json schema (the file carries no version key: its key set is the contract;
#: a dict with a "schema" other than this one is refused)
RESULTS_VERSION = 1
#: PoseNormalizer.identity().to_dict() (positions left in metres), the normaliser of a record
#: that does not say (the datasets module that holds PoseNormalizer imports torch)
IDENTITY_NORMALIZER = {"position_mean": [0.0, 0.0, 0.0], "position_std": [1.0, 1.0, 1.0]}
#: what every checkpoint holds (see the module doc)
REQUIRED_KEYS = ("model_args", "model_state", "config", "normalizer", "sequences")


@dataclass(frozen=True, eq=False)
class SequenceEntry:
    """What a run records of one training sequence (the module doc's entry): enough to read it
    again the same way. ``width``, ``height``: the sensor in pixels; ``window_s``: the median
    ground-truth interval, s; ``split``: the run's split of it (None where a hand-made
    checkpoint records none); ``groundtruth``: the separate pose file (absolute) and
    ``groundtruth_topic`` its pose topic; each None when not recorded."""

    name: str
    path: str | None = None
    width: int | None = None
    height: int | None = None
    window_s: float | None = None
    split_seed: int | None = None
    split: Split | None = None
    groundtruth: str | None = None
    groundtruth_topic: str | None = None

    @classmethod
    def from_sequence(cls, seq: Sequence, split: Split, split_seed: int) -> SequenceEntry:
        """The entry of a sequence a run trains on: its paths made absolute, its ground-truth
        interval to the nanosecond (the float noise of the stamps would make 0.005 into
        0.0050000000000000044)."""
        window_s = None
        if seq.poses is not None and len(seq.poses) > 1:
            window_s = round(float(np.median(np.diff(seq.poses.t))), 9)
        groundtruth = None if seq.groundtruth_path is None else str(Path(seq.groundtruth_path).resolve())
        return cls(name=seq.name, path=None if seq.path is None else str(Path(seq.path).resolve()),
                   width=seq.width, height=seq.height, window_s=window_s, split_seed=split_seed, split=split,
                   groundtruth=groundtruth, groundtruth_topic=None if groundtruth is None else seq.groundtruth_topic)

    def recorded_split(self, path: str | os.PathLike | None = None) -> Split:
        """The run's split of this sequence; InputError naming ``path`` (the checkpoint) when it
        records none."""
        if self.split is None:
            raise InputError(f"the checkpoint does not record the split of sequence {self.name!r}", path=path)
        return self.split

    def to_dict(self) -> dict:
        entry = {"name": self.name, "path": self.path, "width": self.width, "height": self.height,
                 "window_s": self.window_s, "split_seed": self.split_seed}
        if self.split is not None:
            entry["split"] = self.split.to_dict()
        if self.groundtruth is not None:
            entry["groundtruth"] = self.groundtruth  # a separate file (--groundtruth): evaluate reads it again
            if self.groundtruth_topic is not None:
                entry["groundtruth_topic"] = self.groundtruth_topic  # its pose topic (--groundtruth-topic)
        return entry

    @classmethod
    def from_dict(cls, d: dict) -> SequenceEntry:
        """The entry of a current dict (older ones: :func:`upgrade_checkpoint` first)."""
        split = d.get("split")
        return cls(name=d["name"], path=d.get("path"), width=d.get("width"), height=d.get("height"),
                   window_s=d.get("window_s"), split_seed=d.get("split_seed"),
                   split=None if split is None else Split.from_dict(split),
                   groundtruth=d.get("groundtruth"), groundtruth_topic=d.get("groundtruth_topic"))


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """A checkpoint (the module doc's keys), read by :func:`eventpose.runs.checkpoint.load_checkpoint`.

    ``model_args``: the model's builder arguments with its ``name``; ``model_state``,
    ``optimizer_state``, ``scheduler_state``, ``loss_state``: state dicts (or None);
    ``config``: the run's TrainConfig, whose ``world_size`` is the number of processes that
    trained; ``normalizer``: PoseNormalizer.to_dict(); ``rng_states``: each process's torch RNG
    state (rank 0's first); ``cuda_rng_states``: each process's CUDA generator states, a list
    with one per GPU (empty without CUDA); ``best_val``: the best validation score (inf: none yet);
    ``metrics``: the last epoch's row; ``path``: the file it was read from (None for one made
    here). The defaults are those of a checkpoint that does not say."""

    model_args: dict = field(default_factory=dict)
    model_state: dict = field(default_factory=dict)
    config: TrainConfig = field(default_factory=TrainConfig)
    normalizer: dict = field(default_factory=lambda: dict(IDENTITY_NORMALIZER))
    sequences: tuple[SequenceEntry, ...] = ()
    epoch: int = 0
    optimizer_state: dict | None = None
    scheduler_state: dict | None = None
    loss_state: dict | None = None
    rng_states: tuple = ()
    cuda_rng_states: tuple = ()
    best_val: float = math.inf
    metrics: dict = field(default_factory=dict)
    path: str | None = None

    @property
    def model_name(self) -> str:
        return self.model_args["name"]

    @property
    def world_size(self) -> int:
        """How many processes trained the last epoch (the config records it)."""
        return int(self.config.world_size)

    @property
    def rng_state(self):
        """Rank 0's torch RNG state (None when not recorded)."""
        return self.rng_states[0] if self.rng_states else None

    def to_dict(self) -> dict:
        """What ``torch.save`` writes (plain types and tensors; ``path`` is not written)."""
        state = {"format": CHECKPOINT_FORMAT, "model_args": dict(self.model_args), "model_state": self.model_state,
                 "config": self.config.to_dict(), "normalizer": dict(self.normalizer),
                 "sequences": [e.to_dict() for e in self.sequences], "epoch": int(self.epoch),
                 "optimizer_state": self.optimizer_state, "scheduler_state": self.scheduler_state,
                 "loss_state": self.loss_state}
        state.update(rng_states=list(self.rng_states), cuda_rng_states=[list(s) for s in self.cuda_rng_states],
                     best_val=float(self.best_val), metrics=dict(self.metrics))
        return state

    @classmethod
    def from_dict(cls, d: dict, *, path: str | os.PathLike | None = None) -> Checkpoint:
        """The record of a checkpoint dict of any version this eventpose reads (upgraded by
        :func:`upgrade_checkpoint`; InputError naming ``path`` for one it does not)."""
        d = upgrade_checkpoint(d, path=path)
        where = "checkpoint" if path is None else os.fspath(path)
        return cls(model_args=dict(d["model_args"]), model_state=d["model_state"],
                   config=TrainConfig.from_dict(d["config"], source=where), normalizer=dict(d["normalizer"]),
                   sequences=tuple(SequenceEntry.from_dict(e) for e in d["sequences"]), epoch=int(d["epoch"]),
                   optimizer_state=d["optimizer_state"], scheduler_state=d["scheduler_state"],
                   loss_state=d["loss_state"], rng_states=tuple(d["rng_states"]),
                   cuda_rng_states=tuple(tuple(s) for s in d["cuda_rng_states"]), best_val=float(d["best_val"]),
                   metrics=dict(d["metrics"]), path=None if path is None else os.fspath(path))


def upgrade_checkpoint(d: Any, *, path: str | os.PathLike | None = None) -> dict:
    """A checkpoint dict of any version this eventpose reads, in the current schema (a new
    dict; ``d`` is not changed): every key of the module doc present, what an older checkpoint
    lacks filled with what it meant (a sequence's width, height, window_s, split_seed: None;
    ``rng_states``: ``[rng_state]``; ``cuda_rng_states``: []; ``world_size``: 1; ``epoch`` 0, ``best_val`` inf,
    ``metrics`` {}; a split's ``num_windows``: the windows its parts cover). The one place that
    knows older checkpoints. InputError naming ``path``
    for a dict that is not an eventpose checkpoint, one of a newer format, or one that lacks
    what rebuilds its model and data (:data:`REQUIRED_KEYS`).

    >>> old = {"format": "eventpose-checkpoint/1", "model_args": {"name": "posenet-compact"}, "model_state": {},
    ...        "config": {}, "normalizer": {"kind": "identity"}, "sequences": [{"name": "a"}], "rng_state": "r0"}
    >>> new = upgrade_checkpoint(old)
    >>> new["rng_states"], new["cuda_rng_states"], new["config"]["world_size"], new["sequences"][0]["width"]
    (['r0'], [], 1, None)
    >>> "rng_state" in new
    False
    >>> upgrade_checkpoint({**old, "config": {"data": {"representation": "polarity"}}})["config"]["data"]["window"]
    'time'
    """
    fmt = d.get("format") if isinstance(d, dict) else None
    found = re.fullmatch(r"eventpose-checkpoint/(\d+)", fmt) if isinstance(fmt, str) else None
    if found is None:
        raise InputError(f"not an eventpose checkpoint (format {CHECKPOINT_FORMAT!r} expected)", path=path)
    if int(found.group(1)) > CHECKPOINT_VERSION:
        raise InputError(f"a checkpoint of a newer eventpose (format {fmt!r}; this one reads up to "
                         f"{CHECKPOINT_FORMAT!r}): upgrade eventpose to read it", path=path, value=fmt)
    missing = [k for k in REQUIRED_KEYS if k not in d]
    if missing or not isinstance(d["model_args"], dict) or "name" not in d["model_args"]:
        raise InputError("an eventpose checkpoint that lacks what rebuilds its model and data", path=path,
                         value=", ".join(missing) or "model_args.name")
    entries = d["sequences"]
    if not isinstance(entries, (list, tuple)) or not all(isinstance(e, dict) and "name" in e for e in entries):
        raise InputError("a checkpoint whose sequences are not a list of entries with a name", path=path,
                         value="sequences")
    _check_normalizer(d["normalizer"], path)
    for e in entries:
        _check_entry(e, path)
    if not isinstance(d["config"], dict):
        raise InputError("a checkpoint whose config is not a table of keys", path=path,
                         value=f"config: {type(d['config']).__name__}")
    rng_states = d.get("rng_states") or ([d["rng_state"]] if d.get("rng_state") is not None else [])
    config = dict(d["config"])
    world_size = int(config.get("world_size", d.get("world_size", 1)))
    config["world_size"] = world_size
    data = config.get("data")
    if isinstance(data, dict) and "window" not in data:
        config["data"] = {**data, "window": "time"}  # before count windows: every window was a time window
    keys = ("name", "path", "width", "height", "window_s", "split_seed")
    sequences = [{**{k: e.get(k) for k in keys}, **e} for e in entries]
    for e in sequences:
        split = e.get("split")
        if isinstance(split, dict) and split.get("num_windows") is None:
            # a split of before the thinning: its parts cover every window of the sequence
            e["split"] = {**split, "num_windows": sum(len(split.get(k, ())) for k in ("train", "val", "test"))}
    old = ("rng_state", "world_size", "content_hash")  # held once now: rng_states, the config; the hash: checked
    return {**{k: v for k, v in d.items() if k not in old}, "format": CHECKPOINT_FORMAT, "config": config, "sequences": sequences,
            "epoch": int(d.get("epoch") or 0), "optimizer_state": d.get("optimizer_state"),
            "scheduler_state": d.get("scheduler_state"), "loss_state": d.get("loss_state") or None,
            "rng_states": list(rng_states), "cuda_rng_states": [list(s) for s in d.get("cuda_rng_states") or []],
            "best_val": float(d.get("best_val", math.inf)),
            "metrics": dict(d.get("metrics") or {})}


def _check_normalizer(normalizer: Any, path) -> None:
    """InputError naming ``path`` for a normaliser that is not PoseNormalizer.to_dict()'s: a dict
    of ``position_mean`` and ``position_std``, three finite numbers each (the std's positive),
    or a hand-made record's ``{"kind": "identity"}``."""
    if isinstance(normalizer, dict) and set(normalizer) <= {"kind"} and normalizer.get("kind") == "identity":
        return
    if not isinstance(normalizer, dict):
        raise InputError("a checkpoint whose normalizer is not a dict of position_mean and position_std", path=path,
                         value=f"normalizer: {type(normalizer).__name__}")
    for key in ("position_mean", "position_std"):
        value = normalizer.get(key)
        three = isinstance(value, (list, tuple)) and len(value) == 3 and all(
            isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        if not three or (key == "position_std" and not all(v > 0 for v in value)):
            what = "three positive numbers" if key == "position_std" else "three finite numbers"
            raise InputError(f"a checkpoint whose normalizer's {key} is not {what}", path=path,
                             value=f"normalizer.{key}: {_short(value)}")


#: a sequence entry's fields and the types they hold (None: not recorded)
_ENTRY_TYPES = {"name": (str,), "path": (str,), "width": (numbers.Integral,), "height": (numbers.Integral,),
                "window_s": (numbers.Real,), "split_seed": (numbers.Integral,), "split": (dict,),
                "groundtruth": (str,), "groundtruth_topic": (str,)}


def _check_entry(entry: dict, path) -> None:
    """InputError naming ``path``, the sequence and the field for an entry field of the wrong type
    (a sensor size or interval that is not a positive number, a split that is not a dict of
    index lists)."""
    name = entry.get("name")
    for key, types in _ENTRY_TYPES.items():
        value = entry.get(key)
        if value is None and key != "name":
            continue
        bad = not isinstance(value, types) or isinstance(value, bool)
        if not bad and key in ("width", "height", "window_s"):
            bad = not (math.isfinite(value) and value > 0)
        if bad:
            raise InputError(f"a checkpoint whose sequence entry {_short(name)} has a {key} of the wrong type or value",
                             path=path, value=f"{key}: {_short(value)}")
    split = entry.get("split")
    if split is not None:
        parts_ok = all(isinstance(split.get(k), (list, tuple, np.ndarray)) for k in ("train", "val", "test"))
        if not parts_ok or not isinstance(split.get("kind"), str):
            raise InputError(f"a checkpoint whose sequence entry {_short(name)} has a split that is not a kind "
                             "and train / val / test index lists", path=path, value="split")
        try:
            Split.from_dict(split)
        except (TypeError, ValueError, KeyError, AttributeError, OverflowError) as err:
            raise InputError(f"a checkpoint whose sequence entry {_short(name)} has a split it cannot read: "
                             f"{type(err).__name__}: {err}", path=path, value="split") from None


def _short(value: Any) -> str:
    """A value for a message: its repr, cut to 60 characters."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# ----------------------------------------------------------------------------------- results
#: keys written only when not None: the settings of one run's evaluation (merged results of
#: several runs record neither), the floors (when computed) and the files (once written)
_OPTIONAL_RESULTS_KEYS = ("max_test_windows", "point_draws", "floors", "solvability", "notes", "files")


@dataclass(frozen=True, eq=False)
class Results:
    """results.json (keys and meaning: :mod:`eventpose.evaluation.evaluate`), built by
    :func:`eventpose.evaluation.evaluate.build_results`.

    ``checkpoint`` and ``epoch`` are one run's (a path, an int) or, for merged results, one
    per run (lists). ``max_test_windows`` and ``point_draws`` are one run's evaluation
    settings: written together, and not at all when ``point_draws`` is None (merged results).
    ``floors``, ``solvability`` and ``notes`` are None when the floors were not computed, and
    ``files`` until the files are written: those keys are then absent."""

    model: str
    split: str
    run: str | None = None
    checkpoint: str | list | None = None
    epoch: int | list | None = None
    max_test_windows: int | None = None
    point_draws: int | None = None
    sequences: list[dict] = field(default_factory=list)
    average: dict = field(default_factory=dict)
    inference_ms_batch1: float | None = None
    robustness: list[dict] = field(default_factory=list)
    floors: dict | None = None
    solvability: dict | None = None
    notes: list[str] | None = None
    files: dict | None = None

    def to_dict(self) -> dict:
        """results.json's dict, its keys in the file's order."""
        absent = {k for k in _OPTIONAL_RESULTS_KEYS if getattr(self, k) is None}
        if self.point_draws is not None:
            absent.discard("max_test_windows")  # None there: every test window
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in absent}

    @classmethod
    def from_dict(cls, d: dict, *, path: str | os.PathLike | None = None) -> Results:
        """The record of a results.json dict; InputError naming ``path`` for one of another
        schema, one without model and split, or one with keys this schema does not have."""
        schema = d.get("schema", RESULTS_VERSION) if isinstance(d, dict) else None
        if schema != RESULTS_VERSION:
            raise InputError(f"results of schema {schema!r}; this eventpose reads schema {RESULTS_VERSION}",
                             path=path, value=schema)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names - {"schema"})
        if unknown or "model" not in d or "split" not in d:
            raise InputError("not eventpose results (results.json): "
                             + ("unknown keys" if unknown else "no model and split"), path=path,
                             value=", ".join(unknown) or None)
        return cls(**{k: v for k, v in d.items() if k in names})
