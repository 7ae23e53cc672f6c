"""Train / validation / test splits of a sequence's windows, as index arrays (numpy only).

- random: 70 % of the windows train, 30 % test, drawn at random with an explicit seed;
- novel: the first 70 % in time train, the last 30 % test.

The checkpoint is chosen on a validation part carved out of the training split, never on the
test split: for a random split a random part of it, for a novel split its last part in time
(the closest to the test conditions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SPLIT_KINDS = ("random", "novel")


@dataclass(frozen=True, eq=False)
class Split:
    """Indices (int64, sorted) into a sequence's windows."""

    kind: str
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray

    def to_dict(self) -> dict:
        return {"kind": self.kind, "train": self.train.tolist(), "val": self.val.tolist(), "test": self.test.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Split":
        return cls(d["kind"], *(np.asarray(d[k], dtype=np.int64) for k in ("train", "val", "test")))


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


def make_split(num: int, kind: str, *, seed: int = 0, train_fraction: float = 0.7, val_fraction: float = 0.1) -> Split:
    """A full split of ``num`` windows: test as the paper's, and ``val_fraction`` of the training
    part held out for choosing the checkpoint."""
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
    return Split(kind, train[~is_val], train[is_val], test)


def _check_fraction(fraction: float) -> None:
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"train fraction must lie in (0, 1) ({fraction})")
