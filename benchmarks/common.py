"""What every benchmark shares: the machine, the row, median timing, and the BENCHMARKS.md writer.

A benchmark returns :class:`Row` objects. Each row says what was measured, the figure, the
baseline measured in the same run (or quoted, and then said so), the ratio figure / baseline,
the machine and the exact command that produced it. :func:`write_section` puts a benchmark's
rows between its own markers in BENCHMARKS.md::

    <!-- bench:images:start -->
    ...
    <!-- bench:images:end -->

so each benchmark replaces its rows and leaves everyone else's alone.
"""

from __future__ import annotations

import contextlib
import os
import platform
import re
import shlex
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable


# ------------------------------------------------------------------------------------ machine
def cpu_model() -> str:
    """The CPU's model name, with family/model/stepping when the name says little (a VM's
    "Intel(R) Xeon(R) Processor")."""
    name, extra = platform.processor() or "unknown CPU", {}
    try:
        with open("/proc/cpuinfo") as f:
            first = f.read().split("\n\n", 1)[0]  # the first processor's block
    except OSError:
        first = ""
    for line in first.splitlines():
        key, _, value = (part.strip() for part in line.partition(":"))
        if key == "model name":
            name = value
        elif key in ("cpu family", "model", "stepping"):
            extra[key] = value
    if extra:
        name += " (family {}, model {}, stepping {})".format(extra.get("cpu family", "?"), extra.get("model", "?"),
                                                             extra.get("stepping", "?"))
    return name


def numpy_simd() -> str | None:
    """The SIMD levels numpy found on this CPU and dispatches its kernels to ("X86_V2 X86_V3"),
    None where numpy does not say: the simulator's last bits follow them
    (:func:`benchmarks.evidence.same_sequence`)."""
    try:  # what np.show_runtime() prints; numpy keeps it in its private core module
        from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
    except ImportError:
        return None
    levels = [f for f in (*__cpu_baseline__, *__cpu_dispatch__) if __cpu_features__.get(f)]
    return " ".join(dict.fromkeys(levels)) or None


def machine_info() -> dict:
    """cores (os.cpu_count), cpu (model name), torch, numpy and python versions, numpy's SIMD levels
    (:func:`numpy_simd`), platform."""
    import numpy as np

    try:
        import torch

        torch_version = torch.__version__
    except ImportError:  # the reading and image benchmarks do not need torch
        torch_version = "not installed"
    return {"cores": os.cpu_count(), "cpu": cpu_model(), "torch": torch_version, "numpy": np.__version__,
            "numpy_simd": numpy_simd(), "python": platform.python_version(), "platform": platform.platform(terse=True)}


def machine_label(info: dict | None = None) -> str:
    """One line for a table cell: '2 cores, <cpu>, torch <version>'."""
    info = info or machine_info()
    return f"{info['cores']} cores, {info['cpu']}, torch {info['torch']}"


def load_average() -> float | None:
    """The 1-minute load average (None where the OS has none)."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def wait_for_quiet(max_load: float = 1.3, timeout_s: float = 0.0, poll_s: float = 15.0,
                   say: Callable[[str], None] = lambda s: None) -> float | None:
    """Wait up to ``timeout_s`` for the 1-minute load average to drop below ``max_load``;
    return the load average when done waiting (timings on a shared machine need a quiet one)."""
    deadline = time.monotonic() + timeout_s
    load = load_average()
    while load is not None and load >= max_load and time.monotonic() < deadline:
        say(f"load average {load:.2f} >= {max_load}: waiting")
        time.sleep(poll_s)
        load = load_average()
    return load


@contextlib.contextmanager
def busy_core():
    """Keep one core busy for the duration of the block: a child process spinning in a loop (as
    another job on a shared machine would); it is ended, by its own id, when the block exits."""
    child = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)  # let it start spinning
        yield child.pid
    finally:
        child.kill()
        child.wait()


def command_line(argv: list[str] | None = None) -> str:
    """The command that is running, as one could type it again."""
    argv = sys.argv if argv is None else argv
    if argv and argv[0].endswith(".py") and Path(argv[0]).parent.name == "benchmarks":
        stem = Path(argv[0]).stem
        module = "benchmarks" if stem == "__main__" else f"benchmarks.{stem}"
        return shlex.join(["python", "-m", module, *argv[1:]])
    if argv and Path(argv[0]).name == "eventpose":
        return shlex.join(["eventpose", *argv[1:]])
    return shlex.join(["python", *argv]) if argv else "python"


# -------------------------------------------------------------------------------------- timing
@dataclass(frozen=True)
class Timing:
    """Seconds of ``repeats`` runs after ``warmup``; ``median_s`` is what rows report."""

    seconds: tuple[float, ...]

    @property
    def median_s(self) -> float:
        return statistics.median(self.seconds)

    @property
    def min_s(self) -> float:
        return min(self.seconds)

    @property
    def max_s(self) -> float:
        return max(self.seconds)

    def spread(self) -> str:
        """'median (min-max) of n' in seconds or ms, for a row's note."""
        scale, unit = (1e3, "ms") if self.median_s < 1 else (1.0, "s")
        return (f"median of {len(self.seconds)}, range {self.min_s * scale:.3g}-{self.max_s * scale:.3g} {unit}"
                if len(self.seconds) > 1 else "1 run")


def time_call(fn: Callable[[], object], *, repeats: int = 3, warmup: int = 1,
              before: Callable[[], object] | None = None) -> Timing:
    """Time ``fn()`` ``repeats`` times after ``warmup`` untimed calls; ``before()`` runs untimed
    before each call (e.g. to synchronise a GPU or reset state)."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1 ({repeats})")
    for _ in range(warmup):
        if before is not None:
            before()
        fn()
    seconds = []
    for _ in range(repeats):
        if before is not None:
            before()
        t0 = time.perf_counter()
        fn()
        seconds.append(time.perf_counter() - t0)
    return Timing(tuple(seconds))


# ------------------------------------------------------------------------------------------ rows
@dataclass
class Row:
    """One BENCHMARKS.md row.

    ``value`` in ``unit``; ``baseline`` the comparison's value in the same unit (None when there
    is none) and ``baseline_name`` what it is; ``ratio`` = value / baseline unless given (for a
    time, < 1 means faster than the baseline: say so in ``note``); ``machine`` and ``command``
    are filled in by :func:`finish_rows` when left empty.
    """

    name: str
    value: float | None
    unit: str
    baseline: float | None = None
    baseline_name: str = ""
    ratio: float | None = None
    note: str = ""
    machine: str = ""
    command: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.ratio is None and self.value is not None and self.baseline:
            self.ratio = self.value / self.baseline

    def to_dict(self) -> dict:
        return {"name": self.name, "value": self.value, "unit": self.unit, "baseline": self.baseline,
                "baseline_name": self.baseline_name, "ratio": self.ratio, "note": self.note,
                "machine": self.machine, "command": self.command, **({"extra": self.extra} if self.extra else {})}


def rows_from_dicts(dicts: Iterable[dict], *, baseline_name: str = "") -> list[Row]:
    """Rows from the plain dicts of bench_read / bench_simulate ({"name", "value", "unit"[,
    "baseline", "ratio", "note"]})."""
    rows = []
    for d in dicts:
        rows.append(Row(d["name"], d.get("value"), d.get("unit", ""), d.get("baseline"),
                        baseline_name if d.get("baseline") is not None else "", d.get("ratio"), d.get("note", "")))
    return rows


def finish_rows(rows: list[Row], *, machine: str | None = None, command: str | None = None) -> list[Row]:
    """Fill in the machine and command of rows that have none (in place; returns ``rows``)."""
    machine = machine if machine is not None else machine_label()
    command = command if command is not None else command_line()
    for r in rows:
        r.machine = r.machine or machine
        r.command = r.command or command
    return rows


def format_number(v: float | None) -> str:
    """Readable, unit-free: 3.21 M, 45.6 k, 123, 4.57, 0.0123; 'n/a' for None."""
    if v is None:
        return "n/a"
    if isinstance(v, str):
        return v
    a = abs(v)
    if a >= 1e9:
        return f"{v / 1e9:.3g} G"
    if a >= 1e6:
        return f"{v / 1e6:.3g} M"
    if a >= 1e4:
        return f"{v / 1e3:.3g} k"
    if a >= 100:
        return f"{v:.0f}"
    if a == 0:
        return "0"
    return f"{v:.3g}"


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


ROW_HEADER = ("measured", "figure", "baseline (same run)", "ratio", "notes", "machine", "command")


def format_rows(rows: list[Row]) -> str:
    """A markdown table of ``rows``: measured | figure | baseline | ratio | notes | machine | command."""
    lines = ["| " + " | ".join(ROW_HEADER) + " |", "|" + "---|" * len(ROW_HEADER)]
    for r in rows:
        figure = f"{format_number(r.value)} {r.unit}".strip() if r.value is not None else "n/a"
        baseline = (f"{format_number(r.baseline)} {r.unit} ({r.baseline_name})".strip()
                    if r.baseline is not None else (r.baseline_name or "-"))
        ratio = f"x{r.ratio:.3g}" if r.ratio is not None else "-"
        cells = [r.name, figure, baseline, ratio, r.note, r.machine, f"`{r.command}`" if r.command else ""]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------------------- BENCHMARKS.md
def _markers(name: str) -> tuple[str, str]:
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise ValueError(f"a section name is letters, digits, '_', '.', '-' ({name!r})")
    return f"<!-- bench:{name}:start -->", f"<!-- bench:{name}:end -->"


def replace_section(document: str, name: str, content: str, *, title: str | None = None) -> str:
    """``document`` with the text between section ``name``'s markers replaced by ``content``;
    a section that is not there yet is appended (after a ``## title`` heading when given).
    ValueError when the markers are unbalanced."""
    start, end = _markers(name)
    body = f"{start}\n{content.rstrip()}\n{end}"
    i, j = document.find(start), document.find(end)
    if (i < 0) != (j < 0) or (i >= 0 and j < i) or document.count(start) > 1 or document.count(end) > 1:
        raise ValueError(f"BENCHMARKS.md: the markers of section {name!r} are unbalanced")
    if i >= 0:
        return document[:i] + body + document[j + len(end):]
    heading = f"## {title}\n\n" if title else ""
    return document.rstrip() + ("\n\n" if document.strip() else "") + heading + body + "\n"


def write_section(path: str | os.PathLike, name: str, content: str, *, title: str | None = None) -> Path:
    """Replace (or append) section ``name`` of the markdown file ``path``, atomically."""
    path = Path(path)
    document = path.read_text() if path.exists() else "# Benchmarks\n"
    updated = replace_section(document, name, content, title=title)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(updated)
    os.replace(tmp, path)
    return path


def section_text(rows: list[Row], *, intro: str = "", load: float | None = None, when: str | None = None) -> str:
    """A section's body: an intro paragraph, when and under what load it ran, and the rows."""
    when = when or time.strftime("%Y-%m-%d %H:%M %Z")
    parts = [intro.strip()] if intro.strip() else []
    run = f"Run {when}"
    if load is not None:
        run += f"; 1-minute load average at the start {load:.2f} (2 cores)" if os.cpu_count() == 2 else \
            f"; 1-minute load average at the start {load:.2f}"
    parts.append(run + ".")
    parts.append(format_rows(rows))
    return "\n\n".join(parts)
