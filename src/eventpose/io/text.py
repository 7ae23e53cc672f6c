"""Fast chunked parsing of whitespace-separated numeric text (``t x y p`` lines) and its writing.

Reading has paths that agree on one grammar:

- a line ends with LF or CRLF; blanks (spaces, tabs) around and between fields are ignored;
- an empty line, or one whose first non-blank character is ``#``, is skipped;
- every other line holds exactly the expected number of fields, each a number (``+1`` is fine;
  ``1_0`` and ``0x10`` are not).

For events (columns float64, uint16, uint16, int8) a block first goes to a dedicated C parser
(:mod:`eventpose.io._fastparse`, built at install time; see its source for its grammar, a subset
of the one above with the same values). It runs without the GIL, on a block split at line
boundaries into one part per core (:data:`MAX_PARSE_THREADS`). A block it refuses for any reason
(a bad line, a form it does not know, such as ``1_0``, a pixel over 65535) is read by the paths
below, as is every block when the extension is not importable (:data:`FAST_PARSER_AVAILABLE`):
they name the bad line, so errors are exactly the same with or without it.

The pyarrow path hands a block of complete lines to pyarrow's multithreaded CSV reader with
explicit column types. A block it rejects (a comment, a blank line, trailing blanks, tabs, ``+1``)
is normalised with bytes operations and tried once more; only if that fails too does the exact
path go through the block line by line in Python, which either names the first bad line (1-based,
with its value) or returns the values itself. Clean data never pays for the quirks of dirty data.

Memory: one block buffer (``block_size`` bytes, plus at most one line carried over) and the parsed
columns of that block; nothing grows with the file.

Writing builds the text of a chunk of events with pyarrow compute kernels (integer to string,
pad, join) and writes the joined buffer directly: several times faster than ``np.savetxt``.
"""

from __future__ import annotations

import logging
import os
import select
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv

from eventpose.atomic import atomic_write_pieces as write_atomic  # noqa: F401  (the one atomic writer, by its old name)
from eventpose.errors import InputError
from eventpose.io import zips

log = logging.getLogger(__name__)

try:
    import eventpose.io._fastparse as _fastparse
except ImportError as exc:  # not compiled (no compiler at install time): the pyarrow path reads
    _fastparse = None
    log.debug("the C parser eventpose.io._fastparse is not available (%s); reading events with pyarrow", exc)

#: whether the C parser of event lines is importable (else every block takes the pyarrow path)
FAST_PARSER_AVAILABLE = _fastparse is not None

#: bytes handed to pyarrow at a time; bounds the reader's memory besides the output arrays
DEFAULT_BLOCK_SIZE = 16 << 20
#: pyarrow's internal block size: the unit of its multithreaded parsing within one block
ARROW_BLOCK_SIZE = 1 << 20
#: a single line longer than this is an error, not a reason to grow the buffer without bound
MAX_LINE_BYTES = 1 << 20
#: longest value quoted in an error message
MAX_VALUE_CHARS = 80
#: the C parser reads a block on at most this many threads (one per usable core) ...
MAX_PARSE_THREADS = 8
#: ... that take parts of it in turn, this many parts per thread (a thread that the OS puts
#: aside on a busy machine then holds up only a small part) ...
PARTS_PER_THREAD = 4
#: ... of at least this many bytes (smaller blocks are parsed in one piece)
MIN_PART_BYTES = 1 << 20


@dataclass(frozen=True)
class Block:
    """Complete lines of a source: ``data`` (bytes-like), the 1-based line number of its first
    line, and the byte offset of ``data[0]`` in the source. ``data`` may be a view into a buffer
    that the next block overwrites: use it before asking for the next one."""

    data: memoryview
    first_line: int
    offset: int


@dataclass
class ParsedBlock:
    """A block's values, one column per expected field, and how its rows map to lines.

    ``chunks[j]`` holds column j as a list of numpy arrays (pyarrow's chunks, zero-copy, or the C
    parser's parts) that :meth:`copy_into` writes straight into the caller's output, with no
    concatenated copy. Values are as written (a polarity 0 stays 0). On the fast paths (C and
    pyarrow) they have the requested dtypes; on the exact path (``row_lines`` set, the
    line of each row) integers are int64 and floats float64, so a range check sees the value as
    written. ``num_lines`` counts the lines the block spans (to number the next block's lines).
    """

    chunks: list[list[np.ndarray]]
    num_rows: int
    num_lines: int
    block: Block
    row_lines: np.ndarray | None = None
    cleaned: bool = False  # the block was not clean (comments, blank lines, trailing blanks, ...)

    @property
    def columns(self) -> list[np.ndarray]:
        """Each column as one array (a copy when pyarrow split it)."""
        return [c[0] if len(c) == 1 else np.concatenate(c) for c in self.chunks]

    def copy_into(self, outputs: list[np.ndarray], start: int) -> None:
        """Write column j to ``outputs[j][start:start + num_rows]`` (cast to its dtype)."""
        for out, chunks in zip(outputs, self.chunks):
            pos = start
            for chunk in chunks:
                out[pos: pos + len(chunk)] = chunk
                pos += len(chunk)

    def line_of_row(self, row: int) -> tuple[int, list[str]]:
        """The 1-based line number of data row ``row`` and that line's fields as text."""
        if self.row_lines is not None:
            line = int(self.row_lines[row])
            return line, split_fields(_line_text(self.block, line))
        return locate_row(self.block, row)


# ---------------------------------------------------------------------------------- blocks
def iter_blocks(
    stream: BinaryIO,
    *,
    path: str | os.PathLike,
    block_size: int = DEFAULT_BLOCK_SIZE,
    on_bytes: Callable[[int], None] | None = None,
    eager: bool = False,
) -> Iterator[memoryview]:
    """Yield views of complete lines (ending at a newline, or at the end of the stream) read from
    ``stream`` into one reused buffer of ``block_size`` bytes. ``on_bytes(n)`` is called with the
    number of bytes read, for progress bars. Raises InputError for a line over MAX_LINE_BYTES and
    for a stream that begins as a zip (its bytes are no text, and a zip cannot be unzipped as it
    arrives).

    By default a block is yielded when the buffer is full (or the stream ends). With ``eager``, it
    is yielded as soon as a read brings a complete line and nothing more is waiting: for a live
    stream (a pipe, stdin opened unbuffered), where a read returns what has arrived and waiting
    for a full buffer would hold lines back; a consumer that has fallen behind gets larger
    blocks."""
    buf = bytearray(block_size)
    filled = 0
    eof = False
    has_line = False  # the buffer holds a complete line (tracked for eager only)
    first = True  # nothing yielded yet
    while True:
        while not eof and filled < len(buf):
            n = stream.readinto(memoryview(buf)[filled:])
            if not n:
                eof = True
                break
            filled += n
            if on_bytes is not None:
                on_bytes(n)
            if eager:
                has_line = has_line or buf.find(b"\n", filled - n, filled) >= 0
                if has_line and not _more_waiting(stream):
                    break
        if filled == 0:
            return
        if first:
            if zips.looks_like_zip(buf[:min(filled, 4)]):
                raise InputError("is a zip, not text: a zip cannot be read as a stream (give the .zip file)",
                                 path=path, line=1, value=bytes(buf[:4]).decode("latin-1"))
            first = False
        end = buf.rfind(b"\n", 0, filled) + 1
        if end == 0:
            if not eof:
                if filled >= MAX_LINE_BYTES:
                    raise InputError(f"a line is longer than {MAX_LINE_BYTES} bytes: not a text file?", path=path)
                bigger = bytearray(2 * len(buf))  # a fresh buffer: the old one may still be viewed
                bigger[:filled] = buf[:filled]
                buf = bigger
                continue
            end = filled  # the last line, with no newline after it
        yield memoryview(buf)[:end]
        rest = bytes(buf[end:filled])
        buf[: len(rest)] = rest
        filled = len(rest)
        has_line = False  # what is left has no newline


def _more_waiting(stream) -> bool:
    """Whether a read from ``stream`` would return data at once (False when it cannot tell)."""
    try:
        readable, _, _ = select.select([stream.fileno()], [], [], 0)
    except (AttributeError, OSError, ValueError):  # no file descriptor (BytesIO), or one select refuses
        return False
    return bool(readable)


# ----------------------------------------------------------------------------- fast path
_PARSE_STRICT = pcsv.ParseOptions(delimiter=" ", quote_char=False, double_quote=False,
                                  escape_char=False, newlines_in_values=False, ignore_empty_lines=False)
_PARSE_LENIENT = pcsv.ParseOptions(delimiter=" ", quote_char=False, double_quote=False,
                                   escape_char=False, newlines_in_values=False, ignore_empty_lines=True)


@dataclass(frozen=True)
class ColumnSpec:
    """The fields of one line: names and pyarrow types (floats or integers)."""

    names: tuple[str, ...]
    types: tuple[pa.DataType, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "_read", pcsv.ReadOptions(column_names=list(self.names),
                                                           block_size=ARROW_BLOCK_SIZE, use_threads=True))
        object.__setattr__(self, "_convert", pcsv.ConvertOptions(
            column_types=dict(zip(self.names, self.types)), null_values=[], true_values=[], false_values=[],
            strings_can_be_null=False, quoted_strings_can_be_null=False))

    @property
    def is_float(self) -> tuple[bool, ...]:
        return tuple(pa.types.is_floating(t) for t in self.types)

    def arrow_read(self, data: bytes | memoryview, *, lenient: bool) -> pa.Table:
        return pcsv.read_csv(_arrow_owned(data), read_options=self._read,
                             parse_options=_PARSE_LENIENT if lenient else _PARSE_STRICT,
                             convert_options=self._convert)


def _arrow_owned(data) -> pa.Buffer:
    """``data`` copied into memory that Arrow owns (a memcpy, small beside parsing it).

    pyarrow's threaded CSV reader may drop its last reference to its input on one of its own
    threads after ``read_csv`` has returned (a bad line returns early, parse tasks still in
    flight). Freeing a buffer that wraps a Python object (``pa.py_buffer``) needs the GIL there;
    when the interpreter is exiting by then (an error, exit status 2), that thread is killed and
    the process aborts ("terminate called without an active exception"). Arrow's own memory is
    freed without the GIL."""
    view = memoryview(data).cast("B")
    buffer = pa.allocate_buffer(len(view))
    np.frombuffer(buffer, dtype=np.uint8)[:] = np.frombuffer(view, dtype=np.uint8)
    return buffer


def clean_block(data: bytes) -> bytes:
    """``data`` normalised so that pyarrow can read it: CRLF to LF, tabs to spaces, runs of blanks
    to one space, no blanks at either end of a line, no ``+`` sign, comment lines emptied (pyarrow
    then skips empty lines). Line count and the order of data lines are unchanged."""
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n")
    if b"\t" in data:
        data = data.replace(b"\t", b" ")
    while b"  " in data:
        data = data.replace(b"  ", b" ")
    data = data.replace(b" \n", b"\n").replace(b"\n ", b"\n")
    if data.startswith(b" "):
        data = data[1:]
    if data.endswith(b" "):
        data = data[:-1]
    if b"+" in data:
        data = data.replace(b" +", b" ").replace(b"\n+", b"\n")
        if data.startswith(b"+"):
            data = data[1:]
    if b"#" in data:
        data = _empty_comment_lines(data)
    return data


def _empty_comment_lines(data: bytes) -> bytes:
    """``data`` with the text of every line that starts with ``#`` removed (its newline kept)."""
    pieces = []
    pos = 0
    found = 0 if data.startswith(b"#") else data.find(b"\n#") + 1  # 0 also means none found
    if not data.startswith(b"#") and found == 0:
        return data
    while True:
        pieces.append(data[pos:found])
        end = data.find(b"\n", found)
        if end == -1:
            pos = len(data)
            break
        pos = end
        nxt = data.find(b"\n#", pos)
        if nxt == -1:
            break
        found = nxt + 1
    pieces.append(data[pos:])
    return b"".join(pieces)


def parse_block(block: Block, spec: ColumnSpec, *, path: str | os.PathLike, try_strict: bool = True,
                scratch: "ParseScratch | None" = None) -> ParsedBlock:
    """Parse one block into numpy columns, trying the fast paths first (see the module doc).
    ``try_strict=False`` skips the first try (for a file whose last block needed cleaning).
    ``scratch`` lends the C parser reusable buffers (see :class:`ParseScratch`).

    Raises InputError naming the line and the value for a line with the wrong number of fields or
    a field that is not a number.
    """
    if _fastparse is not None and spec.types == _EVENT_TYPES:
        parsed = parse_block_c(block, path=path, scratch=scratch)
        if parsed is not None:
            return parsed
    if try_strict:
        try:
            table = spec.arrow_read(block.data, lenient=False)
        except pa.ArrowInvalid:
            pass
        else:  # clean: row i is line first_line + i
            return ParsedBlock(_table_chunks(table), table.num_rows, table.num_rows, block)
    raw = bytes(block.data)
    try:
        table = spec.arrow_read(clean_block(raw), lenient=True)
    except pa.ArrowInvalid:
        columns, row_lines = parse_block_exact(block, spec, path=path)
        return ParsedBlock([[c] for c in columns], len(row_lines), raw.count(b"\n"), block, row_lines, True)
    return ParsedBlock(_table_chunks(table), table.num_rows, raw.count(b"\n"), block, cleaned=True)


# -------------------------------------------------------------------------------- C path
_EVENT_TYPES = (pa.float64(), pa.uint16(), pa.uint16(), pa.int8())
#: why the C parser refused a line, by its code (for the debug log; the message comes from the
#: other paths)
_C_REASONS = {1: "t", 2: "x", 3: "y", 4: "p", 5: "the number of fields", 6: "the output capacity"}


class ParseScratch:
    """Output buffers for :func:`parse_block_c`'s parts, kept from one block to the next.

    Fresh memory is expensive to touch the first time (a page fault per 4 KiB page: on a
    virtual machine that costs more than parsing the numbers), so a reader of many blocks lends
    the parser one scratch and the parts reuse their buffers. The ParsedBlock returned is then a
    view into the scratch: valid until the next block is parsed with it.
    """

    def __init__(self) -> None:
        self._parts: list[list[np.ndarray]] = []

    def columns(self, index: int, capacity: int) -> list[np.ndarray]:
        """Buffers t, x, y, p of part ``index`` with room for ``capacity`` rows."""
        while len(self._parts) <= index:
            self._parts.append([])
        cols = self._parts[index]
        if not cols or len(cols[0]) < capacity:
            cols = [np.empty(capacity, dtype) for dtype in (np.float64, np.uint16, np.uint16, np.int8)]
            self._parts[index] = cols
        return cols


def parse_block_c(block: Block, *, path: str | os.PathLike = "<events>",
                  scratch: ParseScratch | None = None) -> ParsedBlock | None:
    """Parse a block of event lines ``t x y p`` with the C parser, in parts on several threads:
    columns t float64 (s), x and y uint16, p int8 as written (0, 1 or -1). Returns None (and logs
    why at debug level) when the parser refuses a line, for the caller to read the block the
    other way; raises RuntimeError when the extension is not available. With ``scratch`` the
    columns are views into it (see :class:`ParseScratch`); without, they are fresh arrays."""
    if _fastparse is None:
        raise RuntimeError("the C parser eventpose.io._fastparse is not available")
    num_threads = _num_threads()
    num_parts = min(num_threads * PARTS_PER_THREAD, len(block.data) // MIN_PART_BYTES)
    parts = split_at_lines(block.data, max(1, num_parts))
    scratch = scratch if scratch is not None else ParseScratch()
    outputs = [scratch.columns(i, len(part) // 8 + 1) for i, part in enumerate(parts)]
    if num_threads == 1 or len(parts) == 1:
        results = [_parse_part_c(part, out) for part, out in zip(parts, outputs)]
    else:
        with ThreadPoolExecutor(min(num_threads, len(parts)), thread_name_prefix="eventpose-parse") as pool:
            results = list(pool.map(_parse_part_c, parts, outputs))
    num_rows = num_lines = 0
    for _, part_rows, part_lines, code, bad_line in results:
        if code:
            log.debug("%s:%d: the C parser refused %s; reading the block with pyarrow", path,
                      block.first_line + num_lines + bad_line, _C_REASONS.get(code, f"code {code}"))
            return None
        num_rows += part_rows
        num_lines += part_lines
    chunks = [[columns[j] for columns, *_ in results] for j in range(4)]
    return ParsedBlock(chunks, num_rows, num_lines, block)


def _parse_part_c(data: memoryview, columns: list[np.ndarray]) -> tuple[list[np.ndarray], int, int, int, int]:
    """(columns trimmed to the rows parsed, num_rows, num_lines, code, bad_line) of one part,
    parsed into ``columns`` (room for len(data) // 8 + 1 rows: a data line has at least 7
    characters and a newline); see :mod:`eventpose.io._fastparse`."""
    num_rows, num_lines, code, bad_line = _fastparse.parse_events(data, *columns)
    return [c[:num_rows] for c in columns], num_rows, num_lines, code, bad_line


def _num_threads() -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(MAX_PARSE_THREADS, cores))


def split_at_lines(data: memoryview, num_parts: int) -> list[memoryview]:
    """``data`` cut into at most ``num_parts`` views of about equal size, each ending just after a
    newline (the last one where ``data`` ends); their concatenation is ``data``."""
    data = memoryview(data)
    parts = []
    start = 0
    for k in range(1, num_parts):
        cut = _next_line_start(data, max(start, len(data) * k // num_parts))
        if cut >= len(data):
            break
        if cut > start:
            parts.append(data[start:cut])
            start = cut
    parts.append(data[start:])
    return parts


def _next_line_start(data: memoryview, pos: int) -> int:
    """The index just past the first newline at or after ``pos`` (``len(data)`` if none)."""
    window = 4096
    while pos < len(data):
        found = bytes(data[pos: pos + window]).find(b"\n")
        if found >= 0:
            return pos + found + 1
        pos += window
        window *= 2
    return len(data)


def _table_chunks(table: pa.Table) -> list[list[np.ndarray]]:
    """Zero-copy numpy views of a table's chunks (numeric columns without nulls)."""
    out = []
    for column in table.columns:
        dtype = np.dtype(column.type.to_pandas_dtype())
        views = []
        for chunk in column.chunks:
            if chunk.null_count:  # cannot happen with null_values=[]; be safe
                raise pa.ArrowInvalid("unexpected null")
            views.append(np.frombuffer(chunk.buffers()[1], dtype=dtype, count=len(chunk),
                                       offset=chunk.offset * dtype.itemsize))
        out.append(views or [np.zeros(0, dtype)])
    return out


# ---------------------------------------------------------------------------- exact path
def split_fields(line: bytes) -> list[str]:
    return [f.decode("utf-8", "replace") for f in line.split()]


def _is_data_line(stripped: bytes) -> bool:
    return bool(stripped) and not stripped.startswith(b"#")


def quote_value(text: bytes | str) -> str:
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return text if len(text) <= MAX_VALUE_CHARS else text[: MAX_VALUE_CHARS - 3] + "..."


#: the integers an int64 column holds
_INT64_RANGE = range(int(np.iinfo(np.int64).min), int(np.iinfo(np.int64).max) + 1)


def parse_block_exact(block: Block, spec: ColumnSpec, *, path: str | os.PathLike) -> tuple[list[np.ndarray], np.ndarray]:
    """Line-by-line parse of a block: (columns as float64 / int64, the line of each row).
    Raises InputError at the first bad line (an integer past int64 included: it is no pixel nor
    polarity, and numpy could not hold it)."""
    is_float = spec.is_float
    num_fields = len(spec.names)
    values: list[list] = [[] for _ in spec.names]
    row_lines: list[int] = []
    for k, raw in enumerate(bytes(block.data).split(b"\n")):
        line = raw.strip()
        if not _is_data_line(line):
            continue
        line_no = block.first_line + k
        fields = line.split()
        if len(fields) != num_fields:
            raise InputError(f"expected {num_fields} fields '{' '.join(spec.names)}', got {len(fields)}",
                             path=path, line=line_no, value=quote_value(line))
        for j, field in enumerate(fields):
            try:
                if b"_" in field:
                    raise ValueError(field)
                value = float(field) if is_float[j] else int(field)
            except ValueError:
                kind = "a number" if is_float[j] else "an integer"
                raise InputError(f"{spec.names[j]} is not {kind}", path=path, line=line_no,
                                 value=quote_value(field)) from None
            if not is_float[j] and value not in _INT64_RANGE:
                raise InputError(f"{spec.names[j]} is an integer out of range", path=path, line=line_no,
                                 value=quote_value(field))
            values[j].append(value)
        row_lines.append(line_no)
    columns = [np.array(v, dtype=np.float64 if f else np.int64) for v, f in zip(values, is_float)]
    return columns, np.array(row_lines, dtype=np.int64)


def locate_row(block: Block, row: int) -> tuple[int, list[str]]:
    """The 1-based line number and fields of the ``row``-th data line (0-based) of a block."""
    seen = -1
    for k, raw in enumerate(bytes(block.data).split(b"\n")):
        line = raw.strip()
        if _is_data_line(line):
            seen += 1
            if seen == row:
                return block.first_line + k, split_fields(line)
    raise IndexError(f"block has no data row {row}")


def _line_text(block: Block, line: int) -> bytes:
    return bytes(block.data).split(b"\n")[line - block.first_line].strip()


def first_data_line(data: memoryview, *, max_lines: int = 10_000) -> tuple[int, list[str], int] | None:
    """(0-based index, fields, byte offset just past it) of the first line that is neither empty
    nor a comment, looking at most ``max_lines`` lines; None if there is none."""
    pos = 0
    raw = bytes(data[: min(len(data), 1 << 20)])
    for k in range(max_lines):
        end = raw.find(b"\n", pos)
        stop = len(raw) if end == -1 else end + 1
        line = raw[pos:stop].strip()
        if _is_data_line(line):
            return k, split_fields(line), stop
        if end == -1:
            return None
        pos = stop
    return None


# --------------------------------------------------------------------------------- writing
#: the largest |time| :func:`format_event_lines` writes: its nanoseconds must fit int64
MAX_WRITTEN_TIME_S = float(np.iinfo(np.int64).max // 1_000_000_000)

def format_event_lines(t: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray) -> memoryview:
    """The text ``t x y p\n`` per event: t with 9 decimals (nanoseconds, rounded:
    :func:`time_nanoseconds`), x and y as integers, p as 0/1 (``p > 0`` is 1). Vectorised with
    pyarrow; returns a view of the bytes."""
    stamp = format_nanoseconds(time_nanoseconds(t))
    xs = pc.cast(pa.array(np.asarray(x)), pa.string())
    ys = pc.cast(pa.array(np.asarray(y)), pa.string())
    ps = pa.array(["0\n", "1\n"]).take(pa.array((np.asarray(p) > 0).astype(np.int8)))
    lines = pc.binary_join_element_wise(stamp, xs, ys, ps, " ")
    return _string_array_bytes(lines)


def time_nanoseconds(t: np.ndarray) -> np.ndarray:
    """The whole nanoseconds (int64) nearest to each time ``t`` in seconds, as 9 decimals write
    it: the whole seconds and the fraction apart (``t * 1e9`` would be rounded to float64's
    256 ns at 1.5e9 s, an absolute stamp). InputError for a time that is not finite or past
    +-MAX_WRITTEN_TIME_S."""
    t = np.asarray(t, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise InputError("event times must be finite to be written")
    if len(t) and not np.abs(t).max() < MAX_WRITTEN_TIME_S:  # before the cast: numpy would wrap, and warn
        raise InputError(f"event times must be within +-{MAX_WRITTEN_TIME_S:.3g} s to be written with 9 decimals "
                         f"(whole nanoseconds in int64), got {float(t[np.argmax(np.abs(t))])!r}")
    seconds = np.floor(t)
    return seconds.astype(np.int64) * 1_000_000_000 + np.rint((t - seconds) * 1e9).astype(np.int64)  # t - floor: exact


def format_nanoseconds(tn: np.ndarray) -> pa.Array:
    """Whole nanoseconds ``tn`` (int64) as seconds with 9 decimals (``-0.250000000``), a
    pyarrow string array."""
    negative = tn < 0
    tn = np.abs(tn)
    seconds = pc.cast(pa.array(tn // 1_000_000_000), pa.string())
    if negative.any():
        seconds = pc.if_else(pa.array(negative), pc.binary_join_element_wise("-", seconds, ""), seconds)
    nanos = pc.ascii_lpad(pc.cast(pa.array(tn % 1_000_000_000), pa.string()), 9, "0")
    return pc.binary_join_element_wise(seconds, nanos, ".")


def format_float_lines(columns: list[np.ndarray], *, first_decimals: int | None = 9) -> bytes:
    """Lines of floats: the first column with ``first_decimals`` decimals (None: shortest
    round-trip form like the others), the rest in the shortest form that reads back exactly."""
    rows = np.column_stack([np.asarray(c, dtype=np.float64) for c in columns]) if columns else np.zeros((0, 0))
    out = []
    for row in rows.tolist():
        head = f"{row[0]:.{first_decimals}f}" if first_decimals is not None else repr(row[0])
        out.append(" ".join([head, *map(repr, row[1:])]))
    return ("\n".join(out) + "\n").encode() if out else b""


def _string_array_bytes(strings: pa.Array) -> memoryview:
    if isinstance(strings, pa.ChunkedArray):
        strings = strings.combine_chunks()
    if len(strings) == 0:
        return memoryview(b"")
    _, offsets, data = strings.buffers()
    width = np.int64 if pa.types.is_large_string(strings.type) else np.int32
    offs = np.frombuffer(offsets, dtype=width)
    return memoryview(data)[offs[strings.offset]: offs[strings.offset + len(strings)]]
