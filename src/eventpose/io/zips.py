"""The one place that opens a ``.zip`` and reads its members: every way an archive can be
damaged or unreadable is one :class:`eventpose.errors.InputError` naming the zip (and the member,
``ZIP/MEMBER``) and what is wrong, never zipfile's, zlib's, bz2's or lzma's own exceptions, and a
file that starts as a zip is never read as text.

Refused with their own line: a file that begins with the zip signature but is no whole zip
(truncated: no central directory), a damaged central directory or member header, an encrypted
member, a compression method zipfile cannot read, compressed data that do not decompress or end
early, and data that fail their CRC-32 check (found when the member has been read to its end).

>>> import io, zipfile
>>> buf = io.BytesIO()
>>> with zipfile.ZipFile(buf, "w") as zf:
...     zf.writestr("events.txt", "0.1 1 2 1\\n")
>>> looks_like_zip(buf.getvalue()[:4])
True
"""

from __future__ import annotations

import os
import struct
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from eventpose.errors import InputError, one_line

try:
    from lzma import LZMAError
except ImportError:  # a Python built without lzma, whose zipfile reads no lzma member either
    LZMAError = zlib.error

#: a zip's file name ends so (what is read as a zip is decided by its first bytes)
ZIP_SUFFIX = ".zip"
#: how a zip begins: a local file header, or the end record of an empty archive
SIGNATURES = (b"PK\x03\x04", b"PK\x05\x06")
#: the compression methods zipfile reads, by number
READABLE_METHODS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflate", zipfile.ZIP_BZIP2: "bzip2",
                    zipfile.ZIP_LZMA: "lzma"}
#: names of methods it does not, for the message
_OTHER_METHODS = {9: "deflate64", 10: "PKWARE implode", 93: "zstandard", 95: "xz", 96: "jpeg", 97: "wavpack",
                  98: "ppmd", 99: "WinZip AES encryption"}
_ENCRYPTED_FLAG = 0x1
#: what zipfile raises for a damaged archive or member header
_ARCHIVE_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, NotImplementedError, ValueError, struct.error)
#: what decompressing a member raises for damaged data (bz2 raises OSError)
_DATA_ERRORS = (zlib.error, LZMAError, OSError, EOFError, zipfile.BadZipFile)


def looks_like_zip(head: bytes) -> bool:
    """Whether a file's first bytes ``head`` are a zip's signature."""
    return bytes(head[:4]) in SIGNATURES


def is_zip(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a file that is a zip or begins as one: a truncated or damaged zip is
    still a zip, to be refused as one (:func:`open_zip`), not read as text."""
    path = Path(path)
    if not path.is_file():  # a folder, a pipe (reading its head would take it), nothing
        return False
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError:  # no permission: not for this module to say
        return False
    return looks_like_zip(head) or zipfile.is_zipfile(path)


@contextmanager
def open_zip(path: str | os.PathLike) -> Iterator[zipfile.ZipFile]:
    """The archive ``path`` open for reading; InputError naming it when it is damaged. OSError
    (no such file, permissions) is left to the caller."""
    f = open(path, "rb")
    try:
        try:
            zf = zipfile.ZipFile(f)
        except _ARCHIVE_ERRORS + (OSError,) as err:
            raise _damaged_archive(path, f, err) from None
        with zf:
            yield zf
    finally:
        f.close()


def _damaged_archive(path, f, err: BaseException) -> InputError:
    f.seek(0)
    head = f.read(4)
    if isinstance(err, zipfile.BadZipFile) and str(err) == "File is not a zip file" and looks_like_zip(head):
        # the signature is the first line's first bytes: where the damage shows, and what a reader
        # of the file as text would have echoed
        return InputError("a damaged zip: it begins with the zip signature but has no central directory, as a "
                          "truncated or partly copied zip", path=path, line=1, value=head.decode("latin-1"))
    return InputError("a damaged zip: its central directory cannot be read", path=path, value=one_line(err))


@contextmanager
def open_member(zf: zipfile.ZipFile, member: str, *, name: str) -> Iterator["MemberStream"]:
    """The member ``member`` of ``zf`` as a binary stream named ``name`` (``ZIP/MEMBER``, for
    messages) whose reads raise InputError for damaged data. KeyError when there is no such
    member."""
    info = zf.getinfo(member)
    if info.flag_bits & _ENCRYPTED_FLAG:
        raise InputError("is encrypted: a password-protected zip cannot be read (unzip it, or zip it again "
                         "without a password)", path=name)
    if info.compress_type not in READABLE_METHODS:
        method = info.compress_type
        label = f"method {method}" + (f", {_OTHER_METHODS[method]}" if method in _OTHER_METHODS else "")
        *others, last = READABLE_METHODS.values()
        raise InputError(f"is compressed with a method this reader cannot decompress (it reads {', '.join(others)} "
                         f"and {last}): zip it again with one of those", path=name, value=label)
    try:
        f = zf.open(info)
    except _ARCHIVE_ERRORS + (RuntimeError,) as err:
        raise InputError("a damaged zip: the member's header cannot be read", path=name, value=one_line(err)) from None
    with f:
        yield MemberStream(f, name)


def member_size(info: zipfile.ZipInfo) -> int:
    """The size in bytes of a member's data as far as its compressed size allows: a central
    directory may claim any size, and readers size their arrays from it (deflate expands at most
    1032-fold; a stored member is its compressed size)."""
    if info.compress_type == zipfile.ZIP_STORED:
        return min(info.file_size, info.compress_size)
    if info.compress_type == zipfile.ZIP_DEFLATED:
        return min(info.file_size, 1032 * info.compress_size + 1024)
    return info.file_size


class MemberStream:
    """A zip member's data, read through: a damaged member is an InputError naming it."""

    def __init__(self, stream: BinaryIO, name: str) -> None:
        self._stream, self.name = stream, name

    def readinto(self, buffer: bytearray | memoryview) -> int:
        try:
            return self._stream.readinto(buffer)
        except _DATA_ERRORS as err:
            raise _damaged_member(self.name, err) from None

    def read(self, n: int = -1) -> bytes:
        try:
            return self._stream.read(n)
        except _DATA_ERRORS as err:
            raise _damaged_member(self.name, err) from None


def _damaged_member(name: str, err: BaseException) -> InputError:
    if isinstance(err, zipfile.BadZipFile):  # the one a read raises: the CRC-32, checked at the end
        return InputError("a damaged zip: the member's data fail their CRC-32 check", path=name)
    if isinstance(err, EOFError):
        return InputError("a damaged zip: the member's compressed data end early (a truncated zip?)", path=name)
    return InputError("a damaged zip: the member's data cannot be decompressed", path=name, value=one_line(err))
