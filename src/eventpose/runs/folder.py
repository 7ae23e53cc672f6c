"""Run folders: the files a run keeps, one training writing a folder at a time, and a new run
never overwriting an old one.

A run folder (:class:`RunFolder` names each file)::

    RUN/config.toml           the resolved config the run trains with
    RUN/split.json            {"sequences": [entry, ...]} (:class:`~eventpose.runs.records.SequenceEntry`)
    RUN/metrics.csv           one row per epoch (:data:`METRICS_FIELDS`)
    RUN/checkpoints/last.pt   the last epoch's checkpoint; best.pt the one chosen on validation
    RUN/eval/                 what evaluate writes (results.json, tables, plots)
    RUN/tensorboard/          TensorBoard's events, with tensorboard = true (the tensorboard extra)

The lock is ``RUN/.train.lock``, held with ``flock`` for as long as a training writes the folder
and holding ``pid host`` of its holder. The kernel lets go of a dead process's lock, so a lock
file left by a killed run is stale by construction: the next training takes it over (and says
so in the log). A second training on a folder in use gets one line naming the holder.

A folder holding a run (its config, split, metrics or checkpoints) is started over only when
asked (``force``): the old run's files go first, checkpoints before the rest, so a kill in
between never leaves old checkpoints beside a new config.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import json
import logging
import math
import os
import shutil
import socket
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eventpose.atomic import atomic_write_text, refuse_link_loop
from eventpose.errors import InputError

log = logging.getLogger(__name__)

LOCK_NAME = ".train.lock"
CONFIG_NAME, SPLIT_NAME, METRICS_NAME = "config.toml", "split.json", "metrics.csv"
CHECKPOINTS_DIR, EVAL_DIR, TENSORBOARD_DIR = "checkpoints", "eval", "tensorboard"
LAST_NAME, BEST_NAME = "last.pt", "best.pt"
#: what makes a folder a run, checkpoints first (the order they are removed in)
RUN_FILES = (f"{CHECKPOINTS_DIR}/{LAST_NAME}", f"{CHECKPOINTS_DIR}/{BEST_NAME}", METRICS_NAME, SPLIT_NAME, CONFIG_NAME)
#: folders of a run's outputs that describe its models (removed when it starts over)
RUN_FOLDERS = (CHECKPOINTS_DIR, EVAL_DIR, TENSORBOARD_DIR)
#: where a run folder keeps its checkpoint, in the order tried: the one chosen on validation, else
#: the last one; then the folder as a checkpoints/ folder itself
CHECKPOINT_CANDIDATES = (f"{CHECKPOINTS_DIR}/{BEST_NAME}", f"{CHECKPOINTS_DIR}/{LAST_NAME}", BEST_NAME)
#: metrics.csv's columns, one row per epoch
METRICS_FIELDS = ["epoch", "train_loss", "val_median_position_m", "val_median_orientation_deg",
                  "val_mean_position_m", "val_mean_orientation_deg", "val_score", "lr",
                  "images_per_s", "elapsed_s"]


@dataclass(frozen=True)
class RunFolder:
    """The paths of a run folder (the module doc's layout), :meth:`of` its root.

    >>> RunFolder.of("runs/demo").best.as_posix()
    'runs/demo/checkpoints/best.pt'
    """

    root: Path
    config: Path
    split: Path
    metrics: Path
    checkpoints: Path
    last: Path
    best: Path
    eval: Path
    tensorboard: Path

    @classmethod
    def of(cls, root: str | os.PathLike) -> RunFolder:
        root = Path(root)
        checkpoints = root / CHECKPOINTS_DIR
        return cls(root, root / CONFIG_NAME, root / SPLIT_NAME, root / METRICS_NAME, checkpoints,
                   checkpoints / LAST_NAME, checkpoints / BEST_NAME, root / EVAL_DIR, root / TENSORBOARD_DIR)


#: a run's files that are not checkpoints, and what each is
_NOT_CHECKPOINTS = {CONFIG_NAME: "config", SPLIT_NAME: "split", METRICS_NAME: "metrics", LOCK_NAME: "lock file"}


def find_checkpoint(run: str | os.PathLike) -> tuple[Path, Path]:
    """``(run folder, checkpoint file)`` for a run folder (the first of
    :data:`CHECKPOINT_CANDIDATES` in it) or a checkpoint file (its run folder is the one above
    ``checkpoints/``). InputError naming the path when there is none, and when it is one of a
    run's other files (its config.toml, split.json, metrics.csv), saying what to give instead."""
    refuse_link_loop(run)
    path = Path(run)
    if path.is_file():
        if path.name in _NOT_CHECKPOINTS:
            raise InputError(f"a run's {_NOT_CHECKPOINTS[path.name]}, not a checkpoint: give the run folder "
                             f"{path.parent} or {RunFolder.of(path.parent).best}", path=path)
        folder = path.parent.parent if path.parent.name == CHECKPOINTS_DIR else path.parent
        return folder, path
    if not path.exists():
        raise InputError("no such run folder or checkpoint", path=path)
    for candidate in CHECKPOINT_CANDIDATES:
        if (path / candidate).is_file():
            return path, path / candidate
    raise InputError("not a run folder: no checkpoints/best.pt or checkpoints/last.pt", path=path)


def write_split(path: str | os.PathLike, entries: Iterable) -> None:
    """split.json: ``{"sequences": [entry.to_dict(), ...]}`` of the run's sequence entries, atomically."""
    atomic_write_text(path, json.dumps({"sequences": [e.to_dict() for e in entries]}))


def reset_metrics(path: str | os.PathLike) -> None:
    """metrics.csv with its header and no rows."""
    atomic_write_text(path, ",".join(METRICS_FIELDS) + "\n")


def truncate_metrics(path: str | os.PathLike, last_epoch: int) -> None:
    """Drop the rows after ``last_epoch`` (written by a run killed before its checkpoint)."""
    path = Path(path)
    if not path.exists():
        return reset_metrics(path)
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(r["epoch"]) <= last_epoch]
    reset_metrics(path)
    for r in rows:
        append_metrics(path, r)


def append_metrics(path: str | os.PathLike, row: dict) -> None:
    """One epoch's row (keys outside :data:`METRICS_FIELDS` are left out)."""
    with open(path, "a", newline="") as f:
        csv.DictWriter(f, METRICS_FIELDS, extrasaction="ignore").writerow(row)


def read_metrics_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The columns of a metrics.csv as float arrays (empty or non-numeric cells become NaN)."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    columns: dict[str, list[float]] = {}
    for row in rows:
        for key, value in row.items():
            if key is None:
                continue
            try:
                number = float(value)
            except (TypeError, ValueError):
                number = math.nan
            columns.setdefault(key, []).append(number)
    return {k: np.asarray(v, dtype=np.float64) for k, v in columns.items()}


@contextlib.contextmanager
def locked_run(out: str | os.PathLike) -> Iterator[Path]:
    """Hold the lock of the run folder ``out`` (made if missing) while the block runs.

    InputError when ``out`` is not a folder, or when another process holds the lock (naming its
    pid and host)."""
    refuse_link_loop(out)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError("is a file, not a run folder", path=out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK_NAME
    fd = _acquire(path)
    try:
        yield path
    finally:
        with contextlib.suppress(OSError):
            path.unlink()  # while still locked: a process waiting on this inode then retries on a new one
        os.close(fd)


def _acquire(path: Path) -> int:
    for _ in range(10):  # the file may be replaced between open and flock: retry on the new one
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            holder = _read_holder(fd)
            os.close(fd)
            if err.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            raise InputError("the run folder is in use by another training "
                             f"({holder or 'a process that has not written its pid yet'})", path=path) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if not same:
            os.close(fd)
            continue
        previous = _read_holder(fd)
        if previous:
            log.info("%s: taking over the lock left by %s (that process has ended)", path, previous)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        return fd
    raise InputError("the run folder's lock keeps changing under this process", path=path)


def _read_holder(fd: int) -> str:
    try:
        return os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
    except OSError:
        return ""


def existing_run_files(out: str | os.PathLike) -> list[Path]:
    """The files of a run already in ``out`` (none: it may hold a new run)."""
    out = Path(out)
    return [out / name for name in RUN_FILES if (out / name).exists()]


def discard_unstarted_run(out: str | os.PathLike, *, made_folder: bool) -> bool:
    """After a new run in ``out`` failed: when it has no ``checkpoints/last.pt`` (it cannot be
    resumed), remove what it wrote (its files and folders; the whole of ``out`` when
    ``made_folder``, the start having made it), so that ``out`` takes a new run or is gone, and
    say so in one warning. Returns whether it removed anything; a run with a checkpoint is kept
    (``--resume`` goes on from it)."""
    out = Path(out)
    folder = RunFolder.of(out)
    if folder.last.exists() or not out.is_dir():
        return False
    if made_folder:
        shutil.rmtree(out, ignore_errors=True)
        log.warning("%s: removed the run folder: the training failed before its first checkpoint", out)
        return True
    found = [name for name in (*RUN_FILES, *RUN_FOLDERS) if (out / name).exists() or (out / name).is_symlink()]
    for name in found:
        path = out / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                path.unlink()
    if found:
        log.warning("%s: removed what the failed start wrote (%s): the training failed before its first checkpoint",
                    out, ", ".join(found))
    return bool(found)


def start_run(out: str | os.PathLike, *, force: bool = False) -> None:
    """Make ``out`` ready for a new run: refused with an InputError when it holds one, unless
    ``force``, which removes the old run's files and output folders first."""
    out = Path(out)
    found = existing_run_files(out)
    if not found:
        return
    if not force:
        raise InputError("holds a run already: resume it (--resume), start it over (--force) or train into "
                         "another folder", path=out, value=", ".join(f.name for f in found))
    log.warning("%s: starting the run over (force): removing %s", out, ", ".join(str(f.relative_to(out)) for f in found))
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for name in RUN_FOLDERS:
        folder = out / name
        if folder.is_dir() and not folder.is_symlink():
            shutil.rmtree(folder)
        elif folder.exists() or folder.is_symlink():
            folder.unlink()
