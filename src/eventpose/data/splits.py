"""Train / validation / test splits of a sequence's windows, as index arrays (numpy only).

- random: 70 % of the windows train, 30 % test, drawn at random with an explicit seed;
- novel: the first 70 % in time train, the last 30 % test.

The checkpoint is chosen on a validation part carved out of the training split, never on the
test split: for a random split a random part of it, for a novel split its last part in time
(the closest to the test conditions). What remains may then be thinned (:func:`thin_training`:
every K-th window, at most N) so that training cost does not grow with a recording's duration;
validation and test are never thinned, and the split's ``train`` holds the windows that train.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eventpose.errors import InputError

SPLIT_KINDS = ("random", "novel")
#: the Event Camera Dataset's sequences of the paper's random split (70 % / 30 % of the images
#: drawn at random), by their folder names
PAPER_RANDOM_SPLIT = ("shapes_rotation", "boxes_translation", "shapes_translation", "dynamic_6dof",
                      "hdr_poster", "poster_translation")
#: the sequences of the paper's novel split (first 70 % in time train, last 30 % test)
PAPER_NOVEL_SPLIT = ("shapes_rotation", "shapes_translation", "shapes_6dof")


@dataclass(frozen=True, eq=False)
class Split:
    """Indices (int64, sorted) into a sequence's windows: ``train`` the windows that train (after
    thinning), ``val`` those that choose the checkpoint, ``test`` the held-out ones.

    What made it: ``num_windows`` the sequence's window count (None in splits written before it
    was recorded: there train + val + test cover every window), ``seed`` the random split's seed,
    ``train_stride`` and ``max_train_images`` the thinning (:func:`thin_training`).
    """

    kind: str
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    num_windows: int | None = None
    seed: int | None = None
    train_stride: int = 1
    max_train_images: int | None = None

    def to_dict(self) -> dict:
        return {"kind": self.kind, "train": self.train.tolist(), "val": self.val.tolist(), "test": self.test.tolist(),
                "num_windows": self.num_windows, "seed": self.seed, "train_stride": self.train_stride,
                "max_train_images": self.max_train_images}

    @classmethod
    def from_dict(cls, d: dict) -> "Split":
        """The inverse of :meth:`to_dict`; a dict from before the thinning options reads as unthinned."""
        return cls(d["kind"], *(np.asarray(d[k], dtype=np.int64) for k in ("train", "val", "test")),
                   num_windows=d.get("num_windows"), seed=d.get("seed"), train_stride=int(d.get("train_stride", 1)),
                   max_train_images=d.get("max_train_images"))


def random_split(num: int, *, train_fraction: float = 0.7, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) sorted int64 indices of ``num`` items; round(train_fraction * num) train.

    >>> [len(a) for a in random_split(10, seed=1)]
    [7, 3]
    """
    _check_fraction(train_fraction)
    order = np.random.default_rng(seed).permutation(num)
    num_train = int(round(train_fraction * num))
    return np.sort(order[:num_train]).astype(np.int64), np.sort(order[num_train:]).astype(np.int64)


def novel_split(num: int, *, train_fraction: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """(train, test): the first round(train_fraction * num) items in time, then the rest.

    >>> [a.tolist() for a in novel_split(5, train_fraction=0.6)]
    [[0, 1, 2], [3, 4]]
    """
    _check_fraction(train_fraction)
    num_train = int(round(train_fraction * num))
    return np.arange(num_train, dtype=np.int64), np.arange(num_train, num, dtype=np.int64)


def thin_training(train: np.ndarray, *, stride: int = 1, max_images: int | None = None) -> np.ndarray:
    """Every ``stride``-th of the sorted indices ``train`` (from the first), then at most
    ``max_images`` of those, evenly spaced from the first to the last. InputError for a stride
    or a maximum that is not a whole number of at least 1.

    >>> thin_training(np.arange(10), stride=2).tolist()
    [0, 2, 4, 6, 8]
    >>> thin_training(np.arange(10), max_images=4).tolist()
    [0, 3, 6, 9]
    """
    for name, value in (("train_stride", stride), ("max_train_images", max_images)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
            raise InputError(f"{name} must be a whole number of at least 1", value=value)
    kept = np.asarray(train, dtype=np.int64)[::int(stride)]
    if max_images is not None and len(kept) > max_images:
        kept = kept[np.round(np.linspace(0, len(kept) - 1, int(max_images))).astype(np.int64)]
    return kept


def make_split(num: int, kind: str, *, seed: int = 0, train_fraction: float = 0.7, val_fraction: float = 0.1,
               train_stride: int = 1, max_train_images: int | None = None) -> Split:
    """A full split of ``num`` windows: test as the paper's, ``val_fraction`` of the training
    part held out for choosing the checkpoint, and the rest thinned by :func:`thin_training`
    (``train_stride``, ``max_train_images``; the defaults keep every window). ``seed`` draws the
    random split (a novel split does not use it)."""
    if kind == "random":
        train, test = random_split(num, train_fraction=train_fraction, seed=seed)
        rng = np.random.default_rng([seed, 1])
        is_val = np.zeros(len(train), dtype=bool)
        is_val[rng.permutation(len(train))[: int(round(val_fraction * len(train)))]] = True
    elif kind == "novel":
        train, test = novel_split(num, train_fraction=train_fraction)
        is_val = np.zeros(len(train), dtype=bool)
        num_val = int(round(val_fraction * len(train)))
        if num_val:
            is_val[-num_val:] = True
    else:
        raise ValueError(f"unknown split {kind!r}; known: {', '.join(SPLIT_KINDS)}")
    kept = thin_training(train[~is_val], stride=train_stride, max_images=max_train_images)
    return Split(kind, kept, train[is_val], test, num_windows=int(num), seed=int(seed), train_stride=int(train_stride),
                 max_train_images=None if max_train_images is None else int(max_train_images))


def _check_fraction(fraction: float) -> None:
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"train fraction must lie in (0, 1) ({fraction})")
