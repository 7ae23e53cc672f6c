"""From a sequence's windows to training samples: the torch Dataset and target normalisation.

Images are formed on the fly from the event columns and window offsets (a 100 M-event sequence
has about 12,000 windows; materialising them all as float32 costs gigabytes). For the paper's
representation the images of a dataset are kept as uint8 codes (1 byte a pixel) when they fit in
``max_cache_bytes``, so an epoch after the first costs no event processing at all.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from eventpose.data.augment import (
    Augmentation,
    SpeedAugmentation,
    augment_windows,
    draw_view_rotations,
    speed_windows,
)
from eventpose.data.representations import (
    codes_to_image,
    is_point_representation,
    num_channels,
    polarity_codes,
    represent,
    sample_size,
)
from eventpose.data.shards import ShardSpec, open_shard, shard_images
from eventpose.data.windows import Windows, select_fraction, window_labels
from eventpose.errors import InputError
from eventpose.geometry import canonicalize_quaternion, quaternion_multiply
from eventpose.types import PoseArray, Sequence


@dataclass(frozen=True)
class PoseNormalizer:
    """Position normalisation (p - mean) / std per axis, statistics from the training split only.
    The quaternion is left as it is (canonical, unit). ``identity()`` leaves positions in metres
    (the paper's loss)."""

    position_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_std: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @classmethod
    def identity(cls) -> "PoseNormalizer":
        return cls()

    @classmethod
    def fit(cls, poses: np.ndarray) -> "PoseNormalizer":
        """From training poses (N, 7); an axis with no spread keeps std 1."""
        poses = np.asarray(poses, dtype=np.float64)
        if len(poses) == 0:
            raise ValueError("cannot fit a normaliser on no poses")
        mean = poses[:, :3].mean(axis=0)
        std = poses[:, :3].std(axis=0)
        std = np.where(std > 1e-9, std, 1.0)
        return cls(tuple(map(float, mean)), tuple(map(float, std)))

    def normalize(self, poses: np.ndarray) -> np.ndarray:
        """(N, 7) poses in metres -> (N, 7) with normalised positions."""
        out = np.array(poses, dtype=np.float64, copy=True)
        out[..., :3] = (out[..., :3] - np.asarray(self.position_mean)) / np.asarray(self.position_std)
        return out

    def denormalize(self, poses: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`normalize`."""
        out = np.array(poses, dtype=np.float64, copy=True)
        out[..., :3] = out[..., :3] * np.asarray(self.position_std) + np.asarray(self.position_mean)
        return out

    def to_dict(self) -> dict:
        return {"position_mean": list(self.position_mean), "position_std": list(self.position_std)}

    @classmethod
    def from_dict(cls, d: dict) -> "PoseNormalizer":
        return cls(tuple(d["position_mean"]), tuple(d["position_std"]))


def resize_nearest(images: torch.Tensor, size: tuple[int, int] | None) -> torch.Tensor:
    """(B, C, H, W) -> (B, C, *size) by nearest neighbour, so values stay in the input's set.
    Point sets (B, C, N) are not images: they pass unchanged."""
    if size is None or images.dim() != 4 or tuple(images.shape[-2:]) == tuple(size):
        return images
    return F.interpolate(images, size=tuple(size), mode="nearest")


def model_input(images: torch.Tensor, input_size: tuple[int, int] | None, channels: int) -> torch.Tensor:
    """Event images (B, C, H, W) as a model takes them: resized nearest-neighbour to
    ``input_size`` (H', W') (:func:`resize_nearest`) and a one-channel image replicated to
    ``channels`` -> (B, channels, H', W'), contiguous. What training, evaluation and the
    torch predictor all do to an image. Point sets (B, C, N) pass unchanged."""
    if images.dim() != 4:
        return images
    x = resize_nearest(images, input_size)
    if x.shape[1] != channels:
        x = x.expand(-1, channels, -1, -1).contiguous()
    return x


class EventWindowDataset(torch.utils.data.Dataset):
    """Samples (image (C, H, W) float32, pose (7,) float32) for chosen windows of one sequence.

    ``indices`` pick windows of ``windows``; the pose is the window's label (canonical
    quaternion; positions normalised by ``normalizer``). ``fraction`` keeps the last fraction of
    each window's events (robustness study). ``input_size`` (H, W) resizes by nearest
    neighbour; ``channels`` replicates a one-channel representation (e.g. 3 for an RGB-shaped
    network). ``augmentation`` (:class:`~eventpose.data.augment.Augmentation`) applies to
    :meth:`images` called with a generator (training); the labels never change, except under the
    view rotation (``rotate_deg``), whose labels :meth:`samples` turns with the images. ``speed``
    (:class:`~eventpose.data.augment.SpeedAugmentation`) likewise, first: each window's events are
    drawn afresh from the whole stream (a time window's from a span s times its own, so the
    longer span is always at hand; ``fraction`` then keeps the last fraction of them), then the
    other augmentations apply to those. An augmented dataset never reads a shard for training.
    ``shard`` is the path of a prepared shard of all of ``windows`` for this representation and
    fraction (:func:`eventpose.data.shards.prepare_shards`): images without augmentation are then
    read from it, memory-mapped (opened in each process that reads it, never pickled), instead
    of being formed from the events.
    ``__getitems__`` builds a whole batch at once (the DataLoader uses it).

    A point representation (``"points"``: samples (C, N)) is neither resized nor replicated:
    the model's ``input_size`` must be ``(N,)``, the representation's ``num_points``. Called
    with a generator (training), its windows are drawn afresh each time (the representation's
    ``seed`` option drawn from ``rng``), so every epoch sees other events of a window; without
    one (validation, evaluation) the draw is the representation's fixed one.
    """

    def __init__(
        self,
        sequence: Sequence,
        windows: Windows,
        indices: np.ndarray | None = None,
        *,
        representation: str = "polarity",
        representation_options: dict | None = None,
        fraction: float = 1.0,
        input_size: tuple[int, int] | None = None,
        normalizer: PoseNormalizer | None = None,
        channels: int | None = None,
        max_cache_bytes: int = 1 << 30,
        augmentation: Augmentation | None = None,
        shard: str | os.PathLike | None = None,
        speed: SpeedAugmentation | None = None,
    ) -> None:
        self.sequence = sequence
        self.num_all_windows = len(windows)
        self.indices = np.arange(len(windows), dtype=np.int64) if indices is None else np.asarray(indices, dtype=np.int64)
        self.fraction = float(fraction)
        self._whole_windows = windows.take(self.indices)
        self.windows = select_fraction(self._whole_windows, fraction)
        self.representation = representation
        self.representation_options = dict(representation_options or {})
        self.input_size = None if input_size is None else tuple(input_size)
        self.normalizer = normalizer or PoseNormalizer.identity()
        self.augmentation = augmentation if augmentation is not None and augmentation.active else None
        self.speed = speed if speed is not None and speed.active else None
        if self.augmentation is not None and self.augmentation.rotate_deg > 0 and sequence.calibration is None:
            raise InputError("data.augment.rotate_deg turns the camera's view, which needs the recording's "
                             "calibration, and this one has none: put its calib.txt (fx fy cx cy k1 k2 p1 p2 k3) "
                             "beside the events, or train without the rotation (data.augment.rotate_deg=0)",
                             path=sequence.path or sequence.name, value=self.augmentation.rotate_deg)
        self.base_channels = num_channels(representation, **self.representation_options)
        self.channels = self.base_channels if channels is None else int(channels)
        self.points = is_point_representation(representation)
        if self.channels != self.base_channels and (self.base_channels != 1 or self.points):
            raise InputError(f"{representation} has {self.base_channels} channels; cannot make {self.channels}")
        sample = sample_size(representation, sequence.shape, **self.representation_options)
        if self.input_size is not None and self.points != (len(self.input_size) == 1):
            what = "point sets (data.representation = \"points\")" if len(self.input_size) == 1 else "event images"
            raise InputError(f"the model reads {what}; representation {representation!r} gives samples of shape {sample}")
        if self.points and self.input_size is not None and self.input_size != sample:
            raise InputError(f"the model reads {self.input_size[0]} points a window; representation {representation!r} "
                             f"gives {sample[0]} (data.representation_options num_points)")
        if sequence.poses is None:
            self.poses = np.full((len(self.windows), 7), np.nan)
            self.t = self.windows.t_end.copy()
        else:
            labels: PoseArray = window_labels(self.windows, sequence.poses)
            self.poses = labels.as_array()
            self.t = labels.t
        self._targets = torch.from_numpy(self.normalizer.normalize(self.poses).astype(np.float32))
        self._codes = None
        self.shard = None if shard is None else Path(shard)
        self._shard_spec = ShardSpec(representation, self.representation_options, fraction)
        self._store = None
        size = len(self.windows) * sequence.height * sequence.width
        if self.shard is not None:
            self._shard_store()  # fails here, not in a worker, when it does not fit
        elif representation == "polarity" and size <= max_cache_bytes:
            self._codes = torch.from_numpy(polarity_codes(sequence.events, self.windows, sequence.shape))

    def __len__(self) -> int:
        return len(self.windows)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_store"] = None  # a worker maps the shard itself
        return state

    def _shard_store(self) -> np.ndarray:
        if self._store is None:
            self._store = open_shard(self.shard, self.num_all_windows, spec=self._shard_spec, shape=self.sequence.shape)
        return self._store

    def samples(self, positions, rng: np.random.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(images, targets)`` of dataset positions ``positions``: :meth:`images` and
        :meth:`targets`, and with ``rng`` and the view rotation (``rotate_deg``) both turned by the
        same rotations drawn from ``rng`` (the label's orientation R dR, its position kept)."""
        positions = np.asarray(positions, dtype=np.int64).reshape(-1)
        rotations = None
        if rng is not None and self.augmentation is not None and self.augmentation.rotate_deg > 0:
            rotations = draw_view_rotations(len(positions), self.augmentation.rotate_deg, rng)
        x = self.images(positions, rng, rotations=rotations)
        y = self.targets(positions)
        if rotations is not None:
            turned = canonicalize_quaternion(quaternion_multiply(self.poses[positions, 3:], rotations))
            y = y.clone()
            y[:, 3:] = torch.from_numpy(turned.astype(np.float32))
        return x, y

    def images(self, positions, rng: np.random.Generator | None = None, *,
               rotations: np.ndarray | None = None) -> torch.Tensor:
        """(B, C, H', W') float32 images (point sets: (B, C, N)) of dataset positions ``positions``;
        with ``rng`` and an augmentation, of the augmented events drawn from ``rng`` (``rotations``
        (B, 4): the view rotations of :meth:`samples`, which needs them for the labels)."""
        positions = np.asarray(positions, dtype=np.int64).reshape(-1)
        options = self.representation_options
        if rng is not None and self.points:
            options = {**options, "seed": int(rng.integers(2**62))}
        if rng is not None and (self.augmentation is not None or self.speed is not None):
            events, windows = self.sequence.events, self.windows.take(positions)
            if self.speed is not None:
                events, windows = speed_windows(events, self._whole_windows.take(positions),
                                                self.speed.draw(len(positions), rng), window=self.speed.window)
                windows = select_fraction(windows, self.fraction)
            if self.augmentation is not None:
                events, windows = augment_windows(events, windows, self.sequence.shape, self.augmentation, rng,
                                                  rotations=rotations, calibration=self.sequence.calibration)
            x = represent(self.representation, events, windows, self.sequence.shape, **options)
        elif self.shard is not None and not (rng is not None and self.points):  # training redraws point sets
            x = shard_images(self._shard_store(), self.indices[positions])
        elif self._codes is not None:
            x = codes_to_image(self._codes[torch.from_numpy(positions)].numpy())[:, None]
        else:
            x = represent(self.representation, self.sequence.events, self.windows.take(positions),
                          self.sequence.shape, **options)
        return model_input(torch.from_numpy(np.ascontiguousarray(x)), self.input_size, self.channels)

    def targets(self, positions) -> torch.Tensor:
        """(B, 7) float32 normalised targets."""
        return self._targets[torch.as_tensor(np.asarray(positions, dtype=np.int64).reshape(-1))]

    def __getitem__(self, i: int):
        return self.images([i])[0], self._targets[i]

    def __getitems__(self, positions):
        x, y = self.images(positions), self.targets(positions)
        return list(zip(x, y))
