"""ROS 2's serialization (CDR, little-endian) of an event-array message, parsed with numpy.

A ROS 2 message is a 4-byte encapsulation header (``00 01``: little-endian CDR) and then its
fields, each primitive aligned to its own size counted from the end of that header, with no
padding at the end of a struct. So the events of a sequence do not have one stride: an element
that starts at another offset modulo the largest alignment has its fields shifted. The phase at
which an element starts repeats after a few elements, after which the layout is periodic;
:class:`CdrEventLayout` works out that period once per start phase and reads each field of each
phase as a strided numpy view of the message (no Python loop per event).

The fields before the events are the ops of :class:`eventpose.io.rosbag.EventLayout`'s prefix:
``("header",)`` (ROS 2's std_msgs/Header: a builtin_interfaces/Time, then a string),
``("string",)``, ``("skip", nbytes, alignment)``, ``("field", name, struct)``.

>>> layout = CdrEventLayout((("header",),), (("x", "<u2"), ("y", "<u2"), ("ts.sec", "<i4"),
...                          ("ts.nsec", "<u4"), ("polarity", "u1")))
>>> data = bytes.fromhex("00010000" "0a000000" "00000000" "01000000" "00000000" "02000000"
...                      "01000200" "0a000000" "05000000" "01"
...                      "00" "0300" "0400" "0000" "0a000000" "07000000" "00")
>>> columns, _, _ = layout.parse(data)
>>> columns["x"].tolist(), columns["ts.nsec"].tolist(), columns["polarity"].tolist()
([1, 3], [5, 7], [1, 0])
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

#: the encapsulation header's first two bytes: CDR little-endian and big-endian (plain and
#: parameter-list forms)
CDR_LE = (b"\x00\x01", b"\x00\x03")
CDR_BE = (b"\x00\x00", b"\x00\x02")
_ORIGIN = 4
_U32 = struct.Struct("<I")


class BadCdrMessage(Exception):
    """A message whose bytes do not fit its CDR layout (what is wrong)."""


def _align(offset: int, alignment: int) -> int:
    """``offset`` (from the CDR origin) rounded up to a multiple of ``alignment``."""
    return offset + (-offset % alignment)


@dataclass(frozen=True)
class _Period:
    """Where the fields of the events are, from an array whose first element starts at a given
    offset (relative to the origin): ``head`` elements laid out one by one (each a dict of
    field offsets), then elements repeating every ``num`` elements and ``stride`` bytes, whose
    field offsets (from the first repeating element's start) are ``lanes``; ``head_end`` and
    ``lane_ends`` where each element ends."""

    head: tuple
    head_end: tuple
    num: int
    stride: int
    lanes: tuple
    lane_ends: tuple
    start: int  # where the repeating part begins (from the array's first element)


@dataclass(frozen=True)
class CdrEventLayout:
    """The fields of a ROS 2 event array: ``prefix`` ops before the uint32 count, then count
    elements of ``fields`` (name, numpy little-endian dtype string), each primitive aligned to
    its size (a time's two 32-bit halves to 4). ``width``/``height`` come from prefix fields of
    those names when the type has them."""

    prefix: tuple
    fields: tuple
    _periods: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def alignment(self) -> int:
        return max(np.dtype(f).itemsize for _, f in self.fields)

    def _period(self, phase: int) -> _Period:
        """The layout of an array whose first element starts ``phase`` bytes past a multiple of
        :attr:`alignment`, cached."""
        found = self._periods.get(phase)
        if found is not None:
            return found
        sizes = [(name, np.dtype(f).itemsize) for name, f in self.fields]
        first_seen: dict[int, int] = {}
        elements, ends = [], []
        at = phase
        while at % self.alignment not in first_seen:
            first_seen[at % self.alignment] = len(elements)
            offsets = {}
            for name, size in sizes:
                at = _align(at, size)
                offsets[name] = at - phase
                at += size
            elements.append(offsets)
            ends.append(at - phase)
        k = first_seen[at % self.alignment]  # element k starts the repetition
        start = 0 if k == 0 else ends[k - 1]
        stride = ends[-1] - start
        lanes = tuple({n: o - start for n, o in e.items()} for e in elements[k:])
        period = _Period(tuple(elements[:k]), tuple(ends[:k]), len(elements) - k, stride, lanes,
                         tuple(e - start for e in ends[k:]), start)
        self._periods[phase] = period
        return period

    def parse(self, data: bytes | memoryview) -> tuple[dict, int, int]:
        """``({field: (count,) array}, width, height)`` of one message's bytes; width and height
        are 0 where the type has none. The arrays are read-only strided views of ``data`` where
        they can be, else copies. Raises BadCdrMessage for a big-endian or truncated message."""
        head = bytes(data[:2])
        if head in CDR_BE:
            raise BadCdrMessage("is big-endian CDR, which eventpose does not read")
        if head not in CDR_LE:
            raise BadCdrMessage(f"does not begin with a CDR encapsulation header ({head.hex()})")
        at, width, height = 0, 0, 0  # from the origin
        try:
            for op in self.prefix:
                kind = op[0]
                if kind == "header":
                    at = _align(at, 4) + 8  # builtin_interfaces/Time: int32 sec, uint32 nanosec
                    kind = "string"
                if kind == "string":
                    at = _align(at, 4)
                    (length,) = _U32.unpack_from(data, _ORIGIN + at)
                    at += 4 + length
                elif kind == "skip":
                    at = _align(at, op[2]) + op[1]
                elif kind == "field":
                    at = _align(at, op[2].size)
                    (value,) = op[2].unpack_from(data, _ORIGIN + at)
                    at += op[2].size
                    if op[1] == "width":
                        width = int(value)
                    elif op[1] == "height":
                        height = int(value)
            at = _align(at, 4)
            (count,) = _U32.unpack_from(data, _ORIGIN + at)
        except struct.error:
            raise BadCdrMessage(f"truncated before its events ({len(data)} bytes)") from None
        at += 4
        if count == 0:
            return {name: np.zeros(0, f) for name, f in self.fields}, width, height
        first = _align(at, np.dtype(self.fields[0][1]).itemsize)
        period = self._period(first % self.alignment)
        base = _ORIGIN + first
        end = base + self._end(period, count)
        if end > len(data):
            raise BadCdrMessage(f"{count} events need {end} bytes, the message has {len(data)}")
        return self._columns(data, period, base, count), width, height

    @staticmethod
    def _end(period: _Period, count: int) -> int:
        """Bytes from the first element's start to the end of element ``count - 1``."""
        if count <= len(period.head):
            return period.head_end[count - 1]
        rest = count - len(period.head)
        whole, part = divmod(rest - 1, period.num)
        return period.start + whole * period.stride + period.lane_ends[part]

    def _columns(self, data, period: _Period, base: int, count: int) -> dict:
        num_head = min(len(period.head), count)
        buffer = memoryview(data).cast("B") if not isinstance(data, (bytes, bytearray)) else data
        out = {}
        for name, fmt in self.fields:
            dtype = np.dtype(fmt)
            rest = count - num_head
            if num_head == 0 and period.num == 1:  # one stride: a view
                out[name] = np.ndarray((rest,), dtype, buffer=buffer, offset=base + period.lanes[0][name],
                                       strides=(period.stride,))
                continue
            column = np.empty(count, dtype)
            for i in range(num_head):
                column[i] = np.frombuffer(buffer, dtype, 1, base + period.head[i][name])[0]
            for lane in range(period.num):
                n = len(range(lane, rest, period.num))
                if n:
                    column[num_head + lane::period.num] = np.ndarray(
                        (n,), dtype, buffer=buffer, offset=base + period.start + period.lanes[lane][name],
                        strides=(period.stride,))
            out[name] = column
        return out
