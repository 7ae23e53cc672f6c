"""Write files so that readers never see half of one: a temporary file beside it, then rename.

The temporary file is ``.NAME.PID-HOST.XXXXXXXX.tmp`` (HOST: a hash of the host name). A process
killed while it writes leaves one behind; the next atomic write into that folder (once per
process and folder) removes those of processes of this host that have ended, and any other
``.NAME.*.tmp`` (an older naming, another host) untouched for :data:`STALE_TEMPORARY_AGE_S`.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import os
import re
import socket
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path

log = logging.getLogger(__name__)

#: a temporary file whose writer cannot be told alive or dead is stale after this long untouched
STALE_TEMPORARY_AGE_S = 3600.0
_HOST = hashlib.sha1(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:8]
_TEMPORARY = re.compile(r"^\..+\.(?P<pid>\d+)-(?P<host>[0-9a-f]{8})\.[^.]+\.tmp$")
_LEGACY_TEMPORARY = re.compile(r"^\..+(\.[^.]+\.tmp|\.tmp-\d+-[0-9a-f]+)$")  # mkstemp's, text.py's and the cache's
_swept: set[str] = set()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on any error it is
    removed and ``path`` is left as it was."""
    path = Path(path)
    with _naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.is_dir():
            raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", str(path))
    _sweep_once(path.parent)
    with _naming(path):
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}-{_HOST}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
    try:
        yield Path(tmp)
        with _naming(path):
            os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def _naming(path: Path):
    """OSErrors inside name ``path``, the file being written, not the hidden temporary (nor a
    parent folder that is a file: that one is named as it is)."""
    try:
        yield
    except OSError as err:
        if err.filename is not None and Path(err.filename) in path.parents:
            if isinstance(err, FileExistsError):  # mkdir of a folder that is a file
                raise NotADirectoryError(errno.ENOTDIR, "is a file, not a folder", err.filename) from None
            raise
        if err.filename is not None and Path(err.filename) == path:
            raise
        raise type(err)(err.errno, err.strerror, str(path)) from None


def remove_stale_temporaries(folder: str | os.PathLike, *, now: float | None = None) -> list[Path]:
    """Remove the temporary files of atomic writes in ``folder`` that no write will finish (see
    the module doc); return their paths. Errors (a folder that cannot be read) remove nothing."""
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        name = entry.name
        if not name.startswith(".") or not entry.is_file(follow_symlinks=False):
            continue
        match = _TEMPORARY.match(name)
        try:
            if match and match["host"] == _HOST:
                stale = not _is_alive(int(match["pid"]))
            else:
                stale = (match or _LEGACY_TEMPORARY.match(name)) and now - entry.stat().st_mtime > STALE_TEMPORARY_AGE_S
            if stale:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except OSError:
            continue
    if removed:
        log.info("removed %d temporary files of interrupted writes in %s", len(removed), folder)
    return removed


def _sweep_once(folder: Path) -> None:
    key = os.fspath(folder.resolve())
    if key not in _swept:
        _swept.add(key)
        remove_stale_temporaries(folder)


def _is_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OverflowError:
        return False  # a pid no process can have
    except PermissionError:
        return True  # another user's process
    return True


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_pieces(path: str | os.PathLike, pieces: Iterable[bytes | bytearray | memoryview]) -> Path:
    """Write the bytes-like ``pieces`` one after another to ``path``, atomically
    (:func:`atomic_path`): readers see the old file or the new one, never a part. Returns
    ``path``."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        for piece in pieces:
            f.write(piece)
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    return atomic_write_pieces(path, [data])


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    return atomic_write_bytes(path, text.encode("utf-8"))
