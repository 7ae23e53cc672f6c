"""The conventions of eventpose, defined once.

- Time is in seconds, float64.
- Pixel ``x`` is the column, ``y`` the row; images are ``(height, width)``, ``(180, 240)`` for
  the DAVIS240C that the Event Camera Dataset uses. A sensor's size inside the library is that
  same *shape* (height, width); files and the command line say *size* (width, height), and
  :func:`size_to_shape` / :func:`shape_to_size` convert at that edge.
- Polarity is int8 in {-1, +1}.
- A pose is a position (x, y, z) in metres plus a unit quaternion (qx, qy, qz, qw), scalar last
  as in the dataset's groundtruth.txt and scipy; canonical form has qw >= 0 (see
  :func:`eventpose.geometry.canonicalize_quaternion`).

Events are held column-wise (one contiguous array per field) rather than as a structured array:
every downstream stage (windowing, rendering, caching as memory-mapped ``.npy``) works on one
field at a time, and a window is a ``(start, stop)`` index pair into these columns, never a copy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

DEFAULT_WIDTH = 240
DEFAULT_HEIGHT = 180



def size_to_shape(size: tuple[int, int]) -> tuple[int, int]:
    """A sensor's (height, width) from its (width, height), the order files and the CLI use.

    >>> size_to_shape((240, 180))
    (180, 240)
    """
    width, height = size
    return (int(height), int(width))


def shape_to_size(shape: tuple[int, int]) -> tuple[int, int]:
    """A sensor's (width, height), for a file, a reader's ``sensor_size`` or a message, from its
    (height, width) shape.

    >>> shape_to_size((180, 240))
    (240, 180)
    """
    height, width = shape
    return (int(width), int(height))


#: dtypes of the event columns
T_DTYPE = np.float64
XY_DTYPE = np.uint16
P_DTYPE = np.int8


@dataclass(frozen=True, eq=False)
class EventArray:
    """Events as columns: ``t`` (N,) float64 s, ``x`` (N,) uint16 column, ``y`` (N,) uint16 row,
    ``p`` (N,) int8 polarity in {-1, +1}. Columns may be memory-mapped; nothing here copies them.

    >>> ev = EventArray.from_columns([0.1, 0.2], [3, 4], [5, 6], [1, -1])
    >>> len(ev), ev.p.dtype.name
    (2, 'int8')
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in ("x", "y", "p"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"event column {name} has {len(getattr(self, name))} rows, t has {n}")
        for name, dtype in (("t", T_DTYPE), ("x", XY_DTYPE), ("y", XY_DTYPE), ("p", P_DTYPE)):
            if getattr(self, name).dtype != dtype:
                raise TypeError(f"event column {name} must be {np.dtype(dtype).name}, got {getattr(self, name).dtype}")

    @classmethod
    def from_columns(cls, t, x, y, p) -> "EventArray":
        """Build from any array-likes; polarity may be 0/1 or -1/+1 (0 becomes -1)."""
        p = np.asarray(p)
        p = np.where(p > 0, 1, -1).astype(P_DTYPE)
        return cls(
            np.ascontiguousarray(t, dtype=T_DTYPE),
            np.ascontiguousarray(x, dtype=XY_DTYPE),
            np.ascontiguousarray(y, dtype=XY_DTYPE),
            p,
        )

    @classmethod
    def empty(cls) -> "EventArray":
        return cls.from_columns(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))

    def __len__(self) -> int:
        return len(self.t)

    def slice(self, start: int, stop: int) -> "EventArray":
        """Events ``start:stop`` as views (no copy)."""
        return EventArray(self.t[start:stop], self.x[start:stop], self.y[start:stop], self.p[start:stop])


@dataclass(frozen=True, eq=False)
class PoseArray:
    """Timestamped camera poses in the mocap world frame.

    ``t`` (M,) float64 s; ``position`` (M, 3) float64 m; ``quaternion`` (M, 4) float64, unit,
    (qx, qy, qz, qw), canonical (qw >= 0) when it comes from the readers.
    """

    t: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray

    def __post_init__(self) -> None:
        m = len(self.t)
        if self.position.shape != (m, 3):
            raise ValueError(f"position must be ({m}, 3), got {self.position.shape}")
        if self.quaternion.shape != (m, 4):
            raise ValueError(f"quaternion must be ({m}, 4), got {self.quaternion.shape}")

    @classmethod
    def from_array(cls, t, pose7) -> "PoseArray":
        """From ``t`` (M,) and ``pose7`` (M, 7) = [px, py, pz, qx, qy, qz, qw]."""
        pose7 = np.asarray(pose7, dtype=np.float64).reshape(-1, 7)
        return cls(
            np.ascontiguousarray(t, dtype=np.float64),
            np.ascontiguousarray(pose7[:, :3]),
            np.ascontiguousarray(pose7[:, 3:]),
        )

    def as_array(self) -> np.ndarray:
        """(M, 7) float64: [px, py, pz, qx, qy, qz, qw]."""
        return np.concatenate([self.position, self.quaternion], axis=1)

    def __len__(self) -> int:
        return len(self.t)

    def take(self, index) -> "PoseArray":
        return PoseArray(self.t[index], self.position[index], self.quaternion[index])


@dataclass(frozen=True)
class Calibration:
    """Pinhole intrinsics in pixels and the dataset's distortion (k1, k2, p1, p2, k3)."""

    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def camera_matrix(self) -> np.ndarray:
        """(3, 3) float64 K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class Sequence:
    """One recording: events, optional ground truth and calibration, sensor size (width, height).

    ``path`` is where it was read from; ``groundtruth_path`` the separate file its poses came from
    (``--groundtruth``), None when they came with the recording; ``groundtruth_topic`` the pose
    topic asked of that file when it is a ROS bag (``--groundtruth-topic``), None for the bag
    readers' own choice."""

    name: str
    events: EventArray
    poses: PoseArray | None = None
    calibration: Calibration | None = None
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    path: Path | None = field(default=None)
    groundtruth_path: Path | None = field(default=None)
    groundtruth_topic: str | None = field(default=None)

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width)."""
        return (self.height, self.width)
