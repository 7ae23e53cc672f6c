"""Damaged zips: every reader refuses each kind of damage with one line naming the zip (and the
member) and what is wrong; a file that begins as a zip is never read as text."""

import io
import struct
import zipfile

import pytest
from conftest import expect_input_error

from eventpose.cli import main
from eventpose.io import iter_events, read_events, read_groundtruth, read_sequence
from eventpose.io.sources import iter_event_chunks

EVENTS = "".join(f"{0.0001 * k:.6f} {k % 24} {k % 18} {k % 2}\n" for k in range(1, 3000))
GROUNDTRUTH = "".join(f"{0.005 * k:.3f} 1.0 2.0 3.0 0.0 0.0 0.0 1.0\n" for k in range(61))
MEMBER = "seq/events.txt"


def write_zip(path, compression=zipfile.ZIP_DEFLATED) -> bytearray:
    with zipfile.ZipFile(path, "w", compression=compression) as zf:
        zf.writestr(MEMBER, EVENTS)
        zf.writestr("seq/groundtruth.txt", GROUNDTRUTH)
    return bytearray(path.read_bytes())


def data_offset(data: bytes, member: str = MEMBER) -> int:
    """Where ``member``'s data begin in the zip ``data``."""
    info = zipfile.ZipFile(io.BytesIO(bytes(data))).getinfo(member)
    name_len, extra_len = struct.unpack_from("<HH", data, info.header_offset + 26)
    return info.header_offset + 30 + name_len + extra_len


#: offsets of header fields: (in a local header, in a central directory entry)
FLAGS, METHOD, COMPRESSED_SIZE, SIZE = (6, 8), (8, 10), (18, 20), (22, 24)


def set_in_headers(data: bytearray, member: str, field: tuple[int, int], fmt: str, value) -> None:
    """Set ``field`` of ``member``'s local header and of its central directory entry."""
    offset = zipfile.ZipFile(io.BytesIO(bytes(data))).getinfo(member).header_offset
    struct.pack_into(fmt, data, offset + field[0], value)
    entry = data.find(b"PK\x01\x02")
    while struct.unpack_from("<I", data, entry + 42)[0] != offset:  # the entry of this member
        entry = data.find(b"PK\x01\x02", entry + 4)
    struct.pack_into(fmt, data, entry + field[1], value)


def damaged(tmp_path, kind: str):
    """A sequence zip with one kind of damage, and what its message must say."""
    path = tmp_path / "seq.zip"
    if kind == "deflate":
        data = write_zip(path)
        at = data_offset(data)
        data[at + 40:at + 80] = bytes(b ^ 0xFF for b in data[at + 40:at + 80])
        expected = (f"{path}/seq/events.txt: a damaged zip: the member's data cannot be decompressed", "Error -3")
    elif kind == "crc":
        data = write_zip(path, zipfile.ZIP_STORED)
        at = data_offset(data) + len(EVENTS) - 3  # a digit of the last event: still a valid line
        data[at] = ord("7") if data[at] != ord("7") else ord("3")
        expected = (f"{path}/seq/events.txt: a damaged zip: the member's data fail their CRC-32 check",)
    elif kind == "encrypted":
        data = write_zip(path)
        set_in_headers(data, MEMBER, FLAGS, "<H", 0x1)
        expected = (f"{path}/seq/events.txt: is encrypted", "password")
    elif kind == "method":
        data = write_zip(path)
        set_in_headers(data, MEMBER, METHOD, "<H", 98)
        expected = (f"{path}/seq/events.txt: is compressed with a method", "(method 98, ppmd)", "deflate")
    elif kind == "truncated":
        data = write_zip(path)[:3000]
        expected = (f"{path}:1: a damaged zip: it begins with the zip signature but has no central directory",
                    "(PK\\x03\\x04)")
    elif kind == "short":  # the central directory says there is more data than the file holds
        data = write_zip(path, zipfile.ZIP_STORED)
        for field in (COMPRESSED_SIZE, SIZE):
            set_in_headers(data, "seq/groundtruth.txt", field, "<I", 1 << 30)
        expected = (f"{path}/seq/groundtruth.txt: a damaged zip: the member's compressed data end early",)
    else:
        raise ValueError(kind)
    path.write_bytes(bytes(data))
    return path, expected


KINDS = ["deflate", "crc", "encrypted", "method", "truncated", "short"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_zip_is_one_line_in_every_reader(tmp_path, kind):
    path, expected = damaged(tmp_path, kind)
    for use_cache in (False, True):
        expect_input_error(lambda: read_sequence(path, use_cache=use_cache, cache_dir=tmp_path / "cache"),
                           *expected)
    if kind != "short":  # there the events themselves are sound: caching and streaming them is right
        assert not list(tmp_path.rglob("*.npy"))  # nothing cached from damaged events
        expect_input_error(lambda: list(iter_events(path)), *expected)
        for sort in (False, True):  # relocalize --events ZIP [--sort]
            expect_input_error(lambda: list(iter_event_chunks(path, sort=sort, use_cache=False)), *expected)


@pytest.mark.parametrize("kind", KINDS)
def test_cli_on_a_damaged_zip_is_one_line_and_status_2(tmp_path, kind, capsys):
    path, expected = damaged(tmp_path, kind)
    assert main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("eventpose: error: "), err
    for part in expected:
        assert part in err, err


def test_a_zip_is_not_read_as_text(tmp_path):
    path, expected = damaged(tmp_path, "truncated")
    expect_input_error(lambda: read_events(path), *expected)  # a damaged zip where a text file is read
    expect_input_error(lambda: read_groundtruth(path), *expected)
    good = tmp_path / "good.zip"
    write_zip(good)
    expect_input_error(lambda: read_events(good), f"{good}: is a .zip, not a text file")
    # a stream (stdin) that begins as a zip: its bytes are never parsed nor echoed
    text = expect_input_error(lambda: list(iter_events(io.BytesIO(good.read_bytes()))),
                              "<stream>:1: is a zip, not text", "(PK\\x03\\x04)")
    assert "seq/events.txt" not in text


def test_a_zip_that_claims_a_huge_member_is_sized_by_its_data(tmp_path):
    """The central directory's size is a claim: the readers size their arrays from what the
    compressed data can hold, so a lie costs no memory."""
    from eventpose.io import zips

    path = tmp_path / "seq.zip"
    data = write_zip(path, zipfile.ZIP_STORED)
    set_in_headers(data, MEMBER, SIZE, "<I", 0xFFFFFFF0)  # the uncompressed size only
    path.write_bytes(bytes(data))
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(MEMBER)
        assert info.file_size == 0xFFFFFFF0 and zips.member_size(info) == len(EVENTS)
    assert len(read_sequence(path, use_cache=False).events) == 2999
