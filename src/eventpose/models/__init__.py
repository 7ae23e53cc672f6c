"""Pose regression models behind a registry: ``create_model(name, **kwargs)``, ``list_models()``.

Every model maps ``(B, C, H, W)`` float event images to ``(B, 7)`` = [p (3, m), q (4, qx qy qz
qw, unnormalised)] and has ``input_size`` (H, W) and ``model_args`` (rebuild with
``create_model(**model_args)``). Registered: ``splstm-vgg16`` (the paper), ``posenet``,
``bayesian-posenet`` (with :func:`predict_mc`), ``splstm-compact`` and ``posenet-compact``; and
the point models ``pep-compact`` and ``pep-tiny`` (:mod:`eventpose.models.points`), which map
``(B, C, N)`` point sets (the "points" representation) to ``(B, 7)`` and have ``input_size`` (N,);
and ``retrieval-compact`` (:mod:`eventpose.models.retrieval`), which answers from an index of the
training windows it holds as buffers (built after training).
"""

from eventpose.models import compact, points, posenet, retrieval, vgg  # noqa: F401  (registers the builders)
from eventpose.models.mc_dropout import (
    MCDropout,
    MCPrediction,
    predict_mc,
)
from eventpose.models.registry import (
    count_parameters,
    create_model,
    describe_models,
    get_model_entry,
    list_models,
    register_model,
    resolve_model_args,
)

__all__ = [
    "MCDropout",
    "MCPrediction",
    "count_parameters",
    "create_model",
    "describe_models",
    "get_model_entry",
    "list_models",
    "predict_mc",
    "register_model",
    "resolve_model_args",
]
