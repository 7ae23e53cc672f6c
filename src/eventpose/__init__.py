"""eventpose: 6-DoF pose relocalization for event cameras.

The conventions (seconds, (height, width), qx qy qz qw with qw >= 0, polarity +-1) live in
:mod:`eventpose.types`; I/O converts to them at the edge. Importing this package is cheap: torch
is only imported by the modules that need it (data, models, train, evaluate, stream, export).
"""

__version__ = "0.1.0"

from eventpose.errors import InputError
from eventpose.types import (
    DEFAULT_HEIGHT,
    DEFAULT_WIDTH,
    Calibration,
    EventArray,
    PoseArray,
    Sequence,
)

__all__ = [
    "__version__",
    "InputError",
    "Calibration",
    "EventArray",
    "PoseArray",
    "Sequence",
    "DEFAULT_WIDTH",
    "DEFAULT_HEIGHT",
]
