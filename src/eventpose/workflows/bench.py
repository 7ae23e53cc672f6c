"""`eventpose bench`: the benchmarks live in the source checkout's ``benchmarks/`` (they are not
part of the installed package); this finds that checkout and hands over to it."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from types import ModuleType

import eventpose
from eventpose.errors import InputError


def source_checkout() -> Path | None:
    """The source checkout holding ``benchmarks/``: the checkout an editable install points
    into, else the current folder or one above it, when it is eventpose's (its pyproject.toml
    names eventpose); None when there is none."""
    candidates = [Path(eventpose.__file__).resolve().parents[2], Path.cwd(), *Path.cwd().parents]
    for root in candidates:
        pyproject = root / "pyproject.toml"
        if ((root / "benchmarks" / "__init__.py").is_file() and pyproject.is_file()
                and 'name = "eventpose"' in pyproject.read_text(errors="replace")):
            return root
    return None


def benchmarks_main(root: Path | None = None) -> ModuleType:
    """The checkout's ``benchmarks.__main__`` (its ``add_arguments`` and ``run_from_args``), the
    checkout put first on ``sys.path``. InputError when there is no checkout."""
    root = source_checkout() if root is None else root
    if root is None:
        raise InputError("'eventpose bench' runs from a source checkout of eventpose: no benchmarks/ here, "
                         "above, or beside the installed package (clone the repository and run it there)",
                         path=Path.cwd())
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return importlib.import_module("benchmarks.__main__")
