"""Progress bars for long loops: one look for every bar (tqdm, on stderr, fitted to the terminal).

A long loop asks for a bar with :func:`progress_bar` and calls ``update(n)`` and ``close()``;
when progress is off it gets None, so ``if bar is not None`` is the only branch a loop needs and
tqdm is imported only when a bar is shown.

>>> progress_bar(10, unit="batch", enabled=False) is None
True
"""

from __future__ import annotations

import sys


def progress_bar(total: float | None, *, unit: str, desc: str | None = None, enabled: bool = True,
                 unit_scale: bool = False, leave: bool = False, **options):
    """A tqdm bar counting ``total`` ``unit`` (None: unknown, a counter) on stderr, labelled
    ``desc``; None when not ``enabled``. ``unit_scale`` writes large counts as 1.2M (bytes are
    scaled by 1024); ``leave`` keeps the finished bar on screen; ``options`` go to tqdm as they are
    (``bar_format``, ...)."""
    if not enabled:
        return None
    from tqdm.auto import tqdm

    if unit_scale and unit == "B":
        options.setdefault("unit_divisor", 1024)
    return tqdm(total=total, unit=unit, desc=desc, unit_scale=unit_scale, leave=leave, dynamic_ncols=True,
                file=sys.stderr, **options)
