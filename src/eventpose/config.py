"""One typed run configuration: dataclasses <- TOML file <- ``key=value`` overrides.

The resolved config is saved with each run (RUN/config.toml) and inside each checkpoint, so a
run can be rebuilt from either. ``configs/paper.toml`` holds the paper's optimiser and loss;
the defaults here are the practical CPU recipe for the compact models.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from eventpose.atomic import atomic_write_text
from eventpose.errors import InputError


@dataclass
class DataConfig:
    representation: str = "polarity"
    representation_options: dict = field(default_factory=dict)
    fraction: float = 1.0            # fraction of each window's events used for training
    train_fraction: float = 0.7      # the paper's 70 / 30
    val_fraction: float = 0.1        # of the training part, for choosing the checkpoint
    train_stride: int = 1            # train on every K-th remaining training window (after validation)
    max_train_images: int | None = None  # then at most N of them, evenly spaced (None: all)
    max_gap_s: float | None = None   # drop windows across a ground-truth gap longer than this
    channels: int | None = None      # replicate a one-channel image (None: the representation's)
    augment: dict = field(default_factory=dict)  # training augmentations (eventpose.data.augment.Augmentation)
    shards: bool = False             # read images from prepared memory-mapped shards (eventpose.data.shards)
    shards_dir: str | None = None    # where (None: $EVENTPOSE_CACHE_DIR/shards, else ~/.cache/eventpose/shards)
    shard_jobs: int = 1              # processes preparing the missing shards


@dataclass
class ModelConfig:
    name: str = "splstm-compact"
    options: dict = field(default_factory=dict)


@dataclass
class OptimConfig:
    optimizer: str = "adamw"         # adamw | sgd
    lr: float = 2e-3
    momentum: float = 0.9            # sgd only
    weight_decay: float = 1e-4
    schedule: str = "onecycle"       # onecycle | cosine | constant
    epochs: int = 30
    batch_size: int = 32
    grad_clip: float | None = 5.0


@dataclass
class LossConfig:
    name: str = "paper"              # paper | beta | learned
    beta: float | None = None        # orientation weight (None: the loss's own: 1 paper, 500 beta)
    normalize_targets: bool = True   # positions normalised by training-split statistics


@dataclass
class TrainConfig:
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    split: str = "random"            # random | novel
    split_seed: int = 0              # draws the random split (+ the sequence's position in the run)
    seed: int = 0                    # the model's: initialisation, shuffling, dropout
    device: str = "cpu"
    threads: int | None = None       # torch intra-op threads (None: torch's default)
    amp: bool = False                # bfloat16 autocast (on a GPU)
    eval_every: int = 1              # validate every N epochs
    channels_last: bool = False      # channels-last memory format for the model and its batches (a GPU's)
    compile: bool = False            # torch.compile the model and its loss (CUDA only)
    sync_batchnorm: bool = False     # under torchrun on CUDA: BatchNorm statistics over all processes
    num_workers: int = 0             # DataLoader worker processes making the batches (pinned memory on CUDA)
    world_size: int = 1              # recorded, not set: how many processes trained (torchrun's WORLD_SIZE)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "config") -> "TrainConfig":
        return _build(cls, d, source)


def _build(cls, d: dict, source: str, prefix: str = ""):
    if not isinstance(d, dict):
        raise InputError(f"{prefix or 'config'} must be a table", path=source, value=d)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in d.items():
        if key not in fields:
            raise InputError(f"unknown config key {prefix + key!r}; known: {', '.join(fields)}", path=source)
        f = fields[key]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            kwargs[key] = _build(type(default), value, source, prefix + key + ".")
        else:
            kwargs[key] = _coerce(value, default, prefix + key, source)
    return cls(**kwargs)


def _coerce(value: Any, default: Any, key: str, source: str) -> Any:
    if default is None or value is None:
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InputError(f"{key} must be true or false", path=source, value=value)
        return value
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{key} must be a number", path=source, value=value)
        return type(default)(value) if isinstance(default, float) or float(value).is_integer() else value
    if isinstance(default, str) and not isinstance(value, str):
        raise InputError(f"{key} must be a string", path=source, value=value)
    if isinstance(default, dict) and not isinstance(value, dict):
        raise InputError(f"{key} must be a table", path=source, value=value)
    return value


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> TrainConfig:
    """The defaults, updated by the TOML file at ``path``, then by ``key=value`` overrides
    (``optim.lr=3e-4``, ``model.options.hidden_size=128``; values parse as TOML, else strings)."""
    source = "config" if path is None else os.fspath(path)
    return TrainConfig.from_dict(_settings(path, overrides), source=source)


def _settings(path: str | os.PathLike | None, overrides: list[str] | None) -> dict:
    """The nested dict of what the TOML file at ``path`` and the overrides set."""
    data: dict = {}
    if path is not None:
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except tomllib.TOMLDecodeError as err:
            raise InputError(f"not valid TOML: {err}", path=os.fspath(path)) from None
    for item in overrides or []:
        if "=" not in item:
            raise InputError("an override must read key=value", path="command line", value=item)
        key, raw = item.split("=", 1)
        _set_dotted(data, key.strip(), _parse_value(raw.strip()))
    return data


def explicit_keys(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> list[str]:
    """The dotted keys (``optim.epochs``, ``model.options.hidden_size``) that the TOML file at
    ``path`` and the ``key=value`` overrides set: what a user asked for, beside the defaults."""
    return sorted(_flatten(_settings(path, overrides)))


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in d.items():
        if isinstance(value, dict) and value:
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


#: the settings a resumed run may change: they do not change what the run's state means
RESUMABLE_KEYS = ("optim.epochs", "device", "threads", "amp", "eval_every", "channels_last", "compile",
                  "sync_batchnorm", "num_workers", "data.shards", "data.shards_dir", "data.shard_jobs")


def resumed_config(recorded: TrainConfig, requested: TrainConfig, keys: list[str] | None = None, *,
                   source: str = "config") -> tuple[TrainConfig, list[str]]:
    """The config a resumed run goes on with, and what it changed (``"optim.epochs 3 -> 5"``):
    ``recorded`` (the run's own), except the ``keys`` of ``requested`` the user set explicitly
    (None: every key of ``requested``) where they differ from it. Only :data:`RESUMABLE_KEYS`
    may differ; another one is an InputError naming it (source: ``source``)."""
    old, new = _flatten(recorded.to_dict()), _flatten(requested.to_dict())
    changed = {k: new.get(k) for k in (new if keys is None else keys) if new.get(k) != old.get(k)}
    fixed = sorted(k for k in changed if k not in RESUMABLE_KEYS)
    if fixed:
        what = ", ".join(f"{k} {old.get(k)!r} -> {changed[k]!r}" for k in fixed)
        raise InputError(f"a resumed run keeps its recorded settings; only {', '.join(RESUMABLE_KEYS)} may change "
                         "(start over with --force)", path=source, value=what)
    merged = recorded.to_dict()
    for key, value in changed.items():
        _set_dotted(merged, key, value)
    return TrainConfig.from_dict(merged, source=source), [f"{k} {old.get(k)!r} -> {v!r}" for k, v in changed.items()]


def _parse_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _set_dotted(d: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    for part in parts[:-1]:
        d = d.setdefault(part, {})
    d[parts[-1]] = value


def dump_toml(d: dict) -> str:
    """A TOML document for a nested dict of scalars, lists and tables (None values are left out)."""
    lines: list[str] = []
    _emit_table(d, [], lines)
    return "\n".join(lines).strip() + "\n"


def _emit_table(d: dict, path: list[str], lines: list[str]) -> None:
    scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and v is not None}
    tables = {k: v for k, v in d.items() if isinstance(v, dict)}
    if path and (scalars or not tables):
        lines.append(f"\n[{'.'.join(path)}]")
    for k, v in scalars.items():
        lines.append(f"{k} = {_toml_value(v)}")
    for k, v in tables.items():
        _emit_table(v, path + [k], lines)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def save_config(config: TrainConfig, path: str | os.PathLike) -> Path:

    return atomic_write_text(path, dump_toml(config.to_dict()))
