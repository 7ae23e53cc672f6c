"""The one exception type for bad input, carrying the file, the line and the value."""

from __future__ import annotations

import os


class InputError(ValueError):
    """Bad input: names the file, the 1-based line (when known) and the offending value.

    ``str(err)`` reads ``FILE:LINE: what is wrong (the value)``, the form the CLI prints after
    ``eventpose: error:``.

    >>> str(InputError("polarity must be 0/1 or -1/+1", path="events.txt", line=7, value="2"))
    'events.txt:7: polarity must be 0/1 or -1/+1 (2)'
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | os.PathLike | None = None,
        line: int | None = None,
        value: object = None,
    ) -> None:
        self.message = message
        self.path = None if path is None else os.fspath(path)
        self.line = line
        self.value = value
        super().__init__(self._format())

    def _format(self) -> str:
        where = ""
        if self.path is not None:
            where = self.path if self.line is None else f"{self.path}:{self.line}"
            where += ": "
        what = self.message
        if self.value is not None:
            what += f" ({self.value})"
        return where + what
