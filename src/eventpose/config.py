"""One typed run configuration: dataclasses <- TOML file (a shipped recipe or a path) <- ``key=value`` overrides.

The dataclasses below are the schema: each field's type says what a key takes (an int key refuses
2.5, "x" and true; a float key a string or a bool; ``X | None`` is left out of a TOML file for
None) and its metadata the values it may have (a range, or the names it may be). Every key of a
file and of the overrides is checked when the config loads, and an unknown key in any section is
refused; the message names the file (or ``command line``) and the dotted key. The model's name and
options are checked by :func:`eventpose.training.train.check_model` (the model registry needs
torch), before any data is read.

The recipes shipped with eventpose (``src/eventpose/configs/*.toml``) load by name from any folder
(``load_config("novel")``, ``eventpose train --config novel``); :func:`list_recipes` lists them and
:func:`default_recipe` chooses the one a model trains a split with when no config is given. The
resolved config is saved with each run (RUN/config.toml) and inside each checkpoint, so a run can
be rebuilt from either.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import os
import tomllib
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from eventpose.atomic import atomic_write_text
from eventpose.data.augment import Augmentation, SpeedAugmentation
from eventpose.data.representations import REPRESENTATIONS
from eventpose.data.splits import SPLIT_KINDS, VALIDATION_KINDS
from eventpose.data.windows import WINDOW_KINDS
from eventpose.errors import InputError

#: the optimisers, learning-rate schedules and losses a config may name (eventpose.training)
OPTIMIZERS = ("adamw", "sgd")
SCHEDULES = ("onecycle", "cosine", "constant")
LOSSES = ("paper", "beta", "learned")


def setting(default: Any = dataclasses.MISSING, *, factory: Any = dataclasses.MISSING, at_least: float | None = None,
            above: float | None = None, at_most: float | None = None, below: float | None = None,
            choices: typing.Iterable[str] | None = None, table: type | None = None) -> Any:
    """A config field with its default and the values it may have: ``at_least`` / ``above`` /
    ``at_most`` / ``below`` bound a number, ``choices`` names what a string may be, ``table`` is
    the dataclass whose fields a table's keys must be (checked at load, stored as a dict)."""
    rules = {"at_least": at_least, "above": above, "at_most": at_most, "below": below,
             "choices": None if choices is None else tuple(choices), "table": table}
    return field(default=default, default_factory=factory,
                 metadata={k: v for k, v in rules.items() if v is not None})


@dataclass
class DataConfig:
    representation: str = setting("polarity", choices=REPRESENTATIONS)
    representation_options: dict = setting(factory=dict)   # the representation's keywords (voxel: num_bins)
    fraction: float = setting(1.0, above=0, at_most=1)        # fraction of each window's events used for training
    train_fraction: float = setting(0.7, above=0, below=1)    # the paper's 70 / 30
    val_fraction: float = setting(0.1, at_least=0, below=1)   # of the training part, for choosing the checkpoint
    validation: str = setting("standard", choices=VALIDATION_KINDS)  # novel split: "matched" chooses the block as solvable as the test part, "matched-speed" also as fast
    val_gap: float = setting(0.5, at_least=0, at_most=2)      # matched: the gap cut on each side, in block lengths
    train_stride: int = setting(1, at_least=1)                # train on every K-th remaining training window (after validation)
    max_train_images: int | None = setting(None, at_least=1)  # then at most N of them, evenly spaced (None: all)
    max_gap_s: float | None = setting(None, above=0)          # drop windows across a ground-truth gap longer than this
    channels: int | None = setting(None, at_least=1)          # replicate a one-channel image (None: the representation's)
    augment: dict = setting(factory=dict, table=Augmentation)  # training augmentations (eventpose.data.augment)
    window: str = setting("time", choices=WINDOW_KINDS)  # "time": between stamps; "count": the last window_events events before each stamp
    window_events: int | None = setting(None, at_least=1)  # events per window of data.window = "count"
    speed_min: float = setting(1.0, above=0)  # speed augmentation: a factor per training window, log-uniform
    speed_max: float = setting(1.0, above=0)  # in [speed_min, speed_max] (1, 1: off; data.augment.speed_windows)
    shards: bool = False             # read images from prepared memory-mapped shards (eventpose.data.shards)
    shards_dir: str | None = None    # where (None: $EVENTPOSE_CACHE_DIR/shards, else ~/.cache/eventpose/shards)
    shard_jobs: int = setting(1, at_least=1)  # processes preparing the missing shards


@dataclass
class ModelConfig:
    name: str = "splstm-compact"     # a registered model (eventpose models); checked by training.train.check_model
    options: dict = field(default_factory=dict)  # the builder's keywords, checked with the name


@dataclass
class OptimConfig:
    optimizer: str = setting("adamw", choices=OPTIMIZERS)
    lr: float = setting(2e-3, above=0)
    momentum: float = setting(0.9, at_least=0, below=1)   # sgd only
    weight_decay: float = setting(1e-4, at_least=0)
    schedule: str = setting("onecycle", choices=SCHEDULES)
    epochs: int = setting(25, at_least=1)                 # the baseline recipe's (configs/baseline.toml)
    batch_size: int = setting(32, at_least=1)
    grad_clip: float | None = setting(5.0, at_least=0)    # 0 or None: no clipping


@dataclass
class LossConfig:
    name: str = setting("paper", choices=LOSSES)
    beta: float | None = setting(None, above=0)  # orientation weight (None: the loss's own: 1 paper, 500 beta)
    normalize_targets: bool = True   # positions normalised by training-split statistics


@dataclass
class TrainConfig:
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    split: str = setting("random", choices=SPLIT_KINDS)
    split_seed: int = setting(0, at_least=0)   # draws the random split (+ the sequence's position in the run)
    seed: int = setting(0, at_least=0)         # the model's: initialisation, shuffling, dropout
    device: str = "cpu"
    threads: int | None = setting(None, at_least=1)  # torch intra-op threads (None: torch's default)
    amp: bool = False                # bfloat16 autocast (on a GPU)
    eval_every: int = setting(1, at_least=1)   # validate every N epochs
    channels_last: bool = False      # channels-last memory format for the model and its batches (a GPU's)
    compile: bool = False            # torch.compile the model and its loss (CUDA only)
    deterministic: bool = False      # deterministic algorithms (cuDNN, cuBLAS), TF32 off: bit-for-bit on a GPU, slower
    sync_batchnorm: bool = False     # under torchrun on CUDA: BatchNorm statistics over all processes
    num_workers: int = setting(0, at_least=0)  # DataLoader worker processes making the batches (pinned memory on CUDA)
    tensorboard: bool = False        # log each epoch to RUN/tensorboard (the tensorboard extra)
    world_size: int = setting(1, at_least=1)   # recorded, not set: how many processes trained (torchrun's WORLD_SIZE)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "config") -> "TrainConfig":
        """The config of the nested dict ``d``, every key checked against the schema; an InputError
        naming ``source`` and the dotted key for the first one that is wrong."""
        config = _build(cls, d, source)
        _check_representation_options(config.data, source)
        _check_windows(config.data, source)
        return config


def _build(cls, d: Any, source: str, prefix: str = ""):
    """``cls(**d)`` with each key of ``d`` checked against ``cls``'s fields (nested dataclasses
    recursively); ``prefix`` is the dotted key of ``d`` itself (``"optim."``)."""
    return cls(**_checked_fields(cls, d, source, prefix))


def _checked_fields(cls, d: Any, source: str, prefix: str) -> dict:
    """The keyword arguments of ``cls`` that ``d`` holds, each checked (:func:`_build`)."""
    if not isinstance(d, dict):
        raise InputError(f"{prefix.rstrip('.') or 'the config'} must be a table", path=source, value=_shown(d))
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in d.items():
        if key not in fields:
            section = f"[{prefix.rstrip('.')}]" if prefix else "at the top"
            raise InputError(f"unknown config key {prefix + key!r}; known {section}: {', '.join(fields)}", path=source)
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            kwargs[key] = _build(kind, value, source, prefix + key + ".")
        else:
            kwargs[key] = _check_value(value, kind, fields[key].metadata, prefix + key, source)
    return kwargs


_KIND_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string", dict: "a table"}


def _check_value(value: Any, kind: Any, rules: typing.Mapping, key: str, source: str) -> Any:
    """``value`` for the field ``key`` of type ``kind`` (``int``, ``float | None``, ...) under
    ``rules`` (:func:`setting`'s); an int is taken for a float. InputError if it does not fit."""
    args = typing.get_args(kind)
    optional = type(None) in args
    # ``float | tuple[float, float]``: a number, or a [low, high] pair of them (a ranged strength)
    ranged = any(typing.get_origin(a) is tuple for a in args)
    base = next((a for a in args if a is not type(None) and typing.get_origin(a) is not tuple), kind) if args else kind
    what = _KIND_NAMES[base] + (" or left out" if optional else "")
    if ranged:
        what += f", or a [low, high] pair of {'integers' if base is int else 'numbers'}"
    if value is None:
        if optional:
            return None
        raise InputError(f"{key} must be {what}", path=source, value="none")
    if ranged and isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise InputError(f"{key} must be {what}", path=source, value=_shown(value))
        return [_check_value(v, base, {}, key, source) for v in value]
    if base is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, base) or (base is not bool and isinstance(value, bool)):
        raise InputError(f"{key} must be {what}", path=source, value=_shown(value))
    bounds = (("at_least", lambda v, b: v >= b, "at least"), ("above", lambda v, b: v > b, "greater than"),
              ("at_most", lambda v, b: v <= b, "at most"), ("below", lambda v, b: v < b, "less than"))
    for rule, holds, words in bounds:
        if rule in rules and not holds(value, rules[rule]):
            raise InputError(f"{key} must be {words} {rules[rule]:g}", path=source, value=_shown(value))
    if "choices" in rules and value not in rules["choices"]:
        raise InputError(f"{key} must be one of {', '.join(rules['choices'])}", path=source, value=_shown(value))
    if "table" in rules:
        _check_table(value, rules["table"], key, source)
    return value


def _check_table(value: dict, schema: type, key: str, source: str) -> None:
    """The table ``key`` against the dataclass ``schema``: its fields' types, then its own checks
    (whose messages begin with the key they checked, ``augment.drop_max must be in [0, 1)``)."""
    kwargs = _checked_fields(schema, value, source, key + ".")
    try:
        schema(**kwargs)
    except InputError as err:
        name, _, rest = err.message.partition(" ")
        raise InputError(f"{key}.{name.rsplit('.', 1)[-1]} {rest}", path=source, value=err.value) from None


def _check_representation_options(data: DataConfig, source: str) -> None:
    """Each key of ``data.representation_options`` is a keyword of the representation's function."""
    function = REPRESENTATIONS[data.representation].function
    known = [p.name for p in list(inspect.signature(function).parameters.values())[3:]]
    for key in data.representation_options:
        if key not in known:
            raise InputError(f"unknown config key 'data.representation_options.{key}' for the {data.representation!r} "
                             f"representation; known: {', '.join(known) or 'none'}", path=source)


def _check_windows(data: DataConfig, source: str) -> None:
    """Count windows name their number of events, time windows none; the speed range is a range."""
    if data.window == "count" and data.window_events is None:
        raise InputError('data.window = "count" needs data.window_events (events per window)', path=source)
    if data.window == "time" and data.window_events is not None:
        raise InputError('data.window_events is for data.window = "count" (time windows lie between stamps)',
                         path=source, value=data.window_events)
    if data.speed_min > data.speed_max:
        raise InputError("data.speed_min must be at most data.speed_max", path=source,
                         value=f"{data.speed_min:g} > {data.speed_max:g}")


def window_options(data: DataConfig) -> dict:
    """The keywords of :func:`eventpose.data.windows.sequence_windows` that cut the windows a data
    section asks for (``max_gap_s``, ``window``, ``window_events``): what training, evaluation
    and the floors all cut."""
    return {"max_gap_s": data.max_gap_s, "window": data.window, "window_events": data.window_events}


def speed_augmentation(data: DataConfig) -> SpeedAugmentation:
    """The speed augmentation a data section asks for (off unless its speed range is not 1)."""
    return SpeedAugmentation(data.speed_min, data.speed_max, window=data.window)


def _shown(value: Any) -> str:
    """``value`` as TOML writes it (``true``, ``"abc"``), for a message."""
    try:
        return _toml_value(value)
    except TypeError:
        return repr(value)


def load_config(config: str | os.PathLike | None = None, overrides: list[str] | None = None) -> TrainConfig:
    """The defaults, updated by ``config`` (a shipped recipe's name, ``"novel"``, or the path of a
    TOML file: :func:`resolve_config`), then by ``key=value`` overrides (``optim.lr=3e-4``,
    ``model.options.hidden_size=128``; values parse as TOML, else as strings). Every key is
    checked (:meth:`TrainConfig.from_dict`): a mistake in the file names the file, one in the
    overrides ``command line``.

    >>> load_config("novel", ["optim.epochs=2"]).optim.epochs
    2
    >>> load_config(None, ["optim.epochs=2.5"])
    Traceback (most recent call last):
    ...
    eventpose.errors.InputError: command line: optim.epochs must be an integer (2.5)
    """
    path = None if config is None else resolve_config(config)
    data = {} if path is None else _read_toml(path)
    source = "config" if path is None else os.fspath(path)
    loaded = TrainConfig.from_dict(data, source=source)
    if not overrides:
        return loaded
    return TrainConfig.from_dict(_with_overrides(data, overrides), source="command line")


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"not valid TOML: {err}", path=path) from None
    except OSError as err:
        raise InputError(f"cannot read the config: {err.strerror or err}", path=path) from None


def _settings(path: Path | None, overrides: list[str] | None) -> dict:
    """The nested dict of what the TOML file at ``path`` and the overrides set."""
    return _with_overrides({} if path is None else _read_toml(path), overrides)


def _with_overrides(data: dict, overrides: list[str] | None) -> dict:
    """A copy of the nested dict ``data`` with the ``key=value`` overrides set in it."""
    data = copy.deepcopy(data)
    for item in overrides or []:
        if "=" not in item:
            raise InputError("an override must read key=value", path="command line", value=item)
        key, raw = item.split("=", 1)
        _set_dotted(data, key.strip(), _parse_value(raw.strip()))
    return data


def explicit_keys(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> list[str]:
    """The dotted keys (``optim.epochs``, ``model.options.hidden_size``) that the config at
    ``path`` (a recipe's name or a file) and the ``key=value`` overrides set: what a user asked
    for, beside the defaults."""
    return sorted(_flatten(_settings(None if path is None else resolve_config(path), overrides)))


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
                  "deterministic", "sync_batchnorm", "num_workers", "tensorboard", "data.shards", "data.shards_dir",
                  "data.shard_jobs")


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
    for i, part in enumerate(parts[:-1]):
        d = d.setdefault(part, {})
        if not isinstance(d, dict):
            raise InputError(f"{'.'.join(parts[:i + 1])} is not a table", path="command line", value=key)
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
    """Write ``config`` as TOML to ``path`` (atomically); load_config reads it back."""
    return atomic_write_text(path, dump_toml(config.to_dict()))


# ------------------------------------------------------------------------------------- recipes
#: a model that trains with the paper's recipe by default (configs/paper.toml)
PAPER_MODELS = ("splstm-vgg16",)
#: the paper's baselines, which train with configs/baseline.toml by default on both splits (one
#: network at the size they read, the paper's loss; the compact recipes' options are not theirs)
BASELINE_MODELS = ("posenet", "bayesian-posenet")


@dataclass(frozen=True)
class Recipe:
    """A config shipped with eventpose: its name (``novel``), what it is for (its file's first
    comment line) and its file."""

    name: str
    summary: str
    path: Path


def list_recipes() -> list[Recipe]:
    """The shipped recipes (``src/eventpose/configs/*.toml``), by name."""
    folder = Path(str(resources.files("eventpose") / "configs"))
    recipes = []
    for path in sorted(folder.glob("*.toml")):
        first = next((line for line in path.read_text().splitlines() if line.startswith("#")), "")
        recipes.append(Recipe(path.stem, first.lstrip("#").strip(), path))
    return recipes


def resolve_config(config: str | os.PathLike) -> Path:
    """The TOML file ``config`` names: a file that exists, else a shipped recipe's name (no
    folder, no ``.toml``: ``"novel"``). InputError for a file that is not there or a name that is
    not a recipe, listing the recipes.

    >>> resolve_config("paper").name
    'paper.toml'
    """
    path = Path(config)
    if path.is_file():
        return path
    recipes = {r.name: r.path for r in list_recipes()}
    if isinstance(config, str) and config in recipes:
        return recipes[config]
    known = ", ".join(recipes)
    if isinstance(config, str) and os.sep not in config and "/" not in config and path.suffix != ".toml":
        raise InputError(f"no recipe {config!r} (eventpose configs lists them: {known}); a config file is given by "
                         "its path", path="--config")
    raise InputError(f"no such config file; the shipped recipes are given by name ({known})", path=path)


def default_recipe(model: str | None = None, split: str | None = None) -> str:
    """The shipped recipe ``model`` (default ``splstm-compact``) trains ``split`` (default
    ``random``) with when no config is given, under ``train``, ``reproduce`` and ``demo`` alike:
    the paper's for the faithful model (``paper``), the PoseNets' for the baselines (``baseline``),
    else the CPU recipe of the split, the image models' (``random``, ``novel``) or the point
    models' (``points``, ``points-novel``).

    >>> default_recipe(), default_recipe("splstm-compact", "novel"), default_recipe("splstm-vgg16", "novel")
    ('random', 'novel', 'paper')
    >>> default_recipe("posenet", "novel"), default_recipe("bayesian-posenet")
    ('baseline', 'baseline')
    >>> default_recipe("pep-tiny", "random"), default_recipe("pep-compact", "novel")
    ('points', 'points-novel')
    """
    from eventpose.models.points import POINT_MODELS  # torch: only when a default is chosen

    model = model or ModelConfig.name
    split = split or TrainConfig.split
    if split not in SPLIT_KINDS:
        raise InputError(f"split must be one of {', '.join(SPLIT_KINDS)}", value=split)
    if model in PAPER_MODELS:
        return "paper"
    if model in BASELINE_MODELS:
        return "baseline"
    points = model in POINT_MODELS
    if split == "novel":
        return "points-novel" if points else "novel"
    return "points" if points else "random"
