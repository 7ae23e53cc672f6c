"""Run folders: one training writes a folder at a time, and a new run never overwrites an old one.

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
import errno
import fcntl
import logging
import os
import shutil
import socket
from collections.abc import Iterator
from pathlib import Path

from eventpose.errors import InputError

log = logging.getLogger(__name__)

LOCK_NAME = ".train.lock"
#: what makes a folder a run, checkpoints first (the order they are removed in)
RUN_FILES = ("checkpoints/last.pt", "checkpoints/best.pt", "metrics.csv", "split.json", "config.toml")
#: folders of a run's outputs that describe its models (removed when it starts over)
RUN_FOLDERS = ("checkpoints", "eval", "tensorboard")


@contextlib.contextmanager
def locked_run(out: str | os.PathLike) -> Iterator[Path]:
    """Hold the lock of the run folder ``out`` (made if missing) while the block runs.

    InputError when ``out`` is not a folder, or when another process holds the lock (naming its
    pid and host)."""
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
