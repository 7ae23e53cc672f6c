"""The event cameras' own files, decoded by faery (the ``formats`` extra, ``pip install
'eventpose[formats]'``; LGPL-3.0, imported only when such a file is read):

- **aedat4** (iniVation's DV software): the first events track; the sensor size is the track's;
- **Prophesee RAW** (``.raw``, EVT 2.0, 2.1 and 3.0, as Metavision records): the header's
  ``format``/``geometry`` give the version and the sensor size;
- **Prophesee DAT** (``.dat``, CD events; ``% Width``/``% Height`` in the header).

Times: these files count integer microseconds (RAW and DAT from their header's ``t0``; faery
gives them on that absolute clock), read as seconds ``t / 1e6``: the float64 nearest to each, as
HDF5's microseconds are read. Polarity (a bool, or DAT's 0/1 payload) becomes -1/+1.

Streamed: faery decodes a file packet by packet, each checked as it comes (pixels inside the
sensor, times that do not go back unless ``sort``); :func:`read_camera_events` fills growing
columns (memory: the result and one packet), :func:`iter_camera_events` hands on each packet.
(A one-pass C store of faery's packed records measured no faster than numpy's passes over a
packet that is still in the cache: the time is the output's fresh pages.)
As sequences they are cached as every source is (:mod:`eventpose.io.cache`). They hold no
ground truth: pass one with ``--groundtruth`` (:func:`eventpose.io.sources.pair_groundtruth`).

A truncated or damaged file is an InputError naming it and how many events were read before
the damage, never faery's own exception (a Rust panic included). faery reads a RAW or DAT file
cut inside a word as the whole words before the cut, so the structure is checked here first
(:func:`check_structure`): the data after the header must be a whole number of words (EVT 2.0:
4 bytes, EVT 3.0: 2 bytes, DAT: the header's event size), else "truncated after N events"; a
RAW header's ``t0`` (faery adds it to every time, and reads a bad one as 0) must be a whole
number of microseconds in [0, 2**53). These formats hold no event count: a cut on a word
boundary cannot be told from a shorter recording.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eventpose.errors import InputError, one_line, require_extra
from eventpose.io import cache, columns
from eventpose.io.columns import ReadOptions
from eventpose.types import EventArray, Sequence

#: suffix -> (faery's module, what the file is called in messages)
KINDS = {".aedat4": ("aedat", "aedat4 file"), ".raw": ("evt", "Prophesee RAW file"),
         ".dat": ("dat", "Prophesee DAT file")}
US_PER_SECOND = 1_000_000
_CACHE_VERSION = "camera-2"  # 2: truncated RAW/DAT files are refused
#: the largest header t0 (us) whose times float64 seconds still resolve to the microsecond
MAX_T0_US = 2**53
#: the most header bytes read looking for the end of a RAW or DAT header
_MAX_HEADER_BYTES = 1 << 20


def _header(f) -> tuple[list[str], int]:
    """The ``%`` lines at the start of a RAW or DAT file (without the ``%``) and their length."""
    lines, length = [], 0
    while length < _MAX_HEADER_BYTES:
        if f.peek(1)[:1] != b"%":
            break
        raw = f.readline()
        length += len(raw)
        lines.append(raw.decode("latin-1").rstrip("\r\n")[1:].strip())
        if lines[-1] == "end" or not raw.endswith(b"\n"):
            break
    return lines, length


def check_structure(path: str | os.PathLike) -> str | None:
    """What a RAW or DAT file's size and header say is wrong with it, read before decoding: a
    tail that is not a whole word (returned, as the reason it is truncated: the caller knows
    how many events came before); a RAW header's bad ``t0`` or a DAT header's bad event size
    raise InputError. None for a sound file (and for other formats)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".raw", ".dat"):
        return None
    with open(path, "rb", buffering=1 << 16) as f:
        lines, length = _header(f)
        size = os.fstat(f.fileno()).st_size
        fields = {}
        for line in lines:
            key, _, value = line.partition(" ")
            fields.setdefault(key.lower(), value.strip())
        if suffix == ".dat":
            kind_size = f.read(2)
            if len(kind_size) < 2:
                return None  # no events: faery's or the reader's "no events" says so
            word, data = kind_size[1], size - length - 2
            if word <= 0:
                raise InputError("the DAT header's event size is 0", path=path, value=word)
        else:
            t0 = fields.get("t0")
            if t0 is not None:
                try:
                    t0_us = int(t0)
                except ValueError:
                    t0_us = -1
                if not 0 <= t0_us < MAX_T0_US:
                    raise InputError("the RAW header's t0 must be whole microseconds in [0, 2**53)", path=path,
                                     value=t0)
            evt = fields.get("evt", "")
            fmt = fields.get("format", "").split(";")[0].strip().upper()
            if evt.startswith("3") or fmt == "EVT3":
                word = 2
            elif evt.startswith("2") or fmt.startswith("EVT2"):
                word = 4  # EVT 2.1's 8-byte events are two such words
            else:
                return None  # a version faery names in its own error
            data = size - length
    if data % word:
        extra = data % word
        return f"{extra} byte{'s' if extra > 1 else ''} after the last whole {word}-byte word"
    return None



def is_camera_file(path: str | os.PathLike | object) -> bool:
    """True for a path ending in .aedat4, .raw or .dat that is not a folder (whether or not it
    exists: reading it says what is wrong); streams never are."""
    if hasattr(path, "readinto") or hasattr(path, "read"):
        return False
    p = Path(path)
    return p.suffix.lower() in KINDS and not p.is_dir()


def _import_faery(path):
    return require_extra("faery", "formats", f"reading {KINDS[Path(path).suffix.lower()][1]}s", path=path)


class _Decoding:
    """A file's packets as faery decodes them: ``(records, name of the polarity field, sensor
    size)`` per packet, the records faery's packed ``t`` (µs), ``x``, ``y``, polarity; every
    failure of faery an InputError naming the file and the events read so far."""

    def __init__(self, path: Path, asked: tuple[int, int] | None, *, warn: bool) -> None:
        self.path, self.asked, self.warn = path, asked, warn
        self.module, self.label = KINDS[path.suffix.lower()]
        self.num_events = 0
        self.last_us: int | None = None
        if path.is_dir():
            raise InputError("is a folder, not a file", path=path)
        if not path.exists():
            raise InputError("no such file", path=path)

    def _damaged(self, err: BaseException) -> InputError:
        where = (f"after {self.num_events} events (the last at {self.last_us} us)" if self.num_events
                 else "before its first event")
        return InputError(f"a damaged or truncated {self.label}: faery stops {where}", path=self.path,
                          value=one_line(err) or type(err).__name__)

    def _truncated(self, reason: str) -> InputError:
        return InputError(f"a truncated {self.label}: truncated after {self.num_events} events", path=self.path,
                          value=reason)

    def packets(self) -> Iterator[tuple[np.ndarray, str, tuple[int, int]]]:
        faery = _import_faery(self.path)
        try:
            truncated = check_structure(self.path)
        except OSError as err:
            raise InputError(f"cannot read the {self.label}: {err.strerror or err}", path=self.path) from None
        try:
            decoder, events_of, declared = self._open(faery)
        except InputError:
            raise
        except (KeyboardInterrupt, SystemExit, GeneratorExit, MemoryError):
            raise
        except BaseException as err:  # faery's errors and Rust panics (a BaseException): the file's damage
            raise self._damaged(err) from None
        size = columns.choose_sensor_size(declared, self.asked, name=self.path, whose="the file's", warn=self.warn)
        with decoder:
            it = iter(decoder)
            while True:
                try:
                    item = next(it)
                except StopIteration:
                    break
                except (KeyboardInterrupt, SystemExit, GeneratorExit, MemoryError):
                    raise
                except BaseException as err:
                    raise (self._truncated(truncated) if truncated else self._damaged(err)) from None
                packet = events_of(item)
                if packet is None or len(packet) == 0:
                    continue
                yield packet, "payload" if "payload" in packet.dtype.names else "p", size
                self.num_events += len(packet)
                self.last_us = int(packet["t"][-1])
        if truncated:
            raise self._truncated(truncated)

    def _open(self, faery):
        """(decoder, packet -> events array or None, declared sensor size or None)."""
        if self.module == "aedat":
            decoder = faery.aedat.Decoder(self.path)
            tracks = [t for t in decoder.tracks() if t.data_type == "events"]
            if not tracks:
                raise InputError("no events track in the aedat4 file", path=self.path,
                                 value=", ".join(f"{t.id}: {t.data_type}" for t in decoder.tracks()) or "no tracks")
            track = tracks[0]
            dims = tuple(track.dimensions) if track.dimensions else None
            return decoder, (lambda item: item[1] if item[0].id == track.id else None), self._checked(dims)
        if self.module == "evt":
            decoder = faery.evt.Decoder(self.path, self.asked, None)
            return decoder, (lambda item: item.get("events")), self._checked(tuple(decoder.dimensions))
        decoder = faery.dat.Decoder(self.path, self.asked, None)
        if decoder.event_type != "cd":
            raise InputError(f"a DAT file of {decoder.event_type} events, not CD (change detection) events",
                             path=self.path)
        dims = tuple(decoder.dimensions) if decoder.dimensions else None
        return decoder, (lambda item: item), self._checked(dims)

    def _checked(self, dims):
        return None if dims is None else columns.check_sensor_size(dims, path=self.path)


def _store(packet: np.ndarray, polarity_field: str, size, outputs, path: Path, first_index: int, prev_us: float,
           sort: bool) -> tuple[int, float]:
    """One packet of records into ``outputs`` (t, x, y, p; each the packet's length), checked
    (the fail names the event's index in the file and its time), t in seconds. Returns the
    times that go back (``sort``) and the time the next packet must not go back from."""
    t_us, x, y, polarity = packet["t"], packet["x"], packet["y"], packet[polarity_field]

    def fail(j, field, message):
        value = {"t": f"{int(t_us[j])} us", "x": int(x[j]), "y": int(y[j]), "p": int(polarity[j])}[field]
        raise InputError(f"event {first_index + j} (at {int(t_us[j])} us): {message}", path=path, value=value)

    columns.check_pixels(x, "x", size, fail)
    columns.check_pixels(y, "y", size, fail)
    if polarity.dtype.kind != "b":
        columns.check_polarity(polarity.astype(np.int16), fail)
    ticks = t_us.astype(np.int64)
    backwards = columns.check_time_order(ticks, prev_us, sort=sort, fail=fail,
                                         stamp=lambda v: f"{int(v) / US_PER_SECOND!r}")
    t_out, x_out, y_out, p_out = outputs
    np.divide(ticks, US_PER_SECOND, out=t_out)
    x_out[:] = x
    y_out[:] = y
    columns.signed_polarity(polarity, p_out)
    return backwards, columns.last_time(ticks, prev_us, sort=sort)


def read_camera_events(path: str | os.PathLike, options: ReadOptions = ReadOptions(), *,
                       warn_sensor_size: bool = True) -> tuple[EventArray, tuple[int, int]]:
    """Read an aedat4, RAW or DAT file into an :class:`EventArray` and the sensor size
    ``(width, height)`` (the file's; else ``options.sensor_size``; else 240 x 180), with
    ``options``' ``sort``. Raises InputError for a pixel outside the sensor, a time going back
    (unless sorting), a damaged file, no events, or faery missing."""
    path = Path(path)
    decoding = _Decoding(path, options.checked_sensor_size(), warn=warn_sensor_size)
    capacity = max(os.path.getsize(path) // 2, 1) if path.is_file() else 1 << 20  # EVT3: about 2 bytes an event
    out = columns.EventColumns(capacity, populate=False)
    prev_us, num_backwards, size = -np.inf, 0, None
    for packet, polarity_field, size in decoding.packets():
        n = len(packet)
        out.reserve(n)
        outputs = [a[out.n:out.n + n] for a in (out.t, out.x, out.y, out.p)]
        backwards, prev_us = _store(packet, polarity_field, size, outputs, path, out.n, prev_us, options.sort)
        num_backwards += backwards
        out.n += n
    if out.n == 0:
        raise InputError("no events", path=path)
    events = out.trim()
    if options.sort and num_backwards:
        events = columns.sort_events_by_time(events, str(path), num_backwards)
    return events, size


def iter_camera_events(path: str | os.PathLike, *, sensor_size: tuple[int, int] | None = None,
                       progress: bool = False) -> Iterator[tuple[EventArray, tuple[int, int]]]:
    """``(events, (width, height))`` per packet of an aedat4, RAW or DAT file as faery decodes
    it: the checks and errors of :func:`read_camera_events` (times going back are an error; the
    file's sensor size wins silently). ``progress`` is accepted for symmetry (no bar)."""
    path = Path(path)
    asked = None if sensor_size is None else columns.check_sensor_size(sensor_size)
    decoding = _Decoding(path, asked, warn=False)
    prev_us, num_events = -np.inf, 0
    for packet, polarity_field, size in decoding.packets():
        arrays = columns.empty_columns(len(packet))
        _, prev_us = _store(packet, polarity_field, size, arrays, path, num_events, prev_us, False)
        num_events += len(packet)
        yield EventArray(*arrays), size
    if num_events == 0:
        raise InputError("no events", path=path)


@dataclass(frozen=True)
class _CameraCacheOptions(cache.CacheOptions):
    """The cache key of a camera file's events: :class:`~eventpose.io.cache.CacheOptions`' plus
    the file's name (files share their folder's cache folder)."""

    file_name: str = ""

    @property
    def key(self) -> str:
        return f"{cache.key_part(self.file_name)}-{super().key}-{_CACHE_VERSION}"


def read_camera_sequence(path: str | os.PathLike, options: ReadOptions = ReadOptions()) -> Sequence:
    """A camera file as a :class:`Sequence` named by its stem: its events (cached, as every
    source's), no poses (InputError when ``require_groundtruth``: pair one with
    ``--groundtruth``), no calibration."""
    path = Path(path)
    if options.require_groundtruth:
        raise InputError(f"no ground truth: the {KINDS[path.suffix.lower()][1]} holds events only "
                         f"({columns.GROUNDTRUTH_HINT})", path=path)
    key = _CameraCacheOptions(sort=bool(options.sort), sensor_size=options.checked_sensor_size(), file_name=path.name)
    entry = cache.read_through(path, key, lambda: cache.CacheEntry(*read_camera_events(path, options)),
                               use_cache=options.use_cache, cache_dir=options.cache_dir)
    width, height = entry.sensor_size
    return Sequence(path.stem, entry.events, None, None, width, height, path)
