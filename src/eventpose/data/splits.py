"""Train / validation / test splits of a sequence's windows, as index arrays (numpy only).

- random: 70 % of the windows train, 30 % test, drawn at random with an explicit seed;
- novel: the first 70 % in time train, the last 30 % test.

The checkpoint is chosen on a validation part carved out of the training split, never on the
test split: for a random split a random part of it (as solvable as the random test part, by
construction), for a novel split a block of it in time: its last part (``validation="standard"``)
or, with ``validation="matched"``, the block whose solvability is closest to the test part's
(:func:`matched_validation`: the oracle / mean-pose ratios of the median errors, a time gap cut on
both sides of the block so that no training window is a near-duplicate of a validation one). On a
recording that revisits its poses the last part of the training part is revisited while the test
part is not, and a checkpoint chosen there favours interpolators. ``validation="matched-speed"``
matches the block's motion speed to the test part's as well (:func:`motion_speeds`: the median
linear and angular speed of the camera, over :data:`SPEED_SPAN_S`): recordings speed up as they go
on (the Event Camera Dataset's last 30 % moves about twice as fast as its first 70 %), and a
block matched on solvability alone may lie early and move at a third of the test part's speed:
on the dev suite an easier part than the test, for its narrower spread of poses more than for
the speed itself (BENCHMARKS.md, "Levers"). What remains may then be thinned (:func:`thin_training`:
every K-th window, at most N) so that training cost does not grow with a recording's duration;
validation and test are never thinned, and the split's ``train`` holds the windows that train.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eventpose.errors import InputError
from eventpose.geometry import mean_poses, nearest_pose_index, quaternion_angle_deg

SPLIT_KINDS = ("random", "novel")
#: how a split's validation part is chosen (:func:`make_split`)
VALIDATION_KINDS = ("standard", "matched", "matched-speed")
#: the validation kinds that choose their block by :func:`matched_validation`
MATCHED_KINDS = ("matched", "matched-speed")
#: the time (s) over which :func:`motion_speeds` measures a window's speed: at 200 Hz ten stamps,
#: long enough that the mocap's noise (a millimetre, a tenth of a degree) does not read as motion
SPEED_SPAN_S = 0.05
#: the keys of a part's median camera speed in the results' solvability entries and the floors
#: records ("validation_speed_m_s", "test_speed_deg_s", ...)
SPEED_KEYS = ("speed_m_s", "speed_deg_s")
#: the speeds below which a part counts as still when :func:`matched_validation` compares speeds
#: (m/s, deg/s): the ratio of two near-zero speeds says nothing
STILL_SPEED = (1e-3, 0.1)
#: a figure a sequence barely moves in (the mean pose's median error below these: the 5 cm / 5 deg
#: of a revisit) has nothing to relocalize: its oracle / mean ratio says nothing about solvability
STATIC_POSITION_M = 0.05
STATIC_ORIENTATION_DEG = 5.0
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
    ``train_stride`` and ``max_train_images`` the thinning (:func:`thin_training`), ``validation``
    how the validation part was chosen (:data:`VALIDATION_KINDS`; with "matched" the windows of
    the gaps around it are in none of the three parts).
    """

    kind: str
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    num_windows: int | None = None
    seed: int | None = None
    train_stride: int = 1
    max_train_images: int | None = None
    validation: str = "standard"

    def to_dict(self) -> dict:
        return {"kind": self.kind, "train": self.train.tolist(), "val": self.val.tolist(), "test": self.test.tolist(),
                "num_windows": self.num_windows, "seed": self.seed, "train_stride": self.train_stride,
                "max_train_images": self.max_train_images, "validation": self.validation}

    @classmethod
    def from_dict(cls, d: dict) -> "Split":
        """The inverse of :meth:`to_dict`; a dict from before the thinning options reads as unthinned."""
        return cls(d["kind"], *(np.asarray(d[k], dtype=np.int64) for k in ("train", "val", "test")),
                   num_windows=d.get("num_windows"), seed=d.get("seed"), train_stride=int(d.get("train_stride", 1)),
                   max_train_images=d.get("max_train_images"), validation=d.get("validation", "standard"))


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
               train_stride: int = 1, max_train_images: int | None = None, validation: str = "standard",
               val_gap: float = 0.5, poses: np.ndarray | None = None, times: np.ndarray | None = None) -> Split:
    """A full split of ``num`` windows: test as the paper's, ``val_fraction`` of the training
    part held out for choosing the checkpoint, and the rest thinned by :func:`thin_training`
    (``train_stride``, ``max_train_images``; the defaults keep every window). ``seed`` draws the
    random split (a novel split does not use it). ``validation``: "standard" (a random split's
    random part, a novel split's last part in time), "matched" (a novel split's block chosen by
    :func:`matched_validation` from the windows' label ``poses`` (num, 7), with a gap of
    ``val_gap`` times the block's length cut on each side; a random split's random part, which
    matches its test part by construction) or "matched-speed" (as "matched", the block's motion
    speed matched too, from the labels' ``times`` (num,) in seconds)."""
    if validation not in VALIDATION_KINDS:
        raise ValueError(f"unknown validation {validation!r}; known: {', '.join(VALIDATION_KINDS)}")
    excluded = np.zeros(0, dtype=np.int64)
    if kind == "random":
        train, test = random_split(num, train_fraction=train_fraction, seed=seed)
        rng = np.random.default_rng([seed, 1])
        is_val = np.zeros(len(train), dtype=bool)
        is_val[rng.permutation(len(train))[: int(round(val_fraction * len(train)))]] = True
    elif kind == "novel":
        train, test = novel_split(num, train_fraction=train_fraction)
        is_val = np.zeros(len(train), dtype=bool)
        num_val = int(round(val_fraction * len(train)))
        if num_val and validation in MATCHED_KINDS:
            if poses is None or len(poses) != num:
                raise ValueError(f"a matched validation needs the {num} windows' label poses")
            if validation == "matched-speed" and (times is None or len(times) != num):
                raise ValueError(f"a speed-matched validation needs the {num} windows' label times")
            val, excluded = matched_validation(np.asarray(poses, dtype=np.float64), train, test, num_val, gap=val_gap,
                                               times=None if validation == "matched" else np.asarray(times, dtype=np.float64))
            is_val[val] = True
        elif num_val:
            is_val[-num_val:] = True
    else:
        raise ValueError(f"unknown split {kind!r}; known: {', '.join(SPLIT_KINDS)}")
    remaining = train[~is_val & ~np.isin(train, excluded)]
    kept = thin_training(remaining, stride=train_stride, max_images=max_train_images)
    return Split(kind, kept, train[is_val], test, num_windows=int(num), seed=int(seed), train_stride=int(train_stride),
                 max_train_images=None if max_train_images is None else int(max_train_images),
                 validation=validation if kind == "novel" else "standard")


def solvability(reference: np.ndarray, queries: np.ndarray) -> tuple[float | None, float | None]:
    """How solvable ``queries`` (Q, 7) poses are from ``reference`` (M, 7) poses: the ratios
    (position, orientation) of the median errors of the oracle nearest reference pose
    (:func:`eventpose.geometry.nearest_pose_index`) over those of the mean reference pose; None
    where the mean pose's median error is 0. Near 0 the queries revisit reference poses; near 1
    they lie as far from every reference pose as from their mean.

    >>> line = np.zeros((5, 7)); line[:, 0] = [0.0, 1, 3, 4, 10]; line[:, 6] = 1.0
    >>> solvability(line, line[[1]])  # a revisit: the oracle is exact
    (0.0, None)
    >>> solvability(line[[0, 2, 3, 4]], line[[1]])  # oracle 1 m off, the mean (4.25) 3.25 m
    (0.3076923076923077, None)
    """
    reference = np.asarray(reference, dtype=np.float64)
    queries = np.asarray(queries, dtype=np.float64)
    oracle = reference[nearest_pose_index(reference, queries)]
    mean = mean_poses(reference[:, None])[0]
    def medians(predicted: np.ndarray) -> tuple[float, float]:
        return (float(np.median(np.linalg.norm(predicted[..., :3] - queries[:, :3], axis=-1))),
                float(np.median(quaternion_angle_deg(predicted[..., 3:], queries[:, 3:]))))
    (op, oo), (mp, mo) = medians(oracle), medians(np.broadcast_to(mean, queries.shape))
    return (op / mp if mp > 0 else None), (oo / mo if mo > 0 else None)


#: at most this many poses stand for a part when :func:`matched_validation` compares parts
#: (evenly spaced; at 200 Hz neighbouring labels are near-duplicates)
_MATCH_QUERIES = 400
_MATCH_REFERENCE = 2000


def motion_speeds(poses: np.ndarray, times: np.ndarray, span: float = SPEED_SPAN_S) -> np.ndarray:
    """(N, 2) each pose's camera speed, linear (m/s) and angular (deg/s), from poses (N, 7) at
    ``times`` (N,) s ascending: the displacement to the first pose at least ``span`` s later (the
    last one where none is), over the time between; the poses of the last ``span`` s look back
    instead. A single pose, or all at one time, moves at 0.

    >>> t = np.arange(5) * 0.025; p = np.zeros((5, 7)); p[:, 6] = 1; p[:, 0] = 2 * t
    >>> motion_speeds(p, t).round(6).tolist()[0]
    [2.0, 0.0]
    """
    poses = np.asarray(poses, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    n = len(times)
    if n < 2 or times[-1] <= times[0]:
        return np.zeros((n, 2))
    index = np.arange(n)
    ahead = np.minimum(np.searchsorted(times, times + span, side="left"), n - 1)
    behind = np.maximum(np.searchsorted(times, times - span, side="right") - 1, 0)
    back = ahead == index
    other = np.where(back, behind, ahead)
    dt = np.abs(times[other] - times)
    dt = np.where(dt > 0, dt, np.inf)
    linear = np.linalg.norm(poses[other, :3] - poses[:, :3], axis=1) / dt
    angular = quaternion_angle_deg(poses[other, 3:], poses[:, 3:]) / dt
    return np.stack([linear, angular], axis=1)


def part_speeds(poses: np.ndarray, times: np.ndarray, parts: dict[str, np.ndarray]) -> dict[str, float]:
    """Each part's median camera speed, ``{"<part>_speed_m_s": ..., "<part>_speed_deg_s": ...}``
    (:data:`SPEED_KEYS`), from the windows' label ``poses`` (N, 7) at ``times`` (N,) and each
    part's window indices (:func:`motion_speeds`); an empty part is left out.

    >>> t = np.arange(5) * 0.025; p = np.zeros((5, 7)); p[:, 6] = 1; p[:, 0] = 2 * t
    >>> part_speeds(p, t, {"test": np.arange(3), "validation": np.arange(0)})
    {'test_speed_m_s': 2.0, 'test_speed_deg_s': 0.0}
    """
    speeds = motion_speeds(poses, times)
    return {f"{part}_{key}": float(np.median(speeds[index, k])) for part, index in parts.items() if len(index)
            for k, key in enumerate(SPEED_KEYS)}


def matched_validation(poses: np.ndarray, train: np.ndarray, test: np.ndarray, num_val: int, *,
                       gap: float = 0.5, times: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(val, excluded)``: positions into ``train`` (a contiguous novel training part, sorted
    window indices) of the validation block, and the window indices of the gaps around it.

    Each candidate is a block of ``num_val`` consecutive training windows (starts a quarter block
    apart, the last part included), with ``gap`` times its length cut on each side that touches
    training windows. The chosen block's solvability (:func:`solvability` against the training
    windows that remain) is closest to the test part's against the whole training part: the
    smallest sum over the figures of |log(ratio_val / ratio_test)| (ratios floored at 0.01),
    counting only the figures the sequence moves in (the mean pose's median error on the test part
    at least :data:`STATIC_POSITION_M` / :data:`STATIC_ORIENTATION_DEG`; all figures if none is);
    ties go to the later block. With the poses' ``times`` (s), each counted figure's median speed
    (:func:`motion_speeds`) adds its |log(speed_val / speed_test)| (speeds floored at
    :data:`STILL_SPEED`): the block moves as fast as the test part as well as lying as far from
    the training poses.

    >>> t = np.arange(100.0); poses = np.zeros((100, 7)); poses[:, 6] = 1
    >>> poses[:, 0] = np.where(t < 35, t % 10, 20 + t)  # revisits in the first 35 windows only
    >>> val, gaps = matched_validation(poses, np.arange(70), np.arange(70, 100), 7)
    >>> bool(val.min() >= 35), len(gaps)
    (True, 8)
    """
    train = np.asarray(train, dtype=np.int64)
    test = np.asarray(test, dtype=np.int64)
    n, num_val = len(train), int(num_val)
    if not 0 < num_val < n:
        raise ValueError(f"a validation block of {num_val} windows in a training part of {n}")
    cut = int(round(gap * num_val))
    def spaced(index: np.ndarray, most: int) -> np.ndarray:
        return index if len(index) <= most else index[np.round(np.linspace(0, len(index) - 1, most)).astype(np.int64)]

    target = solvability(poses[spaced(train, _MATCH_REFERENCE)], poses[spaced(test, _MATCH_QUERIES)])
    mean = mean_poses(poses[spaced(train, _MATCH_REFERENCE)][:, None])[0]
    moves = (float(np.median(np.linalg.norm(poses[test, :3] - mean[:3], axis=1))) >= STATIC_POSITION_M,
             float(np.median(quaternion_angle_deg(poses[test, 3:], mean[3:]))) >= STATIC_ORIENTATION_DEG)
    counted = [k for k in (0, 1) if moves[k] and target[k] is not None] or [k for k in (0, 1) if target[k] is not None]
    speeds = None if times is None else motion_speeds(poses, times)
    still = np.asarray(STILL_SPEED)
    test_speed = None if speeds is None else np.maximum(np.median(speeds[test], axis=0), still)
    step = max(1, num_val // 4)
    starts = sorted({*range(0, n - num_val + 1, step), n - num_val})
    best, best_score = n - num_val, np.inf
    for start in starts:
        lo, hi = max(0, start - cut), min(n, start + num_val + cut)
        reference = np.concatenate([train[:lo], train[hi:]])
        if len(reference) == 0:
            continue
        ratios = solvability(poses[spaced(reference, _MATCH_REFERENCE)],
                             poses[spaced(train[start:start + num_val], _MATCH_QUERIES)])
        score = sum(abs(np.log(max(ratios[k] or 0.0, 0.01) / max(target[k], 0.01))) for k in counted)
        if speeds is not None:
            block = np.maximum(np.median(speeds[train[start:start + num_val]], axis=0), still)
            score += sum(abs(float(np.log(block[k] / test_speed[k]))) for k in counted)
        if score <= best_score:
            best, best_score = start, score
    lo, hi = max(0, best - cut), min(n, best + num_val + cut)
    gaps = np.concatenate([train[lo:best], train[best + num_val:hi]])
    return np.arange(best, best + num_val, dtype=np.int64), gaps


def _check_fraction(fraction: float) -> None:
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"train fraction must lie in (0, 1) ({fraction})")
