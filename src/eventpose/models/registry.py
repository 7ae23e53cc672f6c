"""The model registry (timm style): ``@register_model`` on a builder, ``create_model(name, **kwargs)``.

A builder is a function whose keyword arguments are the model's whole configuration. The
registry binds the caller's keywords against the builder's signature, fills in the defaults and
stores the result, with the name, as ``model.model_args``; so a checkpoint that holds
``model.model_args`` rebuilds the same architecture with ``create_model(**ckpt.model_args)``.

Every registered model maps ``(B, C, H, W)`` float images to ``(B, 7)`` = [p (3, metres),
q (4, qx qy qz qw, not normalised)] and has an ``input_size`` attribute ``(H, W)``: the size the
data pipeline must resize its images to. A point model (``pep-compact``, ``pep-tiny``) maps
``(B, C, N)`` point sets instead and has ``input_size`` ``(N,)``: the points a window it reads.

>>> from eventpose.models import create_model
>>> model = create_model("splstm-compact", hidden_size=64)
>>> model.model_args["name"], model.model_args["hidden_size"], model.input_size
('splstm-compact', 64, (180, 240))
>>> rebuilt = create_model(**model.model_args)
"""

from __future__ import annotations

import inspect
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable

from torch import nn


@dataclass(frozen=True)
class ModelEntry:
    """A registered builder and its one-line description (the first line of its docstring)."""

    name: str
    builder: Callable[..., nn.Module]
    description: str


_REGISTRY: dict[str, ModelEntry] = {}


def register_model(name: str) -> Callable:
    """Decorator that registers a builder ``f(**kwargs) -> nn.Module`` under ``name``.

    Raises ValueError if ``name`` is taken. The builder's docstring's first line is the
    description that ``eventpose models`` prints.
    """

    def decorate(builder: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _REGISTRY:
            raise ValueError(f"model {name!r} is already registered")
        doc = inspect.getdoc(builder) or ""
        _REGISTRY[name] = ModelEntry(name, builder, doc.splitlines()[0] if doc else "")
        return builder

    return decorate


def register_variant(name: str, base: Callable[..., nn.Module], doc: str, **defaults) -> Callable[..., nn.Module]:
    """Register ``base`` again under ``name`` with other ``defaults`` (keywords of ``base``): one
    builder, so a change to it changes both; the variant's signature, which its ``model_args``
    record, is ``base``'s with those defaults, and ``doc`` its docstring (first line: the
    description). Raises ValueError for a keyword ``base`` does not take.
    """
    signature = inspect.signature(base)
    unknown = sorted(set(defaults) - set(signature.parameters))
    if unknown:
        raise ValueError(f"model {name!r}: {base.__name__} takes no {', '.join(unknown)}")

    def variant(**kwargs) -> nn.Module:
        return base(**kwargs)

    variant.__signature__ = signature.replace(parameters=[p.replace(default=defaults.get(p.name, p.default))
                                                          for p in signature.parameters.values()])
    variant.__name__ = variant.__qualname__ = name.replace("-", "_")
    variant.__doc__ = doc
    return register_model(name)(variant)


def list_models() -> list[str]:
    """Names of the registered models, sorted."""
    return sorted(_REGISTRY)


def get_model_entry(name: str) -> ModelEntry:
    """The registry entry for ``name``; ValueError listing the known names if there is none."""
    try:
        return _REGISTRY[name]
    except KeyError:
        known = ", ".join(list_models())
        raise ValueError(f"unknown model {name!r}; known models: {known}") from None


def resolve_model_args(name: str, **kwargs) -> dict:
    """``{"name": name, **every builder argument}``: the caller's keywords over the defaults.

    Raises ValueError for an unknown model or a keyword the builder does not take.
    ``input_size`` given as a list (from JSON or TOML) becomes a tuple.
    """
    entry = get_model_entry(name)
    signature = inspect.signature(entry.builder)
    try:
        bound = signature.bind(**kwargs)
    except TypeError as err:
        accepted = ", ".join(signature.parameters)
        raise ValueError(f"model {name!r}: {err}; it takes: {accepted}") from None
    bound.apply_defaults()
    args = dict(bound.arguments)
    if args.get("input_size") is not None:
        args["input_size"] = tuple(int(v) for v in args["input_size"])
    return {"name": name, **args}


def create_model(name: str, **kwargs) -> nn.Module:
    """Build the registered model ``name`` with ``kwargs`` over its defaults.

    The result carries ``model.model_args`` (a plain dict of ints, floats, strings, bools and
    tuples, safe for ``torch.load(weights_only=True)``), so ``create_model(**model.model_args)``
    rebuilds it.
    """
    args = resolve_model_args(name, **kwargs)
    builder_args = {k: v for k, v in args.items() if k != "name"}
    model = get_model_entry(name).builder(**builder_args)
    model.model_args = args
    return model


@contextmanager
def skipped_init():
    """Within it, ``torch.nn.init``'s in-place initialisers (``normal_``, ``kaiming_uniform_``, ...)
    return their tensor untouched: a model built inside has the right structure and parameter
    shapes, and uninitialised values (for counting, or for loading weights into at once)."""
    names = [n for n in dir(nn.init) if n.endswith("_") and not n.startswith("_") and callable(getattr(nn.init, n))]
    saved = {n: getattr(nn.init, n) for n in names}

    def untouched(tensor, *args, **kwargs):
        return tensor

    try:
        for n in names:
            setattr(nn.init, n, untouched)
        yield
    finally:
        for n, fn in saved.items():
            setattr(nn.init, n, fn)


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters (elements) of ``model``."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def describe_models() -> list[dict]:
    """One dict per registered model, by name: name, num_parameters, input_size [H, W] and
    description. Builds each model with its defaults on the meta device (no memory) with the
    weight initialisers skipped (:func:`skipped_init`: on meta they run torch's Python reference
    ops, whose first use imports torch._dynamo, seconds), so listing the 135 M-parameter VGG16
    model and the rest takes a fraction of a second after torch's import."""
    import torch

    rows = []
    for name in list_models():
        with torch.device("meta"), skipped_init():
            model = create_model(name)
        rows.append({
            "name": name,
            "num_parameters": count_parameters(model),
            "input_size": list(model.input_size),
            "description": get_model_entry(name).description,
        })
    return rows
