"""Result tables: the paper's Tables I/II shape (rows = sequences + "Average"), built from
results.json dicts and written as fixed-width text, markdown, CSV and JSON.

A :class:`Table` is plain data (rows of numbers, and notes under it); the ``format_*`` functions
turn it into text, so the same table prints on a terminal, lands in RUN/eval/table.md and in
table.csv. Numbers keep full precision in CSV and JSON; text and markdown round positions to mm
and angles to 0.01 deg. :func:`floors_table` puts the models beside their solvability floors
(:mod:`eventpose.evaluation.floors`), the oracle labelled as one, with the ratio oracle / mean pose.

>>> results = {"model": "posenet", "run": "runs/a", "sequences": [{"name": "shapes", "num_test": 3,
...     "median_position_m": 0.1, "median_orientation_deg": 2.0, "mean_position_m": 0.2,
...     "mean_orientation_deg": 3.0}], "average": {"median_position_m": 0.1,
...     "median_orientation_deg": 2.0, "mean_position_m": 0.2, "mean_orientation_deg": 3.0}}
>>> print(format_text(compare_runs([results])))  # doctest: +NORMALIZE_WHITESPACE
           posenet
sequence   median pos. (m)  median ori. (deg)  mean pos. (m)  mean ori. (deg)
shapes               0.100               2.00          0.200             3.00
Average              0.100               2.00          0.200             3.00
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eventpose.atomic import atomic_folder, atomic_write_text
from eventpose.data.splits import SPEED_KEYS
from eventpose.evaluation.floors import (
    FLOOR_LABELS,
    GAP_KEYS,
    ORACLE_FLOOR,
    RATIO_KEYS,
    floor_names,
    gap_closed_sentence,
)
from eventpose.evaluation.metrics import MEDIAN_KEYS, SUMMARY_KEYS

#: column labels and decimals of each figure in text and markdown
_LABELS = {
    "num_test": ("test poses", None),
    "median_position_m": ("median pos. (m)", 3),
    "median_orientation_deg": ("median ori. (deg)", 2),
    "mean_position_m": ("mean pos. (m)", 3),
    "mean_orientation_deg": ("mean ori. (deg)", 2),
    "mean_position_std_m": ("MC pos. std (m)", 3),
    "mean_orientation_std_deg": ("MC ori. std (deg)", 2),
    "oracle_to_mean_position": ("oracle/mean pos.", 2),
    "oracle_to_mean_orientation": ("oracle/mean ori.", 2),
}

AVERAGE_ROW = "Average"


@dataclass(frozen=True)
class Column:
    """One column: ``key`` the figure's name (``median_position_m``), ``group`` the run it belongs
    to ("" in a one-run table), ``label`` the human header, ``digits`` decimals in text (None: an
    integer)."""

    key: str
    group: str = ""
    label: str = ""
    digits: int | None = 3


@dataclass(frozen=True)
class Table:
    """``rows``: (row name, one value per column, None where there is none); ``notes``: lines
    that text and markdown print under the table (CSV, numbers only, leaves them out)."""

    columns: tuple[Column, ...]
    rows: tuple[tuple[str, tuple[float | int | None, ...]], ...]
    row_label: str = "sequence"
    title: str = ""
    notes: tuple[str, ...] = ()


def _column(key: str, group: str = "") -> Column:
    label, digits = _LABELS.get(key, (key, 3))
    return Column(key, group, label, digits)


def average_summaries(summaries: list[dict]) -> dict:
    """The mean over sequences of each of the four figures (results.json's "average")."""
    return {k: float(np.mean([s[k] for s in summaries])) for k in SUMMARY_KEYS}


# ------------------------------------------------------------------------------ building tables
def run_names(results: list[dict]) -> list[str]:
    """A column-group name per run: its model, with the run folder's name added where two runs
    share a model (``posenet (run-a)``), and a counter if even that is not unique."""
    models = [str(r.get("model", "?")) for r in results]
    names = []
    for r, model in zip(results, models):
        if models.count(model) > 1:
            folder = Path(str(r.get("run", ""))).name or "?"
            model = f"{model} ({folder})"
        names.append(model)
    seen: dict[str, int] = {}
    unique = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        unique.append(name if names.count(name) == 1 else f"{name} #{seen[name]}")
    return unique


def compare_runs(results: list[dict], *, keys: tuple[str, ...] = SUMMARY_KEYS) -> Table:
    """The paper's multi-model table from several results.json dicts: rows = the union of the
    runs' sequences (first-seen order) + "Average", columns = ``keys`` for each run, the runs
    named by :func:`run_names`. A run that lacks a sequence has None there; each run's
    "Average" is its own (over its sequences), as in results.json."""
    if not results:
        raise ValueError("no results to compare")
    names = run_names(results)
    columns = tuple(_column(k, name) for name in names for k in keys)
    order: list[str] = []
    for r in results:
        for s in r["sequences"]:
            if s["name"] not in order:
                order.append(s["name"])
    rows = []
    for seq in order:
        values: list = []
        for r in results:
            entry = next((s for s in r["sequences"] if s["name"] == seq), None)
            values += [None if entry is None else entry.get(k) for k in keys]
        rows.append((seq, tuple(values)))
    rows.append((AVERAGE_ROW, tuple(r["average"].get(k) for r in results for k in keys)))
    return Table(columns, tuple(rows), title="median and mean pose errors on the test split")


def results_table(results: dict, *, floors: bool = False) -> Table:
    """One run's table: test-pose count, the four figures and, for Monte-Carlo models, the mean
    predicted spread; rows = sequences + "Average". With ``floors``, the rows of each floor follow
    (``"<sequence>: <floor label>"``, the same columns), when the results have floors."""
    keys = ["num_test", *SUMMARY_KEYS]
    for extra in ("mean_position_std_m", "mean_orientation_std_deg"):
        if any(extra in s for s in results["sequences"]):
            keys.append(extra)
    rows = _summary_rows(results, keys, "")
    if floors:
        for floor in floor_names(results["floors"]) if results.get("floors") else ():
            rows += _summary_rows(results["floors"][floor], keys, f": {FLOOR_LABELS[floor]}")
    title = f"{results.get('model', '?')} on the {results.get('split', '?')} split's test windows"
    return Table(tuple(_column(k) for k in keys), tuple(rows), title=title)


def _summary_rows(entry: dict, keys, suffix: str) -> list:
    """Rows (sequences + "Average") of a results.json-like ``entry`` ({"sequences", "average"})."""
    rows = [(s["name"] + suffix, tuple(s.get(k) for k in keys)) for s in entry["sequences"]]
    average = dict(entry["average"])
    average.setdefault("num_test", sum(int(s["num_test"]) for s in entry["sequences"]))
    rows.append((AVERAGE_ROW + suffix, tuple(average.get(k) for k in keys)))
    return rows


def floors_table(results: list[dict]) -> Table | None:
    """The models beside their floors on the same test windows: for each sequence (then
    "Average") a row per run (named by :func:`run_names`) and a row per floor, columns the four
    figures and, on the oracle's rows, the ratios oracle / mean pose of the median errors. Runs
    whose floors are equal (fitted on the same windows) share one set of floor rows; otherwise
    each set is named after its run. The notes say what the floors were fitted on and carry the
    results' notes (an extrapolation split). None when no run has floors."""
    names = run_names(results)
    sets: list[tuple[str, dict]] = []
    for name, r in zip(names, results):
        if r.get("floors") and not any(r["floors"] == other["floors"] for _, other in sets):
            sets.append((name, r))
    if not sets:
        return None
    keys = (*SUMMARY_KEYS, *RATIO_KEYS)
    order: list[str] = []
    for r in results:
        order += [s["name"] for s in r["sequences"] if s["name"] not in order]
    rows = []
    for seq in [*order, AVERAGE_ROW]:
        for name, r in zip(names, results):
            entry = _sequence_entry(r, seq)
            if entry is not None:
                rows.append((f"{seq}: {name}", tuple(entry.get(k) for k in SUMMARY_KEYS) + (None, None)))
        for set_name, r in sets:
            for floor in floor_names(r["floors"]):
                entry = _sequence_entry(r["floors"][floor], seq)
                if entry is None:
                    continue
                ratios = _sequence_entry(r["solvability"], seq) if floor == ORACLE_FLOOR else None
                label = FLOOR_LABELS[floor] + (f", {set_name}'s" if len(sets) > 1 else "")
                rows.append((f"{seq}: {label}", tuple(entry.get(k) for k in SUMMARY_KEYS)
                             + tuple(None if ratios is None else ratios.get(k) for k in RATIO_KEYS)))
    notes = []
    for set_name, r in sets:
        prefix = f"{set_name}: " if len(sets) > 1 else ""
        notes += [prefix + r["solvability"]["fitted_on"], *(prefix + n for n in r.get("notes", []))]
    for name, r in zip(names, results):
        average = (r.get("solvability") or {}).get("average") or {}
        if any(average.get(k) is not None for k in GAP_KEYS):
            mean_pose = (r.get("floors") or {}).get("mean pose", {}).get("average")
            notes.append(gap_closed_sentence(name, average, mean_pose) + " (average median errors; 100 % would match "
                         "the oracle, 0 % the mean pose, below 0 worse than the mean pose)")
    notes.append("the oracle reads the test labels: it is no method, it says how solvable the split is "
                 "(oracle/mean: its median errors over the mean pose's)")
    return Table(tuple(_column(k) for k in keys), tuple(rows), row_label="sequence: method",
                 title="the models beside the floors, on the same test windows", notes=tuple(notes))


def _sequence_entry(entry: dict, name: str) -> dict | None:
    """The per-sequence dict called ``name`` of ``entry``'s "sequences", or its "average"."""
    if name == AVERAGE_ROW:
        return entry.get("average")
    return next((s for s in entry["sequences"] if s["name"] == name), None)


def robustness_table(results: dict) -> Table:
    """Median errors vs the fraction of each window's events used (the paper's Fig. 6 as
    numbers): rows = fractions, columns = (position, orientation) medians per sequence and on
    average."""
    entries = results.get("robustness") or []
    names = [s["name"] for s in results["sequences"]]
    keys = MEDIAN_KEYS
    groups = names + [AVERAGE_ROW] if len(names) > 1 else names
    columns = tuple(_column(k, name) for name in groups for k in keys)
    rows = []
    for e in entries:
        by_name = {s["name"]: s for s in e["sequences"]}
        values = [by_name.get(n, {}).get(k) for n in names for k in keys]
        if len(names) > 1:
            values += [e["average"].get(k) for k in keys]
        rows.append((f"{100 * e['fraction']:.0f} %", tuple(values)))
    return Table(columns, tuple(rows), row_label="events used",
                 title="median errors when only the last part of each window's events is used")


# ---------------------------------------------------------------------------------- formatting
def _cell(value, digits: int | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if digits is None:
        return str(int(value))
    return f"{float(value):.{digits}f}"


def _grouped(table: Table) -> bool:
    return any(c.group for c in table.columns)


def format_text(table: Table) -> str:
    """A fixed-width table; run names on a first header line above their columns."""
    header = [table.row_label] + [c.label or c.key for c in table.columns]
    body = [[name] + [_cell(v, c.digits) for v, c in zip(values, table.columns)] for name, values in table.rows]
    widths = [max(len(row[i]) for row in [header, *body]) for i in range(len(header))]
    lines = []
    if _grouped(table):
        # widen each group's span so that its name fits above its columns
        spans: list[tuple[str, list[int]]] = []
        for i, c in enumerate(table.columns, start=1):
            if spans and spans[-1][0] == c.group:
                spans[-1][1].append(i)
            else:
                spans.append((c.group, [i]))
        for group, idx in spans:
            span_width = sum(widths[i] for i in idx) + 2 * (len(idx) - 1)
            if len(group) > span_width:
                widths[idx[-1]] += len(group) - span_width
        parts = [" " * widths[0]]
        for group, idx in spans:
            span_width = sum(widths[i] for i in idx) + 2 * (len(idx) - 1)
            parts.append(group.ljust(span_width))
        lines.append("  ".join(parts).rstrip())
    lines.append("  ".join([header[0].ljust(widths[0])] + [h.rjust(w) for h, w in zip(header[1:], widths[1:])]))
    for row in body:
        lines.append("  ".join([row[0].ljust(widths[0])] + [v.rjust(w) for v, w in zip(row[1:], widths[1:])]))
    lines += [f"note: {note}" for note in table.notes]
    return "\n".join(lines)


def format_markdown(table: Table) -> str:
    """A GitHub markdown table (the run's name prefixed to each of its column headers)."""
    header = [table.row_label] + [f"{c.group} {c.label}".strip() for c in table.columns]
    lines = []
    if table.title:
        lines += [f"**{table.title}**", ""]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "|".join([":---"] + ["---:"] * len(table.columns)) + "|")
    for name, values in table.rows:
        cells = [name] + [_cell(v, c.digits) for v, c in zip(values, table.columns)]
        lines.append("| " + " | ".join(cells) + " |")
    if table.notes:
        lines += [""] + [f"- {note}" for note in table.notes]
    return "\n".join(lines) + "\n"


def format_csv(table: Table) -> str:
    """CSV with machine headers (``key`` or ``group/key``) and full-precision numbers."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([table.row_label] + [f"{c.group}/{c.key}" if c.group else c.key for c in table.columns])
    for name, values in table.rows:
        writer.writerow([name] + ["" if v is None else repr(v) if isinstance(v, float) else v for v in values])
    return buf.getvalue()


#: the columns of table.csv, tidy (long format): one row per method, sequence and figure
TIDY_COLUMNS = ("method", "kind", "sequence", "figure", "value")
#: the columns of robustness.csv: one row per method, sequence, fraction of events and figure
ROBUSTNESS_COLUMNS = ("method", "sequence", "fraction", "figure", "value")
_TIDY_FIGURES = ("num_test", *SUMMARY_KEYS, "mean_position_std_m", "mean_orientation_std_deg")


def _entries(entry: dict) -> list[dict]:
    """A results-like entry's sequences, then its average as sequence "average"."""
    average = {"num_test": sum(int(s.get("num_test", 0)) for s in entry["sequences"]), **entry.get("average", {})}
    return [*entry["sequences"], {**average, "name": "average"}]


def tidy_results(results: dict) -> list[tuple]:
    """table.csv's rows (:data:`TIDY_COLUMNS`): the model's figures per sequence and on average
    (kind "model"), each floor's (kind "floor", the oracle "oracle"), and the solvability ratios
    (oracle / mean pose of the test part and of the validation part, and the camera's median
    speed on each, on the oracle's rows).

    >>> tidy_results({"model": "m", "sequences": [{"name": "a", "num_test": 2, "median_position_m": 0.5}],
    ...               "average": {"median_position_m": 0.5}})[:2]
    [('m', 'model', 'a', 'num_test', 2), ('m', 'model', 'a', 'median_position_m', 0.5)]
    """
    rows = []

    def add(method: str, kind: str, entry: dict, figures=_TIDY_FIGURES) -> None:
        for s in _entries(entry):
            rows.extend((method, kind, s["name"], k, s[k]) for k in figures if s.get(k) is not None)

    add(results.get("model", "model"), "model", results)
    for floor in floor_names(results["floors"]) if results.get("floors") else ():
        add(floor, "oracle" if floor == ORACLE_FLOOR else "floor", results["floors"][floor])
    solvability = results.get("solvability") or {}
    ratios = (*RATIO_KEYS, *(f"validation_{k}" for k in RATIO_KEYS),
              *(f"{part}_{k}" for part in ("validation", "test") for k in SPEED_KEYS))
    if solvability.get("sequences"):
        add(ORACLE_FLOOR, "oracle", {"sequences": solvability["sequences"], "average": solvability.get("average", {})},
            figures=ratios)
    return rows


def tidy_robustness(results: dict) -> list[tuple]:
    """robustness.csv's rows (:data:`ROBUSTNESS_COLUMNS`): the model's figures per sequence and on
    average at each fraction of each window's events."""
    model = results.get("model", "model")
    rows = []
    for e in results.get("robustness") or []:
        for s in _entries(e):
            rows.extend((model, s["name"], float(e["fraction"]), k, s[k]) for k in SUMMARY_KEYS if s.get(k) is not None)
    return rows


def format_tidy_csv(columns: tuple[str, ...], rows: list[tuple]) -> str:
    """CSV of ``rows`` under ``columns``, numbers at full precision."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v for v in row])
    return buf.getvalue()


# ------------------------------------------------------------------------------------- writing
def write_table(table: Table, *, markdown: str | os.PathLike | None = None,
                csv_path: str | os.PathLike | None = None, more: tuple[Table | None, ...] = ()) -> list[Path]:
    """Write ``table`` atomically as markdown and/or CSV; the tables in ``more`` (None skipped)
    follow it in the markdown only. Returns the paths written."""
    written = []
    if markdown is not None:
        text = "\n".join(format_markdown(t) for t in (table, *more) if t is not None)
        written.append(atomic_write_text(markdown, text))
    if csv_path is not None:
        written.append(atomic_write_text(csv_path, format_csv(table)))
    return written


def write_comparison(results: list[dict], out: str | os.PathLike, *, force: bool = False) -> Path:
    """The side-by-side table of ``results`` (:func:`compare_runs`, the floors after it in the
    markdown) as ``out/comparison.md`` and ``out/comparison.csv``; the folder appears whole and
    one that holds anything already is an InputError unless ``force``, which replaces it whole
    (:func:`eventpose.atomic.atomic_folder`). Returns the markdown's path."""
    with atomic_folder(out, force=force) as tmp:
        write_table(compare_runs(results), markdown=tmp / "comparison.md", csv_path=tmp / "comparison.csv",
                    more=(floors_table(results),))
    return Path(out) / "comparison.md"


def write_json(obj, path: str | os.PathLike) -> Path:
    """``obj`` as indented JSON, atomically (NaN becomes null, so the file stays valid JSON)."""
    return atomic_write_text(path, json.dumps(_json_safe(obj), indent=2) + "\n")


def _json_safe(obj):
    if isinstance(obj, float):
        return None if math.isnan(obj) or math.isinf(obj) else obj
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj
