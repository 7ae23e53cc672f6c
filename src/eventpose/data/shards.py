"""Prepared event images on disk: built once, memory-mapped by every process that reads them.

A *shard* is the representation of every window of one sequence, for one representation (and
its options) and one fraction, as a single ``.npy`` file: the paper's polarity image as uint8
codes (K, H, W) (:func:`~eventpose.data.representations.polarity_codes`, 1 byte a pixel), any other
representation as float32 (K, C, H, W). Readers open it with ``np.load(mmap_mode="r")``
(:func:`open_shard`): the DataLoader workers and the ranks of a training on one machine share
the page cache's one copy, and a process holds no more than the rows of the batch it reads, so
its memory does not grow with the number or the length of the sequences.

Keys and freshness: a shard's file name holds a hash (:func:`shard_key`) of everything its
content depends on: the sequence's fingerprint (:func:`sequence_fingerprint`: the
:func:`~eventpose.io.cache.source_fingerprint` of each file of the sequence's folder or of its
file and a hash of sampled events, the number of events and the sensor size; for a sequence
with no path, a hash of all its event columns), the windows (their index ranges and times, hashed whole), the representation,
its options and the fraction. A file with that name is fresh; anything changed gives another
name, and the shard is built again. Shards left by older keys are not removed (delete the
folder to reclaim them).

Atomicity: a shard is filled in a temporary file beside it and renamed when complete
(:func:`eventpose.atomic.atomic_path`), so a reader never sees half of one and a killed
preparation leaves nothing that looks fresh.

Integrity: beside each shard, ``NAME.npy.hash.json`` holds its
:func:`~eventpose.io.cache.source_fingerprint` (a sha256 of the whole file, with the stat
fields it was taken at), written after the rename. A shard is used only when its content still
has that hash (re-read only when a stat field moved): a damaged shard, or one without its hash
(a killed preparation between the rename and the hash), is removed and built again by
:func:`prepare_shards`, with one warning line naming it; :func:`existing_shard` does not offer it.

Parallel: :func:`prepare_shards` cuts the windows of all the sequences that lack a shard into
chunks of at most :data:`CHUNK_BYTES` of output and fills them with ``jobs`` forked processes,
each writing its rows straight into the memory-mapped temporary file (no copy through the
parent). Where fork is unavailable it works in this process.

Where: ``shards_dir`` if given, else ``$EVENTPOSE_CACHE_DIR/shards``, else
``$XDG_CACHE_HOME/eventpose/shards`` (``~/.cache/eventpose/shards``): :func:`default_shards_dir`.

Augmentation (the speed augmentation, data.speed_min / speed_max, too) changes a window's events
at every draw, so an augmented training cannot read prepared images: its training windows are
formed from the (memory-mapped) events batch by batch, and shards serve its validation windows
only (see :func:`eventpose.training.train.prepare_data`).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import logging
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eventpose.atomic import atomic_path, atomic_write_text
from eventpose.data.representations import (
    codes_to_image,
    num_channels,
    polarity_codes,
    represent,
)
from eventpose.data.windows import Windows, select_fraction
from eventpose.errors import InputError, one_line
from eventpose.io.cache import ENV_VAR, key_part, source_fingerprint
from eventpose.progress import progress_bar

log = logging.getLogger(__name__)
from eventpose.types import Sequence

FORMAT_VERSION = 2  # 2: a shard carries its content hash beside it
#: a chunk of prepared windows (one task of the process pool) holds at most this many bytes
CHUNK_BYTES = 8 << 20
SHARDS_DIR_NAME = "shards"


@dataclass(frozen=True)
class ShardSpec:
    """What a shard holds of a sequence's windows: ``representation`` with
    ``representation_options``, from the last ``fraction`` of each window's events."""

    representation: str = "polarity"
    representation_options: dict = field(default_factory=dict)
    fraction: float = 1.0

    @property
    def stores_codes(self) -> bool:
        """The paper's image is kept as uint8 codes (K, H, W); any other as float32 (K, C, H, W)."""
        return self.representation == "polarity"

    def row_shape(self, shape: tuple[int, int]) -> tuple[int, ...]:
        """The shape of one window's row in the shard, for a sensor ``(height, width)``."""
        if self.stores_codes:
            return tuple(shape)
        return (num_channels(self.representation, **self.representation_options), *shape)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.uint8 if self.stores_codes else np.float32)


def default_shards_dir() -> Path:
    """``$EVENTPOSE_CACHE_DIR/shards``, else ``$XDG_CACHE_HOME/eventpose/shards`` (``~/.cache``)."""
    base = os.environ.get(ENV_VAR)
    if base:
        return Path(base).expanduser() / SHARDS_DIR_NAME
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(xdg) / "eventpose" / SHARDS_DIR_NAME


def _source_files(path: Path | None) -> list[Path]:
    """The files a sequence was read from: the file itself, or a folder's visible top-level files."""
    if path is None:
        return []
    path = Path(path)
    if path.is_file():
        return [path]
    if path.is_dir():
        return sorted(p for p in path.iterdir() if p.is_file() and not p.name.startswith("."))
    return []


def sequence_fingerprint(sequence: Sequence) -> dict:
    """What tells a shard of ``sequence`` is stale: each source file's
    :func:`~eventpose.io.cache.source_fingerprint` (the sequence's folder or file; the whole
    file hashed, once a process or when a stat field moved) and a hash of 17 blocks of 4096 events spread over the stream, the
    number of events and the sensor size; for a sequence with no file behind it (simulated in
    memory), a blake2b hash of all its event columns instead."""
    files = _source_files(sequence.path)
    events = sequence.events
    found = {"num_events": len(events), "shape": list(sequence.shape)}
    if files:
        found["files"] = [[p.name, *source_fingerprint(p)[:6]] for p in files]  # the time of hashing aside
        # and sampled events (about 1 MB read): an edit in memory after the read shows where it
        # touches a sampled block or changes the number of events
        index = _sampled_events(len(events))
        found["sampled_events"] = _digest(getattr(events, name)[index] for name in ("t", "x", "y", "p"))
    else:
        found["events"] = _digest(getattr(events, name) for name in ("t", "x", "y", "p"))
    return found


#: events a fingerprint samples of a sequence with files: blocks of this many, evenly spread
_SAMPLE_EVENTS, _SAMPLED_BLOCKS = 4096, 17


def _sampled_events(num: int) -> np.ndarray | slice:
    if num <= _SAMPLE_EVENTS * _SAMPLED_BLOCKS:
        return slice(None)
    starts = np.linspace(0, num - _SAMPLE_EVENTS, _SAMPLED_BLOCKS).astype(np.int64)
    return (starts[:, None] + np.arange(_SAMPLE_EVENTS)).reshape(-1)


def _digest(arrays) -> str:
    digest = hashlib.blake2b(digest_size=16)
    for a in arrays:
        digest.update(np.ascontiguousarray(a).data)
    return digest.hexdigest()


def shard_key(sequence: Sequence, windows: Windows, spec: ShardSpec) -> str:
    """The hash (32 hex digits) of everything a shard of ``windows`` of ``sequence`` depends on."""
    doc = {"format": FORMAT_VERSION, "sequence": sequence_fingerprint(sequence),
           "windows": _digest([windows.start, windows.stop, windows.t_start, windows.t_end]),
           "num_windows": len(windows), "representation": spec.representation,
           "options": spec.representation_options, "fraction": float(spec.fraction)}
    return hashlib.blake2b(json.dumps(doc, sort_keys=True).encode(), digest_size=16).hexdigest()


def shard_path(sequence: Sequence, windows: Windows, spec: ShardSpec,
               shards_dir: str | os.PathLike | None = None) -> Path:
    """Where the shard of ``windows`` of ``sequence`` for ``spec`` lives (it may not exist yet)."""
    folder = Path(shards_dir).expanduser() if shards_dir is not None else default_shards_dir()
    name = f"{key_part(sequence.name)}-{key_part(spec.representation)}-{shard_key(sequence, windows, spec)}.npy"
    return folder / name


def existing_shard(sequence: Sequence, windows: Windows, spec: ShardSpec,
                   shards_dir: str | os.PathLike | None = None) -> Path | None:
    """The path of the fresh shard of ``windows`` of ``sequence`` for ``spec`` where one has been
    prepared, else None (nothing is built)."""
    path = shard_path(sequence, windows, spec, shards_dir)
    expected = (len(select_fraction(windows, spec.fraction)), spec, sequence.shape)
    return path if _usable(path, "not used", expected) else None


#: the file beside a shard that holds its content hash
HASH_SUFFIX = ".hash.json"


def _hash_path(path: Path) -> Path:
    return path.with_name(path.name + HASH_SUFFIX)


def _record_hash(path: Path) -> None:
    atomic_write_text(_hash_path(path), json.dumps(list(source_fingerprint(path))))


def shard_damage(path: str | os.PathLike) -> str | None:
    """What is wrong with the shard at ``path`` (an existing file): None when its content has
    the hash recorded beside it, else why not."""
    path = Path(path)
    try:
        stored = json.loads(_hash_path(path).read_text())
        if not isinstance(stored, list) or len(stored) != 7:
            raise ValueError("not a fingerprint")
    except (OSError, ValueError):
        return "it has no readable content hash beside it"
    current = source_fingerprint(path, stored)
    if current[5] != stored[5]:
        return "its content does not match the hash it was written with"
    if list(current[:5]) != list(stored[:5]):  # moved or touched, same content: vouch for it again
        with contextlib.suppress(OSError):
            atomic_write_text(_hash_path(path), json.dumps(list(current)))
    return None


def _usable(path: Path, then: str, expected: tuple[int, ShardSpec, tuple[int, int]] | None = None) -> bool:
    """Whether the shard at ``path`` exists and is sound: its content has its recorded hash and,
    with ``expected`` (the number of windows, the spec, the sensor's (height, width)), it opens
    as :func:`open_shard` opens it for those (a readable .npy header, the rows and dtype they
    need). A damaged one is removed, with a warning naming it and ``then`` (what happens
    instead): :func:`prepare_shards` builds it again from the source."""
    if not path.is_file():
        return False
    try:
        damage = shard_damage(path)
        if damage is None and expected is not None:
            num_windows, spec, shape = expected
            try:
                open_shard(path, num_windows, spec=spec, shape=shape)  # its header and shape read, the map let go
            except InputError as err:
                damage = err.message.split(" (delete it", 1)[0]
    except OSError as err:
        damage = f"it cannot be read: {err.strerror or err}"
    if damage is None:
        return True
    log.warning("%s: a damaged shard (%s): %s", path, damage, then)
    for stale in (path, _hash_path(path)):
        with contextlib.suppress(OSError):
            stale.unlink()
    return False


def open_shard(path: str | os.PathLike, num_windows: int | None = None, *, spec: ShardSpec | None = None,
               shape: tuple[int, int] | None = None) -> np.ndarray:
    """The shard at ``path``, memory-mapped read-only: (K, H, W) uint8 codes or (K, C, H, W)
    float32. ``num_windows``: the K it must have; ``spec`` and the sensor ``shape`` (height,
    width): the rows and dtype it must have (an InputError naming the file otherwise, and for a
    file that is no shard: not an .npy, cut short, or Python objects, which are never loaded)."""
    try:
        store = np.load(path, mmap_mode="r", allow_pickle=False)
    except FileNotFoundError:
        raise
    except (ValueError, OSError, EOFError) as err:
        reason = ("it holds Python objects (a pickle), which a shard never does and which are not loaded"
                  if "allow_pickle" in str(err) else one_line(err))  # not numpy's advice to load it unsafely
        raise InputError(f"not a readable shard: {reason} (delete it: it is prepared again)", path=path) from None
    if not isinstance(store, np.ndarray):
        raise InputError("not a shard: an .npz archive, not one .npy array (delete it: it is prepared again)",
                         path=path)
    expected = [num_windows if num_windows is not None else len(store)]
    if spec is not None and shape is not None:
        expected += spec.row_shape(shape)
    else:
        expected += store.shape[1:]
    if tuple(store.shape) != tuple(expected) or (spec is not None and store.dtype != spec.dtype):
        want = f"{tuple(expected)} {spec.dtype if spec is not None else store.dtype}"
        raise InputError(f"the shard holds {store.dtype} {tuple(store.shape)}, not the {want} of these windows "
                         "(delete it: it is prepared again)", path=path)
    return store


def shard_images(store: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """float32 (B, C, H, W) images of ``rows`` of an open shard: only those rows are read."""
    x = store[np.asarray(rows, dtype=np.int64)]
    if x.dtype == np.uint8:
        return codes_to_image(x)[:, None]
    return np.asarray(x, dtype=np.float32)


def _fill(events, windows: Windows, shape: tuple[int, int], spec: ShardSpec) -> np.ndarray:
    """The shard rows of ``windows`` (already cut to the fraction)."""
    if spec.stores_codes:
        return polarity_codes(events, windows, shape)
    return represent(spec.representation, events, windows, shape, **spec.representation_options)


@dataclass(frozen=True)
class _Job:
    """One shard to fill: where, and from what."""

    sequence: Sequence
    windows: Windows  # cut to the fraction
    spec: ShardSpec
    temporary: Path


#: the jobs of the preparation in progress, inherited by the forked workers (never pickled)
_JOBS: list[_Job] = []


def _fill_chunk(task: tuple[int, int, int]) -> int:
    """Fill rows ``lo:hi`` of job ``index``'s temporary file; returns the number of rows."""
    index, lo, hi = task
    job = _JOBS[index]
    out = np.load(job.temporary, mmap_mode="r+", allow_pickle=False)
    out[lo:hi] = _fill(job.sequence.events, job.windows.take(slice(lo, hi)), job.sequence.shape, job.spec)
    out.flush()
    del out
    return hi - lo


def _tasks(jobs: list[_Job]) -> list[tuple[int, int, int]]:
    tasks = []
    for index, job in enumerate(jobs):
        row_bytes = int(np.prod(job.spec.row_shape(job.sequence.shape))) * job.spec.dtype.itemsize
        step = max(1, CHUNK_BYTES // max(row_bytes, 1))
        tasks += [(index, lo, min(lo + step, len(job.windows))) for lo in range(0, len(job.windows), step)]
    return tasks


def prepare_shards(
    items: list[tuple[Sequence, Windows]],
    spec: ShardSpec,
    *,
    shards_dir: str | os.PathLike | None = None,
    jobs: int = 1,
    progress: bool = False,
) -> list[Path]:
    """The shard of each ``(sequence, windows)`` of ``items`` for ``spec``: the fresh one where
    it exists, else built (see the module doc) with ``jobs`` processes and written atomically.
    Returns their paths, in the order of ``items``. ``progress`` shows a bar of the windows."""
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1 ({jobs})")
    paths = [shard_path(seq, w, spec, shards_dir) for seq, w in items]
    todo = {}
    for (seq, w), path in zip(items, paths):
        expected = (len(select_fraction(w, spec.fraction)), spec, seq.shape)
        if path not in todo and not _usable(path, "building it again", expected):
            todo[path] = (seq, w)
    if not todo:
        return paths
    with contextlib.ExitStack() as stack:
        built = []
        for path, (seq, w) in todo.items():
            temporary = stack.enter_context(atomic_path(path))
            cut = select_fraction(w, spec.fraction)
            np.lib.format.open_memmap(temporary, mode="w+", dtype=spec.dtype,
                                      shape=(len(cut), *spec.row_shape(seq.shape))).flush()
            _reserve(temporary, path)
            built.append(_Job(seq, cut, spec, temporary))
        _run(built, jobs, progress)
    for path in todo:  # renamed into place: their hashes beside them
        _record_hash(path)
    return paths


def _reserve(path: Path, name: Path) -> None:
    """Allocate the whole of the temporary file ``path`` on disk now, so that a full disk is an
    OSError (naming the shard ``name``) here rather than a SIGBUS in a process writing through
    the memory map."""
    if hasattr(os, "posix_fallocate"):
        with open(path, "r+b") as f:
            size = os.fstat(f.fileno()).st_size
            if size:
                try:
                    os.posix_fallocate(f.fileno(), 0, size)
                except OSError as err:
                    if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL):  # a file system that cannot: go on
                        raise OSError(err.errno, err.strerror, str(name)) from None


def _run(jobs_list: list[_Job], jobs: int, progress: bool) -> None:
    """Fill every job's temporary file, chunk by chunk, with ``jobs`` forked processes."""
    tasks = _tasks(jobs_list)
    bar = progress_bar(sum(len(j.windows) for j in jobs_list), unit="window", desc="preparing shards",
                       enabled=progress, leave=True)
    _JOBS[:] = jobs_list
    try:
        if jobs > 1 and len(tasks) > 1 and "fork" in multiprocessing.get_all_start_methods():
            # an executor, not a Pool: a worker that dies (killed, out of memory) is an error, not a hang
            with ProcessPoolExecutor(min(jobs, len(tasks)), mp_context=multiprocessing.get_context("fork")) as pool:
                try:
                    for future in as_completed([pool.submit(_fill_chunk, task) for task in tasks]):
                        done = future.result()
                        if bar is not None:
                            bar.update(done)
                except BaseException:
                    pool.shutdown(cancel_futures=True)  # the temporaries go: stop filling them
                    raise
        else:
            for task in tasks:
                done = _fill_chunk(task)
                if bar is not None:
                    bar.update(done)
    finally:
        _JOBS.clear()
        if bar is not None:
            bar.close()
