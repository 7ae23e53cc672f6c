"""The C parser of event lines: bit-identical to float() and to the pyarrow path, refuses what it
does not know (so errors stay those of the other paths), and the pyarrow path takes over without it."""

import importlib.util
import io
import logging
import sys

import numpy as np
import pyarrow as pa
import pytest

from eventpose.errors import InputError
from eventpose.io import read_events, text

needs_c = pytest.mark.skipif(not text.FAST_PARSER_AVAILABLE, reason="the C extension was not built")
SPEC = text.ColumnSpec(("t", "x", "y", "p"), (pa.float64(), pa.uint16(), pa.uint16(), pa.int8()))


def c_parse(data: bytes, first_line: int = 1):
    return text.parse_block_c(text.Block(memoryview(data), first_line, 0))


def arrow_parse(data: bytes, monkeypatch, first_line: int = 1):
    with monkeypatch.context() as m:
        m.setattr(text, "_fastparse", None)
        return text.parse_block(text.Block(memoryview(data), first_line, 0), SPEC, path="f.txt")


def raw_parse(data: bytes, capacity: int | None = None):
    """The extension's own answer: (num_rows, num_lines, code, bad_line) and the columns."""
    n = len(data) // 8 + 1 if capacity is None else capacity
    cols = [np.zeros(n, np.float64), np.zeros(n, np.uint16), np.zeros(n, np.uint16), np.zeros(n, np.int8)]
    result = text._fastparse.parse_events(data, *cols)
    return result, [c[: result[0]] for c in cols]


def random_time_text(rng) -> str:
    """A fixed-point time with 0..12 decimals and at most 15 significant digits, sometimes signed."""
    num_decimals = int(rng.integers(0, 13))
    num_int = int(rng.integers(1, 16 - num_decimals)) if num_decimals < 15 else 1
    digits = "".join(str(d) for d in rng.integers(0, 10, num_int + num_decimals))
    head, tail = digits[:num_int].lstrip("0") or "0", digits[num_int:]
    sign = rng.choice(["", "", "", "+", "-"])
    return f"{sign}{head}.{tail}" if num_decimals or rng.random() < 0.2 else f"{sign}{head}"


def random_events_file(rng, num_lines: int) -> tuple[bytes, list[tuple[str, int, int, int]]]:
    """A file with every quirk of the grammar, and the values of its data lines."""
    newline = "\r\n" if rng.random() < 0.5 else "\n"
    lines, values = [], []
    for _ in range(num_lines):
        kind = rng.random()
        if kind < 0.05:
            lines.append(rng.choice(["# a comment", "", "   ", "\t", "  # indented", "\r"]))
            continue
        t = random_time_text(rng)
        x, y = int(rng.integers(0, 65536 if rng.random() < 0.1 else 240)), int(rng.integers(0, 180))
        p_text = str(rng.choice(["0", "1", "-1", "+1"]))
        x_text = f"+{x}" if rng.random() < 0.05 else str(x)
        gaps = [str(rng.choice([" ", " ", "  ", "\t", " \t "])) for _ in range(3)]
        lead = str(rng.choice(["", "", "", " ", "\t"]))
        trail = str(rng.choice(["", "", "", " ", "  ", "\t"]))
        lines.append(f"{lead}{t}{gaps[0]}{x_text}{gaps[1]}{y}{gaps[2]}{p_text}{trail}")
        values.append((t, x, y, int(p_text)))
    body = newline.join(lines) + (newline if rng.random() < 0.7 else "")
    return body.encode(), values


# ------------------------------------------------------------------------------ values
@needs_c
@pytest.mark.parametrize("seed", range(6))
def test_random_files_match_float_and_the_pyarrow_path(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    data, values = random_events_file(rng, 3000)
    fast = c_parse(data)
    assert fast is not None
    t, x, y, p = fast.columns
    expected_t = np.array([float(v[0]) for v in values])
    np.testing.assert_array_equal(t.view(np.int64), expected_t.view(np.int64))  # bit-identical, -0.0 too
    assert x.tolist() == [v[1] for v in values] and y.tolist() == [v[2] for v in values]
    assert p.tolist() == [v[3] for v in values]
    slow = arrow_parse(data, monkeypatch)
    assert fast.num_rows == slow.num_rows == len(values)
    assert fast.num_lines == slow.num_lines == data.count(b"\n")
    for a, b in zip(fast.columns, slow.columns):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a.view(f"u{a.itemsize}"), b.view(f"u{b.itemsize}"))
    rows = rng.integers(0, fast.num_rows, 20)
    assert [fast.line_of_row(int(r)) for r in rows] == [slow.line_of_row(int(r)) for r in rows]


@pytest.mark.slow
@needs_c
def test_times_are_bit_identical_to_float_on_many_values():
    rng = np.random.default_rng(42)
    texts = [random_time_text(rng) for _ in range(50_000)]
    # 9 decimals as in the dataset, 16-17 significant digits (the exact path's edge or beyond it:
    # strtod), many digits, exponents, tiny and huge magnitudes, leading zeros, no integer part
    texts += [f"{v:.9f}" for v in rng.uniform(0, 3e6, 5000)]
    texts += [f"{v:.17g}" for v in rng.uniform(0, 1e4, 5000)]
    texts += ["0." + "".join(map(str, rng.integers(0, 10, 30))) for _ in range(200)]
    texts += [f"{m:.6f}e{e}" for m, e in zip(rng.uniform(-10, 10, 2000).round(6), rng.integers(-300, 300, 2000))]
    texts += ["1e-05", "1E5", "2.5e+3", "-3.e-2", ".5", "-.5", "5.", "+0", "-0", "-0.0", "007.500",
              "9007199254740993", "9007199254740992.5", "0.1234567890123456789012345", "123456789012345678901"]
    data = "".join(f"{s} 1 2 1\n" for s in texts).encode()
    (num_rows, num_lines, code, _), (t, *_) = raw_parse(data)
    assert (num_rows, num_lines, code) == (len(texts), len(texts), 0)
    expected = np.array([float(s) for s in texts])
    bad = np.flatnonzero(t.view(np.int64) != expected.view(np.int64))
    assert not len(bad), [texts[i] for i in bad[:5]]


@needs_c
def test_golden_block():
    data = b"# t x y p\r\n0.000049000 133 45 1\r\n\r\n  1.5\t0  179   -1  \r\n12 65535 0 +1\r\n3e-1 7 8 0"
    (num_rows, num_lines, code, bad), (t, x, y, p) = raw_parse(data)
    assert (num_rows, num_lines, code, bad) == (4, 5, 0, -1)
    assert t.tolist() == [0.000049, 1.5, 12.0, 0.3]
    assert x.tolist() == [133, 0, 65535, 7] and y.tolist() == [45, 179, 0, 8]
    assert p.tolist() == [1, -1, 1, 0]  # as written: the reader maps 0 to -1


@needs_c
@pytest.mark.parametrize("data", [b"", b"\n\n", b"# only a comment", b"  \r\n# c\n\t"])
def test_no_data_lines(data):
    (num_rows, num_lines, code, _), _ = raw_parse(data)
    assert (num_rows, num_lines, code) == (0, data.count(b"\n"), 0)


# ---------------------------------------------------------------------------- refusals
@needs_c
@pytest.mark.parametrize(
    "line, code",
    [
        ("0.2 1 2", "PARSE_FIELDS"), ("0.2 1 2 1 9", "PARSE_FIELDS"), ("0.2 1 2 1 # c", "PARSE_FIELDS"),
        ("1_0 1 2 1", "PARSE_BAD_T"), ("nan 1 2 1", "PARSE_BAD_T"), ("inf 1 2 1", "PARSE_BAD_T"),
        ("0x10 1 2 1", "PARSE_BAD_T"), ("1e400 1 2 1", "PARSE_BAD_T"), ("1e 1 2 1", "PARSE_BAD_T"),
        (". 1 2 1", "PARSE_BAD_T"), ("+-1 1 2 1", "PARSE_BAD_T"), ("0.2a 1 2 1", "PARSE_BAD_T"),
        ("0.2 70000 2 1", "PARSE_BAD_X"), ("0.2 -1 2 1", "PARSE_BAD_X"), ("0.2 1.5 2 1", "PARSE_BAD_X"),
        ("0.2 1 abc 1", "PARSE_BAD_Y"), ("0.2 1 2 2", "PARSE_BAD_P"), ("0.2 1 2 -2", "PARSE_BAD_P"),
        ("0.2 1 2 1.0", "PARSE_BAD_P"), ("0.2 1 2 \xe9", "PARSE_BAD_P"),
    ],
)
def test_refuses_with_the_line_and_the_reason(line, code):
    data = f"0.1 1 2 1\n# c\n\n{line}\n0.3 1 2 1\n".encode()
    (num_rows, _, got, bad_line), _ = raw_parse(data)
    assert (got, bad_line, num_rows) == (getattr(text._fastparse, code), 3, 1)
    assert c_parse(data) is None


@needs_c
def test_too_small_outputs_are_refused_not_overrun():
    (num_rows, _, code, bad_line), _ = raw_parse(b"0.1 1 2 1\n0.2 1 2 1\n0.3 1 2 1\n", capacity=2)
    assert (num_rows, code, bad_line) == (2, text._fastparse.PARSE_CAPACITY, 2)


@needs_c
def test_outputs_of_the_wrong_type_are_a_type_error():
    good = [np.zeros(4, np.float64), np.zeros(4, np.uint16), np.zeros(4, np.uint16), np.zeros(4, np.int8)]
    for j, wrong in enumerate([np.zeros(4, np.float32), np.zeros(4, np.int16), np.zeros(4, np.uint32),
                               np.zeros(4, np.uint8)]):
        outputs = list(good)
        outputs[j] = wrong
        with pytest.raises(TypeError):
            text._fastparse.parse_events(b"0.1 1 2 1\n", *outputs)
    with pytest.raises(BufferError):
        text._fastparse.parse_events(b"0.1 1 2 1\n", *good[:3], b"read-only")


# ------------------------------------------------------------------------- parts, threads
@pytest.mark.parametrize("num_parts", [1, 2, 3, 7])
def test_split_at_lines_cuts_after_newlines(num_parts):
    data = b"".join(f"{i * 0.5} {i} 3 1\n".encode() for i in range(100)) + b"9.5 1 2 1"
    parts = text.split_at_lines(memoryview(data), num_parts)
    assert b"".join(bytes(p) for p in parts) == data
    assert 1 <= len(parts) <= num_parts and all(bytes(p).endswith(b"\n") for p in parts[:-1])
    assert text.split_at_lines(memoryview(b"one line, no newline"), 4) == [memoryview(b"one line, no newline")]


@needs_c
def test_parts_on_threads_match_one_part_and_number_lines(tmp_path, monkeypatch):
    rng = np.random.default_rng(7)
    data, values = random_events_file(rng, 4000)
    one = c_parse(data, first_line=10)
    monkeypatch.setattr(text, "MIN_PART_BYTES", 1000)
    monkeypatch.setattr(text, "_num_threads", lambda: 2)
    monkeypatch.setattr(text, "PARTS_PER_THREAD", 2)
    many = c_parse(data, first_line=10)
    assert len(many.chunks[0]) == 4
    assert (many.num_rows, many.num_lines) == (one.num_rows, one.num_lines) == (len(values), data.count(b"\n"))
    for a, b in zip(one.columns, many.columns):
        np.testing.assert_array_equal(a, b)
    assert [many.line_of_row(r) for r in (0, 1234, len(values) - 1)] == \
           [one.line_of_row(r) for r in (0, 1234, len(values) - 1)]


# ----------------------------------------------------------- errors are those of before
def messages(path, monkeypatch, **kwargs) -> tuple[str, str]:
    """The InputError message of read_events with the C parser and without it."""
    out = []
    for module in (text._fastparse, None):
        with monkeypatch.context() as m:
            m.setattr(text, "_fastparse", module)
            with pytest.raises(InputError) as err:
                read_events(path, **kwargs)
            out.append(str(err.value))
    return out[0], out[1]


@needs_c
@pytest.mark.parametrize(
    "bad, expected",
    [
        ("T 12 7", "expected 4 fields"), ("T 12 7 5", "polarity"), ("T 70000 7 1", "pixel x"),
        ("T 12 700 1", "pixel y"), ("T 12 7 1 1", "expected 4 fields"), ("1_0 12 7 1", "t is not a number"),
        ("nan 12 7 1", "finite"), ("T abc 7 1", "x is not an integer"), ("0.1 12 7 1", "backwards"),
    ],
)
def test_a_bad_line_in_the_middle_gives_the_message_of_before(tmp_path, monkeypatch, bad, expected):
    rows = [f"{i * 1e-5:.9f} {i % 240} {i % 180} {i % 2}\r\n" for i in range(30_000)]
    rows.insert(0, "# t x y p\n")
    rows[21_000] = bad.replace("T", f"{20_999e-5:.9f}") + "\n"  # in a late block and, with 4 parts, in a later part of it
    path = tmp_path / "events.txt"
    path.write_bytes("".join(rows).encode())
    monkeypatch.setattr(text, "MIN_PART_BYTES", 1000)
    with_c, without = messages(path, monkeypatch, block_size=64 << 10)
    assert with_c == without
    assert expected in with_c and f"events.txt:21001: " in with_c


@needs_c
def test_backwards_time_across_parts_is_found(tmp_path, monkeypatch):
    rows = [f"{i * 1e-5:.9f} 1 2 1\n" for i in range(20_000)]
    rows[15_000] = "0.000000001 1 2 1\n"
    path = tmp_path / "events.txt"
    path.write_bytes("".join(rows).encode())
    monkeypatch.setattr(text, "MIN_PART_BYTES", 1000)
    with_c, without = messages(path, monkeypatch)
    assert with_c == without and "events.txt:15001: " in with_c and "backwards" in with_c


# ------------------------------------------------------------------------------ fallback
def test_read_events_without_the_extension_gives_the_same_events(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    n = 5000
    t = np.cumsum(rng.exponential(1e-5, n))
    content = "240 180\r\n" + "".join(f"{a:.9f} {b} {c} {d} \r\n" for a, b, c, d in
                                      zip(t, rng.integers(0, 240, n), rng.integers(0, 180, n), rng.integers(0, 2, n)))
    path = tmp_path / "events.txt"
    path.write_bytes(content.encode())
    results = []
    for module in (text._fastparse, None):
        with monkeypatch.context() as m:
            m.setattr(text, "_fastparse", module)
            results.append(read_events(path, block_size=8192))
    (a, size_a), (b, size_b) = results
    assert size_a == size_b == (240, 180) and len(a) == n
    for name in "txyp":
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert set(a.p.tolist()) <= {-1, 1}


def test_without_the_extension_the_module_says_so_and_reads(monkeypatch, caplog):
    """text.py loaded afresh (as a copy, the real module untouched) with the extension unimportable."""
    monkeypatch.setitem(sys.modules, "eventpose.io._fastparse", None)  # import raises ImportError
    monkeypatch.delattr(importlib.import_module("eventpose.io"), "_fastparse", raising=False)
    spec = importlib.util.spec_from_file_location("eventpose_text_without_c", text.__file__)
    copy = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, copy)  # dataclasses look their module up
    with caplog.at_level(logging.DEBUG, logger="eventpose_text_without_c"):
        spec.loader.exec_module(copy)
    assert copy.FAST_PARSER_AVAILABLE is False and copy._fastparse is None
    assert "not available" in caplog.text
    spec_copy = copy.ColumnSpec(SPEC.names, SPEC.types)
    parsed = copy.parse_block(copy.Block(memoryview(b"0.1 1 2 1\n0.2 3 4 0\n"), 1, 0), spec_copy, path="f")
    assert [c.tolist() for c in parsed.columns] == [[0.1, 0.2], [1, 3], [2, 4], [1, 0]]
    with pytest.raises(RuntimeError, match="not available"):
        copy.parse_block_c(copy.Block(memoryview(b"0.1 1 2 1\n"), 1, 0))


def test_other_columns_never_take_the_c_path(monkeypatch):
    called = []
    monkeypatch.setattr(text, "parse_block_c", lambda *a, **k: called.append(1))
    spec = text.ColumnSpec(("t", "a"), (pa.float64(), pa.float64()))
    parsed = text.parse_block(text.Block(memoryview(b"0.1 2.5\n"), 1, 0), spec, path="f")
    assert [c.tolist() for c in parsed.columns] == [[0.1], [2.5]] and not called


def test_stream_reading_uses_the_extension_when_built():
    ev, _ = read_events(io.BytesIO(b"0.1 1 2 1\n0.2 3 4 0\n"))
    assert ev.p.tolist() == [1, -1]
    if text.FAST_PARSER_AVAILABLE:
        assert text.parse_block_c(text.Block(memoryview(b"0.1 1 2 1\n"), 1, 0)) is not None
