"""Write files so that readers never see half of one: a temporary file beside it, then rename.

The temporary file is ``.NAME.PID-HOST.XXXXXXXX.tmp`` (HOST: a hash of the host name). A process
killed while it writes leaves one behind; the next atomic write into that folder (once per
process and folder) removes those of processes of this host that have ended, and any other
``.NAME.*.tmp`` (an older naming, another host) untouched for :data:`STALE_TEMPORARY_AGE_S`.

A command's output follows one rule (:func:`check_output`, :func:`atomic_folder`): an output
that is there already (a file, a folder that holds anything) is refused, naming what it holds,
unless ``force``; a folder is written whole into a temporary folder beside it (named as a
temporary file is, swept the same way) and renamed, so it appears complete and replaces an old
one whole: nothing of the old one is left beside the new.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import os
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path

from eventpose.errors import InputError

log = logging.getLogger(__name__)

#: a temporary file whose writer cannot be told alive or dead is stale after this long untouched
STALE_TEMPORARY_AGE_S = 3600.0
_HOST = hashlib.sha1(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:8]
_TEMPORARY = re.compile(r"^\..+\.(?P<pid>\d+)-(?P<host>[0-9a-f]{8})\.[^.]+\.tmp$")
_LEGACY_TEMPORARY = re.compile(r"^\..+(\.[^.]+\.tmp|\.tmp-\d+-[0-9a-f]+)$")  # mkstemp's, text.py's and the cache's
_swept: set[str] = set()


def refuse_link_loop(*paths: str | os.PathLike | None) -> None:
    """InputError ``PATH: a symbolic link loop`` for the first of ``paths`` that is a symbolic
    link loop (``ln -s a b; ln -s b a``) or lies beyond one: ``os.stat`` says ELOOP, where
    ``Path.exists`` says False ("no such file"), ``mkdir`` "File exists" and ``resolve``
    RuntimeError. None, ``-`` and open streams are skipped; other errors are left to the caller.

    >>> import tempfile
    >>> folder = Path(tempfile.mkdtemp())
    >>> (folder / "a").symlink_to(folder / "b"); (folder / "b").symlink_to(folder / "a")
    >>> refuse_link_loop(folder / "a")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    eventpose.errors.InputError: .../a: a symbolic link loop
    """
    for path in paths:
        if path is None or not isinstance(path, (str, os.PathLike)) or os.fspath(path) == "-":
            continue
        try:
            os.stat(path)
        except OSError as err:
            if err.errno == errno.ELOOP:
                raise InputError("a symbolic link loop", path=path) from None
        except ValueError:  # a NUL in the name: the caller's own error
            continue


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on any error it is
    removed and ``path`` is left as it was."""
    refuse_link_loop(path)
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
        try:
            yield Path(tmp)
        except Exception as err:
            _raise_if_full(err, path)
            raise
        with _naming(path):
            os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


#: the errnos of a write that found no room: a full disk, a file-size limit (``ulimit -f``, with
#: SIGXFSZ ignored as the CLI does), a quota
FULL_ERRNOS = {errno.ENOSPC: "", errno.EFBIG: " (file too large: the file-size limit, ulimit -f)",
               errno.EDQUOT: " (disk quota exceeded)"}
_HDF5_ERRNO = re.compile(r"errno = (\d+)")


def full_errno(err: BaseException) -> int | None:
    """The errno of :data:`FULL_ERRNOS` behind ``err``, or None: an OSError's own, one in its
    chain of causes (torch's ``inline_container.cc`` RuntimeError follows the OSError that the
    file object raised), or one HDF5 quotes in its text (``errno = 28``), as h5py reports a
    failed write.

    >>> full_errno(RuntimeError("unexpected pos 576 vs 534"))
    >>> full_errno(RuntimeError("Can't write data (file write failed: errno = 28, ...)"))
    28
    """
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, OSError) and err.errno in FULL_ERRNOS:
            return err.errno
        for match in _HDF5_ERRNO.finditer(str(err)):
            if int(match[1]) in FULL_ERRNOS:
                return int(match[1])
        err = err.__cause__ or err.__context__
    return None


class NoSpaceError(OSError):
    """A write that found no room (:data:`FULL_ERRNOS`), naming the file it was writing; what the
    file replaced is intact (the write went to a temporary file). ``str()`` reads ``no space
    left on device while writing FILE``, the CLI's line.

    >>> str(NoSpaceError(errno.ENOSPC, "run/last.pt"))
    'no space left on device while writing run/last.pt'
    """

    def __init__(self, number: int, filename: str) -> None:
        super().__init__(number, "no space left on device" + FULL_ERRNOS.get(number, ""), filename)

    def __str__(self) -> str:
        return f"no space left on device while writing {self.filename}{FULL_ERRNOS.get(self.errno, '')}"


def _raise_if_full(err: Exception, path: Path, inside: Path | None = None) -> None:
    """Raise a :class:`NoSpaceError` naming ``path`` (or, for a write into the temporary folder
    ``inside``, ``path``'s entry the OSError names) when ``err`` is a write that found no room."""
    if isinstance(err, NoSpaceError):
        return
    number = full_errno(err)
    if number is None:
        return
    name = str(path)
    filename = getattr(err, "filename", None)
    if inside is not None and filename is not None:
        with contextlib.suppress(ValueError):
            name = str(path / Path(os.fspath(filename)).relative_to(inside))
    raise NoSpaceError(number, name) from err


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
        if not name.startswith("."):
            continue
        match = _TEMPORARY.match(name)
        try:
            is_folder = entry.is_dir(follow_symlinks=False)
            if not (entry.is_file(follow_symlinks=False) or (is_folder and match)):  # a folder: atomic_folder's
                continue
            if match and match["host"] == _HOST:
                stale = not _is_alive(int(match["pid"]))
            else:
                stale = (match or _LEGACY_TEMPORARY.match(name)) and now - entry.stat().st_mtime > STALE_TEMPORARY_AGE_S
            if stale:
                shutil.rmtree(entry.path) if is_folder else os.unlink(entry.path)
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


# -------------------------------------------------------------------------------- outputs
def check_output(path: str | os.PathLike, *, force: bool = False, kind: str = "folder",
                 flag: str = "--force") -> None:
    """Refuse to write the output ``path`` over what is there: InputError naming ``path`` and what
    it holds when it is a file or a folder that holds anything, unless ``force``. ``kind`` is
    what the output is, "folder" or "file": a file output named like a folder (a trailing
    ``/``, or a folder that exists) is an InputError, force or not; ``flag`` is the option the
    message offers. Nothing is written or removed."""
    refuse_link_loop(path)
    text = os.fspath(path)
    path = Path(path)
    if kind == "file":
        if text.endswith(("/", os.sep)) or path.is_dir():
            raise InputError("is a folder: name the file to write", path=text)
        if path.exists() and not force:
            raise InputError(f"exists already: give {flag} to replace it, or choose another file", path=path)
        return
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        if not force:
            raise InputError(f"is a file, not a folder: give {flag} to replace it, or choose another folder", path=path)
        return
    held = _contents(path)
    if held and not force:
        raise InputError(f"holds {held} already: give {flag} to replace the folder whole, or choose another",
                         path=path)
    cwd = Path.cwd()
    if held and (path.resolve() == cwd or path.resolve() in cwd.parents):
        raise InputError(f"holds the working folder: {flag} does not replace it; choose another folder", path=path)


def _contents(folder: Path, shown: int = 4) -> str:
    """What ``folder`` holds, a few names and a count ("" when empty or missing)."""
    try:
        names = sorted(os.listdir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return ""
    if len(names) > shown:
        return ", ".join(names[:shown]) + f" and {len(names) - shown} more"
    return ", ".join(names)


@contextlib.contextmanager
def atomic_folder(path: str | os.PathLike, *, force: bool = False, flag: str = "--force"):
    """Yield an empty temporary folder beside the folder ``path``; on success it becomes
    ``path``, whole, and what was there (with ``force``) is removed; on any error it is removed
    and ``path`` is left as it was. ``path`` that holds anything already is refused first
    (:func:`check_output`; ``flag`` in its message), and again if something appeared in it while
    the folder was written. An empty folder that exists is kept (it may be a mount point or the
    working folder): the new entries are moved into it."""
    check_output(path, force=force, flag=flag)
    path = Path(os.path.abspath(path))  # "." and "out/" have a name and a parent
    with _naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
    _sweep_once(path.parent)
    prefix = f".{path.name}.{os.getpid()}-{_HOST}."
    with _naming(path):
        tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=".tmp", dir=path.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; give the folder the usual mode
        try:
            yield tmp
        except Exception as err:
            _raise_if_full(err, path, tmp)
            raise
        with _naming(path):
            _replace_folder(tmp, path, force=force, flag=flag, prefix=prefix)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _replace_folder(new: Path, path: Path, *, force: bool, flag: str, prefix: str) -> None:
    """Make the folder ``new`` ``path``: renamed to it when there is nothing there; its entries
    moved into an empty folder; with ``force``, anything else renamed aside first, then removed."""
    if not os.path.lexists(path):
        os.rename(new, path)
        return
    if path.is_dir() and not path.is_symlink() and not _contents(path):
        for name in os.listdir(new):
            os.rename(new / name, path / name)
        os.rmdir(new)
        return
    if not force:  # it filled while the folder was written
        check_output(path, flag=flag)
    if path.is_symlink() or not path.is_dir():
        path.unlink()
        os.rename(new, path)
        return
    old = Path(tempfile.mkdtemp(prefix=prefix, suffix=".tmp", dir=path.parent))
    os.replace(path, old)  # a folder onto an empty folder
    os.rename(new, path)
    shutil.rmtree(old, ignore_errors=True)
