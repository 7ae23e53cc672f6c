"""The one exception type for bad input, carrying the file, the line and the value; and the one
message for an optional dependency that is not installed (:func:`require_extra`)."""

from __future__ import annotations

import importlib
import os
from types import ModuleType


class InputError(ValueError):
    """Bad input: names the file, the 1-based line (when known) and the offending value.

    ``str(err)`` reads ``FILE:LINE: what is wrong (the value)``, the form the CLI prints after
    ``eventpose: error:``.

    >>> str(InputError("polarity must be 0/1 or -1/+1", path="events.txt", line=7, value="2"))
    'events.txt:7: polarity must be 0/1 or -1/+1 (2)'

    The text is always one printable line: non-printable characters (raw bytes of a binary file
    read as text, newlines) are escaped, and a value is cut to :data:`MAX_VALUE_CHARS`.

    >>> print(InputError("t is not a number", path="x.txt", line=1, value="PK\\x03\\x04\\x00"))
    x.txt:1: t is not a number (PK\\x03\\x04\\x00)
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
            value = printable(str(plain(self.value)))
            if len(value) > MAX_VALUE_CHARS:
                value = value[: MAX_VALUE_CHARS - 3] + "..."
            what += f" ({value})"
        return printable(where + what)


#: the longest value an error message quotes
MAX_VALUE_CHARS = 120


def plain(value: object) -> object:
    """``value`` with numpy's scalars made Python's, inside tuples, lists and dicts too, so that a
    message quotes ``0.0218``, not ``np.float64(0.0218)`` (numpy 2's repr, which a container's
    str uses).

    >>> import numpy as np
    >>> str(plain((np.float64(0.0218), [np.int64(3)], {"k": np.bool_(True)})))
    "(0.0218, [3], {'k': True})"
    """
    if isinstance(value, (tuple, list)):
        return type(value)(plain(v) for v in value)
    if isinstance(value, dict):
        return {plain(k): plain(v) for k, v in value.items()}
    item = getattr(value, "item", None)
    if item is not None and type(value).__module__ == "numpy" and getattr(value, "ndim", None) == 0:
        return item()
    return value


def printable(text: str) -> str:
    """``text`` with every non-printable character escaped (``\\x03``, ``\\n``, ``\\ufffe``).

    >>> print(printable("a\\tb\\x00"))
    a\\tb\\x00
    """
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


def one_line(err: BaseException) -> str:
    """What ``err`` says, on one line (white space folded), for a message quoting it; its type's
    name when it says nothing.

    >>> one_line(OSError("bad\\n  header"))
    'bad header'
    """
    return " ".join(str(err).split()) or type(err).__name__


class MissingExtraError(InputError, ImportError):
    """An optional dependency missing: one line naming the feature, the module and the extra
    that installs it (``pip install 'eventpose[EXTRA]'``). An InputError, so the CLI prints the
    line and exits 2, and an ImportError, so ``except ImportError`` still catches it; ``name`` is
    the module, ``extra`` the extra."""

    def __init__(self, feature: str, module: str, extra: str, *, path: str | os.PathLike | None = None,
                 reason: str | None = None) -> None:
        self.feature, self.extra = feature, extra
        state = "not installed" if reason is None else "which fails to import"
        super().__init__(f"{feature} needs {module} ({state}): pip install 'eventpose[{extra}]'",
                         path=path, value=reason)
        self.name = module


def require_extra(module: str, extra: str, feature: str, *, path: str | os.PathLike | None = None) -> ModuleType:
    """The module ``module`` (``"onnxruntime"``, ``"matplotlib.figure"``), imported; where it
    cannot be, a :class:`MissingExtraError` saying that ``feature`` needs its package and that
    ``pip install 'eventpose[extra]'`` installs it (with ``path``, the file being read, in front;
    the import's own error in brackets when the module is there but fails to import).

    >>> import sys
    >>> sys.modules["some_optional"] = None  # what an absent package looks like to an import
    >>> require_extra("some_optional", "onnx", "ONNX export")
    Traceback (most recent call last):
    ...
    eventpose.errors.MissingExtraError: ONNX export needs some_optional (not installed): pip install 'eventpose[onnx]'
    >>> del sys.modules["some_optional"]
    """
    try:
        return importlib.import_module(module)
    except ImportError as err:
        absent = err.name is not None and (module == err.name or module.startswith(err.name + "."))
        raise MissingExtraError(feature, module.partition(".")[0], extra, path=path,
                                reason=None if absent else one_line(err)) from None
