"""A binary cache of a sequence's events, so that only the first read parses text.

Every reader goes through it the same way, :func:`read_through`: the fresh entry if there is one,
else the reader's own read, then written. An entry is one ``.npy`` per column (``t`` float64,
``x`` uint16, ``y`` uint16, ``p`` int8) in a folder of its own (with ``extras.npz``, the poses
and calibration, for a source that holds them: a ROS bag), plus a small JSON meta that names
that folder, the source's fingerprint (size, ``mtime_ns``, ``ctime_ns``, inode, device and a
sha256 hash of the whole file, re-hashed only when a stat field moves: :func:`source_fingerprint`,
the one fingerprint of a source), the sensor size and the number of
events. Reopening memory-maps the columns (``np.load(mmap_mode="r")``): no parsing, no copy,
well under a second for any size.

Where: ``cache_dir`` if given, else ``$EVENTPOSE_CACHE_DIR``; in both cases an entry lives in a
subfolder named by the source's stem and a hash of its absolute path. Otherwise next to the data,
``<sequence folder>/.eventpose-cache/`` (``<zip's folder>/.eventpose-cache/<zip name>/`` for a
zip) when that can be written, else ``$XDG_CACHE_HOME/eventpose/`` (``~/.cache/eventpose/``),
keyed by the hash of the absolute path.

Keys and freshness: the entry's name holds the options that change the content (``sort``, the
sensor size asked for); the meta must match the source's current fingerprint, else the entry
is stale and the text is read again.

Atomicity: the columns are written into a fresh folder, then the meta is written to a temporary
file and moved over the old one with ``os.replace``, which is the commit. A run killed at any
point leaves either the old entry or the new one; orphaned folders are removed by a later write.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
import uuid
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from eventpose.atomic import atomic_write_text
from eventpose.io.zips import ZIP_SUFFIX
from eventpose.types import (
    P_DTYPE,
    T_DTYPE,
    XY_DTYPE,
    Calibration,
    EventArray,
    PoseArray,
)

log = logging.getLogger(__name__)

FORMAT_VERSION = 3  # 2: the fingerprint holds the inode and a content hash; 3: ctime, device, whole-file hash
ENV_VAR = "EVENTPOSE_CACHE_DIR"
LOCAL_DIR_NAME = ".eventpose-cache"
COLUMNS = (("t", T_DTYPE), ("x", XY_DTYPE), ("y", XY_DTYPE), ("p", P_DTYPE))
#: the poses and calibration of an entry that has them, beside its columns
EXTRAS_FILE = "extras.npz"
#: a data folder not referenced by a meta and older than this is an orphan of a killed run
_ORPHAN_AGE_S = 600.0


@dataclass(frozen=True)
class CacheOptions:
    """The reading options that change the cached content."""

    sort: bool = False
    sensor_size: tuple[int, int] | None = None  # as asked for; None: the file's header or the default

    @property
    def key(self) -> str:
        size = "auto" if self.sensor_size is None else f"{self.sensor_size[0]}x{self.sensor_size[1]}"
        return f"events-{'sorted' if self.sort else 'asis'}-{size}"


def key_part(name: str) -> str:
    """``name`` (a file's) as a part of an entry's key: letters, digits and ``._-`` kept, any
    other character ``_``."""
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in name)


#: the whole file is hashed, read in blocks of this size (sha256, which OpenSSL runs with the
#: CPU's SHA instructions: measured 1.8x blake2b's speed on this machine)
_HASH_BLOCK = 4 << 20
_HASH = "sha256"
#: a hash taken less than this long after the file's last change (its ctime) is not trusted on
#: the stat fields alone later: a write in the same timestamp tick would not show in them
_RACY_NS = 2_000_000_000
#: the stat fields and content hash of the files hashed in this process: path -> record
_memo: dict[str, tuple[tuple[int, ...], int, int]] = {}


def _stat_fields(st: os.stat_result) -> tuple[int, int, int, int, int]:
    return st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev


def _content_hash(fd: int, size: int) -> int:
    """sha256 of the whole file (its size included), as a 63-bit integer."""
    digest = hashlib.new(_HASH)
    digest.update(size.to_bytes(8, "little"))
    buffer = bytearray(_HASH_BLOCK)
    view = memoryview(buffer)
    offset = 0
    while True:
        n = os.preadv(fd, [buffer], offset) if hasattr(os, "preadv") else _pread_into(fd, buffer, offset)
        if not n:
            break
        digest.update(view[:n])
        offset += n
    return int.from_bytes(digest.digest()[:8], "little") >> 1


def _pread_into(fd: int, buffer: bytearray, offset: int) -> int:
    block = os.pread(fd, len(buffer), offset)
    buffer[:len(block)] = block
    return len(block)


def source_fingerprint(source: str | os.PathLike, known: list | tuple | None = None) -> tuple[int, ...]:
    """``(size, mtime_ns, ctime_ns, inode, device, content hash, hashed_at_ns)`` of a file: what
    tells a cache entry it is stale (compare with :func:`same_source`).

    The hash covers the whole file (sha256, read in 4 MiB blocks). It is recomputed whenever any stat
    field differs from the last hash's (``known``, a fingerprint stored with a cache entry, or this
    process's last hash of the file), so an unchanged file is not read again, and any write (which
    moves the ctime, which no user can set back) or replacement (the inode) is hashed anew; a hash
    taken within :data:`_RACY_NS` of the file's ctime is never reused. Raises OSError when the file
    cannot be read."""
    path = os.path.abspath(source)
    with open(path, "rb") as f:
        st = os.fstat(f.fileno())
        fields = _stat_fields(st)
        for record in (_memo.get(path), _as_record(known)):
            if record is not None and record[0] == fields and record[2] - st.st_ctime_ns >= _RACY_NS:
                _memo[path] = record
                return (*fields, record[1], record[2])
        hashed_at = time.time_ns()
        value = _content_hash(f.fileno(), st.st_size)
        if _stat_fields(os.fstat(f.fileno())) != fields:  # written while hashed: never reuse it
            hashed_at = st.st_ctime_ns
    _memo[path] = (fields, value, hashed_at)
    return (*fields, value, hashed_at)


def _as_record(fingerprint: list | tuple | None) -> tuple[tuple[int, ...], int, int] | None:
    if fingerprint is None or len(fingerprint) != 7:
        return None
    try:
        values = [int(v) for v in fingerprint]
    except (TypeError, ValueError):
        return None
    return tuple(values[:5]), values[5], values[6]


def same_source(a: list | tuple | None, b: list | tuple | None) -> bool:
    """Whether two fingerprints name the same content: the stat fields and the hash (the time of
    hashing aside)."""
    return a is not None and b is not None and len(a) == len(b) == 7 and list(a[:6]) == list(b[:6])


def _tag(source: Path) -> str:
    digest = hashlib.sha1(os.fsencode(str(source))).hexdigest()[:16]
    stem = source.parent.name if source.suffix == ".txt" else source.stem
    return f"{stem}-{digest}"


def candidate_dirs(source: str | os.PathLike, cache_dir: str | os.PathLike | None = None) -> list[Path]:
    """The folders where the cache of ``source`` (an events.txt or a .zip) may live, preferred first."""
    source = Path(source).resolve()
    base = cache_dir if cache_dir is not None else os.environ.get(ENV_VAR) or None
    if base is not None:
        return [Path(base).expanduser() / _tag(source)]
    local = source.parent / LOCAL_DIR_NAME
    if source.suffix.lower() == ZIP_SUFFIX:
        local = local / source.name
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return [local, Path(xdg) / "eventpose" / _tag(source)]


class CacheEntry(NamedTuple):
    """What an entry holds: the events and the sensor size ``(width, height)``; a reader whose
    source holds its ground truth and calibration too (a ROS bag) keeps them beside."""

    events: EventArray
    sensor_size: tuple[int, int]
    poses: PoseArray | None = None
    calibration: Calibration | None = None


def read_through(
    source: str | os.PathLike,
    options: CacheOptions,
    read: Callable[[], CacheEntry],
    *,
    use_cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
    accept: Callable[[CacheEntry], bool] | None = None,
) -> CacheEntry:
    """The one way every reader goes through the cache: the fresh entry of ``source`` for
    ``options`` when there is one (and ``accept`` takes it), else ``read()``, which is then
    written unless ``source`` changed while it was read (a warning). ``use_cache=False`` reads
    and writes nothing here."""
    source = Path(source)
    if use_cache:
        loaded = load_entry(source, options, cache_dir=cache_dir)
        if loaded is not None and (accept is None or accept(loaded)):
            return loaded
    before = _fingerprint_or_none(source) if use_cache else None
    entry = read()
    if before is not None:
        if not same_source(_fingerprint_or_none(source), before):
            log.warning("%s changed while it was read; not caching it", source)
        else:
            save_entry(source, entry, options, fingerprint=before, cache_dir=cache_dir)
    return entry


def _fingerprint_or_none(source: Path, known: list | None = None) -> tuple[int, ...] | None:
    try:
        return source_fingerprint(source, known)
    except OSError:  # missing or unreadable: the reader says what is wrong
        return None


def load_entry(
    source: str | os.PathLike,
    options: CacheOptions,
    *,
    cache_dir: str | os.PathLike | None = None,
) -> CacheEntry | None:
    """The cached entry of ``source``: events as read-only memory-mapped columns, the sensor size
    ``(width, height)``, and the poses and calibration when they were saved; None when there is
    no fresh entry (missing, stale, or unreadable)."""
    source = Path(source)
    if not source.is_file():
        return None
    for folder in candidate_dirs(source, cache_dir):
        meta_path = folder / f"{options.key}.json"
        try:
            meta = json.loads(meta_path.read_text())
            stored = meta.get("source_fingerprint")
        except (OSError, ValueError, AttributeError):
            continue
        if meta.get("format") != FORMAT_VERSION or not same_source(_fingerprint_or_none(source, stored), stored):
            log.info("cache %s is stale", meta_path)
            continue
        try:
            data = folder / meta["data"]
            n = int(meta["num_events"])
            columns = []
            for name, dtype in COLUMNS:
                a = np.load(data / f"{name}.npy", mmap_mode="r", allow_pickle=False)
                if a.shape != (n,) or a.dtype != dtype:
                    raise ValueError(f"{name}.npy has shape {a.shape} and dtype {a.dtype}")
                columns.append(a)
            size = (int(meta["width"]), int(meta["height"]))
            poses, calibration = _load_extras(data) if meta.get("extras") else (None, None)
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as err:
            log.warning("ignoring the broken cache %s: %s", meta_path, err)
            continue
        log.info("events of %s from the cache %s", source, data)
        return CacheEntry(EventArray(*columns), size, poses, calibration)
    return None


def save_entry(
    source: str | os.PathLike,
    entry: CacheEntry,
    options: CacheOptions,
    *,
    fingerprint: tuple[int, ...] | None = None,
    cache_dir: str | os.PathLike | None = None,
) -> Path | None:
    """Write the cache entry of ``source`` (atomically, see the module doc) in the first folder
    of :func:`candidate_dirs` that can be written. ``fingerprint`` is the source's
    :func:`source_fingerprint` when it was read (default: now). Returns the meta's path, or None
    when no folder could be written (logged as a warning: the cache is an optimisation, never a
    failure)."""
    source = Path(source)
    fingerprint = tuple(fingerprint if fingerprint is not None else source_fingerprint(source))
    events, sensor_size = entry.events, entry.sensor_size
    has_extras = entry.poses is not None or entry.calibration is not None
    errors = []
    for folder in candidate_dirs(source, cache_dir):
        data = folder / f"{options.key}-{uuid.uuid4().hex[:12]}"
        try:
            data.mkdir(parents=True)
            for name, _ in COLUMNS:
                np.save(data / f"{name}.npy", getattr(events, name), allow_pickle=False)
            if has_extras:
                _save_extras(data, entry)
            meta = {
                "format": FORMAT_VERSION,
                "source": str(source.resolve()),
                "source_size": fingerprint[0],
                "source_mtime_ns": fingerprint[1],
                "source_fingerprint": list(fingerprint),
                "num_events": len(events),
                "width": int(sensor_size[0]),
                "height": int(sensor_size[1]),
                "sort": options.sort,
                "sensor_size": None if options.sensor_size is None else list(options.sensor_size),
                "data": data.name,
                "extras": has_extras,
                "written": time.time(),
            }
            meta_path = folder / f"{options.key}.json"
            previous = _referenced_data(meta_path)
            atomic_write_text(meta_path, json.dumps(meta, indent=1))  # the commit
        except OSError as err:
            errors.append(f"{folder}: {err}")
            shutil.rmtree(data, ignore_errors=True)
            continue
        _remove_orphans(folder, options.key, keep=data.name, previous=previous)
        log.info("cached the events of %s in %s", source, data)
        return meta_path
    log.warning("could not write the event cache of %s (%s)", source, "; ".join(errors))
    return None


def _save_extras(data: Path, entry: CacheEntry) -> None:
    """The poses and calibration of ``entry`` into the entry's folder ``data`` (before the commit)."""
    poses, c = entry.poses, entry.calibration
    with open(data / EXTRAS_FILE, "wb") as f:
        np.savez(f, pose_t=poses.t if poses is not None else np.zeros(0),
                 pose7=poses.as_array() if poses is not None else np.zeros((0, 7)),
                 has_poses=np.array(poses is not None),
                 calibration=np.array([c.fx, c.fy, c.cx, c.cy, *c.distortion]) if c is not None else np.zeros(0))


def _load_extras(data: Path) -> tuple[PoseArray | None, Calibration | None]:
    with np.load(data / EXTRAS_FILE, allow_pickle=False) as z:
        poses = PoseArray.from_array(z["pose_t"], z["pose7"]) if bool(z["has_poses"]) else None
        c = z["calibration"].tolist()
    return poses, (Calibration(*c[:4], distortion=tuple(c[4:])) if c else None)


def _referenced_data(meta_path: Path) -> str | None:
    try:
        return json.loads(meta_path.read_text()).get("data")
    except (OSError, ValueError, AttributeError):
        return None


def _remove_orphans(folder: Path, key: str, *, keep: str, previous: str | None) -> None:
    """Remove the generation that ``keep`` replaced, and data folders of killed runs (unreferenced
    and old: a young one may be another run's write in progress)."""
    now = time.time()
    for entry in folder.glob(f"{key}-*"):
        if entry.name == keep or not entry.is_dir():
            continue
        try:
            if entry.name == previous or now - entry.stat().st_mtime > _ORPHAN_AGE_S:
                shutil.rmtree(entry, ignore_errors=True)
        except OSError:
            pass
