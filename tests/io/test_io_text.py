"""The chunked text parser: fast, cleaned and exact paths agree; line numbers across blocks."""

import io

import numpy as np
import pyarrow as pa
import pytest

from eventpose.errors import InputError
from eventpose.io import text

SPEC = text.ColumnSpec(("t", "x", "y", "p"), (pa.float64(), pa.uint16(), pa.uint16(), pa.int8()))


def parse_all(data: bytes, block_size: int = 1 << 16):
    """Every block of ``data`` parsed, as (columns, line of each row)."""
    cols = [[] for _ in SPEC.names]
    lines = []
    line = 1
    for view in text.iter_blocks(io.BytesIO(data), path="f.txt", block_size=block_size):
        block = text.Block(view, line, 0)
        parsed = text.parse_block(block, SPEC, path="f.txt")
        for j, c in enumerate(parsed.columns):
            cols[j].extend(c.tolist())
        lines.extend(parsed.line_of_row(i)[0] for i in range(parsed.num_rows))
        line += parsed.num_lines
    return cols, lines


def test_iter_blocks_splits_at_newlines_and_keeps_everything():
    data = b"".join(f"{i}.5 {i} {i} 1\n".encode() for i in range(1000)) + b"7.5 1 2 0"
    pieces = [bytes(v) for v in text.iter_blocks(io.BytesIO(data), path="f", block_size=100)]
    assert b"".join(pieces) == data
    assert all(p.endswith(b"\n") for p in pieces[:-1])


def test_iter_blocks_grows_for_a_line_longer_than_the_block():
    data = b"0.1 1 2 1 " + b" " * 500 + b"\n0.2 1 2 1\n"
    assert b"".join(bytes(v) for v in text.iter_blocks(io.BytesIO(data), path="f", block_size=64)) == data


def test_clean_block_normalises_blanks_crlf_plus_and_comments():
    raw = b" 0.1\t 2  3 +1 \r\n# a comment\r\n\r\n  \n0.2 1 2 -1   "
    assert text.clean_block(raw) == b"0.1 2 3 1\n\n\n\n0.2 1 2 -1"


def test_clean_block_keeps_the_line_count():
    raw = b"#a\n1 2 3 4\n  # b\n#c\n5 6 7 8\n#d"
    assert text.clean_block(raw).count(b"\n") == raw.count(b"\n")


@pytest.mark.parametrize("block_size", [32, 1 << 16])
def test_all_paths_give_the_same_values_and_lines(block_size):
    clean = b"0.1 1 2 1\n0.2 3 4 0\n0.3 5 6 1\n"
    quirky = b"# header comment\r\n0.1 1 2 +1 \r\n\r\n0.2\t3 4 0\r\n   \r\n0.3 5 6 1"
    cols_a, lines_a = parse_all(clean, block_size)
    cols_b, lines_b = parse_all(quirky, block_size)
    assert cols_a == cols_b == [[0.1, 0.2, 0.3], [1, 3, 5], [2, 4, 6], [1, 0, 1]]
    assert lines_a == [1, 2, 3]
    assert lines_b == [2, 4, 6]


def test_exact_path_takes_over_where_pyarrow_refuses():
    # '1_0' is refused by both paths; 'x' huge is read exactly (int64) so range checks see it
    cols, lines = parse_all(b"0.1 70000 2 1\n")
    assert cols[1] == [70000]


@pytest.mark.parametrize(
    "data, line, message, value",
    [
        (b"0.1 1 2 1\n0.2 1 2\n", 2, "expected 4 fields", "0.2 1 2"),
        (b"0.1 1 2 1\n0.2 1 2 1 9\n", 2, "expected 4 fields", "0.2 1 2 1 9"),
        (b"0.1 1 2 1\n# c\n0.2 abc 2 1\n", 3, "x is not an integer", "abc"),
        (b"0.1 1 2 1\n0.2 1.5 2 1\n", 2, "x is not an integer", "1.5"),
        (b"1_0 1 2 1\n", 1, "t is not a number", "1_0"),
        (b"0.1 1 2 1 # trailing comment\n", 1, "expected 4 fields", "# trailing comment"),
    ],
)
def test_bad_lines_name_line_and_value(data, line, message, value):
    with pytest.raises(InputError) as err:
        parse_all(data)
    assert err.value.line == line
    assert message in err.value.message
    assert value in str(err.value)
    assert str(err.value).startswith(f"f.txt:{line}: ")


def test_line_numbers_are_exact_in_late_blocks():
    rows = [f"{i / 10:.9f} {i % 240} {i % 180} {i % 2}\n" for i in range(2000)]
    rows[1733] = "0.5 12\n"
    with pytest.raises(InputError) as err:
        parse_all("".join(rows).encode(), block_size=256)
    assert err.value.line == 1734


def test_first_data_line_skips_comments_and_blanks():
    data = memoryview(b"# c\n\n  240 180 \n0.1 1 2 1\n")
    k, fields, end = text.first_data_line(data)
    assert (k, fields) == (2, ["240", "180"])
    assert bytes(data[end:]) == b"0.1 1 2 1\n"
    assert text.first_data_line(memoryview(b"# only\n\n")) is None


def test_format_event_lines_golden():
    out = bytes(text.format_event_lines(np.array([0.0, 1.5, 12.000000001, -0.25]), np.array([0, 239, 5, 7], np.uint16),
                                        np.array([0, 179, 6, 8], np.uint16), np.array([-1, 1, 1, -1], np.int8)))
    assert out == b"0.000000000 0 0 0\n1.500000000 239 179 1\n12.000000001 5 6 1\n-0.250000000 7 8 0\n"


def test_format_event_lines_matches_printf():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 100, 1000))
    x = rng.integers(0, 240, 1000).astype(np.uint16)
    y = rng.integers(0, 180, 1000).astype(np.uint16)
    p = rng.choice([-1, 1], 1000).astype(np.int8)
    expected = "".join(f"{a:.9f} {b} {c} {int(d > 0)}\n" for a, b, c, d in zip(t, x, y, p)).encode()
    assert bytes(text.format_event_lines(t, x, y, p)) == expected


def test_write_atomic_leaves_no_partial_file(tmp_path):
    target = tmp_path / "out.txt"
    target.write_bytes(b"old\n")

    def pieces():
        yield b"new "
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        text.write_atomic(target, pieces())
    assert target.read_bytes() == b"old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
    text.write_atomic(target, [b"new\n"])
    assert target.read_bytes() == b"new\n"


def test_errors_never_echo_raw_binary(tmp_path):
    from conftest import expect_input_error

    from eventpose.io import read_events

    path = tmp_path / "events.txt"
    path.write_bytes(b"PK\x03\x04\x14\x00\x08\x08 \x1b[31m 1 2\n")  # a zip's head, and a terminal escape
    text = expect_input_error(lambda: read_events(path), str(path) + ":1:")
    assert text.isprintable() and "\x1b" not in text and "\\x03" in text, text


def test_a_time_past_int64_nanoseconds_is_refused_before_the_cast(tmp_path):
    """9 decimals are whole nanoseconds in int64: past +-9.2e9 s numpy's cast would wrap (and warn
    "invalid value encountered in cast"); refused first, and nothing is written."""
    import warnings

    from eventpose.io import write_sequence
    from eventpose.types import EventArray, Sequence

    xy, p = np.array([1, 2], np.uint16), np.array([1, -1], np.int8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert bytes(text.format_event_lines(np.array([0.5, 9.2e9]), xy, xy, p)) == (
            b"0.500000000 1 1 1\n9200000000.000000000 2 2 0\n")
        for t in (1e10, -1e300):
            with pytest.raises(ValueError, match=r"within \+-9.22e\+09 s"):
                text.format_event_lines(np.array([0.5, t]), xy, xy, p)
        seq = Sequence("far", EventArray.from_columns([0.5, 1e19], [1, 2], [1, 2], [1, 0]), None, None, 24, 18)
        with pytest.raises(ValueError, match="to be written"):
            write_sequence(tmp_path / "far", seq)
    assert not (tmp_path / "far" / "events.txt").exists()


def test_an_integer_past_int64_is_an_input_error_naming_its_line():
    data = b"0.1 1 2 1\n0.2 1 -99999999999999999999 1\n"
    with pytest.raises(InputError) as err:
        parse_all(data)
    assert str(err.value) == "f.txt:2: y is an integer out of range (-99999999999999999999)"
