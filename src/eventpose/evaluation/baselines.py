"""Sanity baselines for pose relocalization: what a learnt model has to beat.

- :func:`mean_pose`: one pose for every query, the mean training pose (mean position, the
  mean rotation of the training quaternions). A model no better than this has learnt nothing
  about the images.
- :func:`nearest_neighbour_poses`: the pose of the training image closest to the query in pixel
  space (L1 or Hamming, optionally on block-averaged images). On a random split of a slow,
  smooth trajectory a test window's temporal neighbours are in the training set, so this is a
  strong baseline; a model that does not beat it is interpolating no better than a lookup.
- :func:`oracle_nearest_poses`: an ORACLE, not a method: for each test label the closest training
  label. It reads the test poses, so no model can use it; it says how solvable a split is (how
  close the training poses come to the test poses at best).

Pure numpy functions on arrays: poses are (N, 7) float64 [px, py, pz (m), qx, qy, qz, qw];
images are (N, H, W) (any real dtype, e.g. the paper's 0 / 0.5 / 1 image, or uint8 codes).

>>> import numpy as np
>>> train = np.array([[0.0, 0, 0, 0, 0, 0, 1], [2.0, 0, 0, 0, 0, 0, 1]])
>>> mean_pose(train).tolist()
[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
>>> images = np.array([[[0.0, 1.0]], [[1.0, 1.0]]])
>>> poses, index = nearest_neighbour_poses(images, train, np.array([[[0.9, 1.0]]]))
>>> index.tolist(), float(poses[0, 0])
([1], 2.0)
"""

from __future__ import annotations

import math

import numpy as np

from eventpose.geometry import mean_quaternion, nearest_pose_index

METRICS = ("l1", "hamming")
#: elements of one block's temporaries in :func:`nearest_neighbours` (2 MiB of float32)
_BLOCK_ELEMENTS = 1 << 19


def _poses(poses, name: str = "poses") -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise ValueError(f"{name} must be (N, 7), got {poses.shape}")
    if len(poses) == 0:
        raise ValueError(f"{name} is empty")
    return poses


def mean_pose(train_poses: np.ndarray) -> np.ndarray:
    """(7,) the mean position (m) and mean rotation (:func:`mean_quaternion`) of (N, 7) poses."""
    poses = _poses(train_poses, "train_poses")
    return np.concatenate([poses[:, :3].mean(axis=0), mean_quaternion(poses[:, 3:])])


def predict_mean_pose(train_poses: np.ndarray, num_queries: int) -> np.ndarray:
    """(num_queries, 7): :func:`mean_pose` of the training poses for every query."""
    return np.repeat(mean_pose(train_poses)[None], int(num_queries), axis=0)


def downsample_images(images: np.ndarray, factor: int) -> np.ndarray:
    """(N, H, W) -> (N, H // factor, W // factor) float32 block means (a remainder of fewer than
    ``factor`` rows or columns is cropped). ``factor`` 1 returns the images as float32.

    >>> downsample_images(np.arange(16.0).reshape(1, 4, 4), 2).tolist()
    [[[2.5, 4.5], [10.5, 12.5]]]
    """
    if factor < 1:
        raise ValueError(f"factor must be >= 1 ({factor})")
    images = np.asarray(images)
    if images.ndim != 3:
        raise ValueError(f"images must be (N, H, W), got {images.shape}")
    n, h, w = images.shape
    hh, ww = h // factor, w // factor
    if hh == 0 or ww == 0:
        raise ValueError(f"images of {h} x {w} are smaller than the factor {factor}")
    out = np.empty((n, hh, ww), dtype=np.float32)
    step = max(1, (1 << 22) // max(1, h * w))  # a float32 copy of at most 16 MiB at a time
    for i in range(0, n, step):
        blocks = images[i:i + step, :hh * factor, :ww * factor].astype(np.float32).reshape(-1, hh, factor, ww, factor)
        out[i:i + step] = blocks.mean(axis=(2, 4), dtype=np.float32)
    return out


def nearest_neighbours(train: np.ndarray, queries: np.ndarray, *, metric: str = "l1",
                       max_elements: int = 1 << 24) -> np.ndarray:
    """(Q,) int64: for each query row the index of the nearest training row; ties go to the
    lowest index. ``train`` (M, ...) and ``queries`` (Q, ...) of the same trailing shape;
    ``metric`` "l1" (sum of absolute differences) or "hamming" (number of differing elements).
    Work is done in blocks of queries x training rows whose temporaries have at most
    ``max_elements`` (and at most :data:`_BLOCK_ELEMENTS`) elements."""
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; known: {', '.join(METRICS)}")
    train, queries = np.asarray(train), np.asarray(queries)
    if len(train) == 0:
        raise ValueError("no training rows to search")
    if train.shape[1:] != queries.shape[1:]:
        raise ValueError(f"training rows are {train.shape[1:]}, queries {queries.shape[1:]}")
    a = train.reshape(len(train), -1)
    b = queries.reshape(len(queries), -1)
    if metric == "l1":
        a, b = a.astype(np.float32), b.astype(np.float32)
    # square blocks of (queries, training rows) whose temporaries stay within a few MiB: 4-5 x
    # faster than one query against all rows once those no longer fit in cache
    elements = max(1, min(max_elements, _BLOCK_ELEMENTS))
    step = max(1, math.isqrt(max(1, elements // max(1, a.shape[1]))))
    out = np.empty(len(b), dtype=np.int64)
    for i in range(0, len(b), step):
        q = b[i:i + step, None, :]
        best = np.full(len(q), np.inf)
        index = np.zeros(len(q), dtype=np.int64)
        for j in range(0, len(a), step):
            rows = a[None, j:j + step]
            d = np.abs(q - rows).sum(axis=2) if metric == "l1" else (q != rows).sum(axis=2)
            k = np.argmin(d, axis=1)  # the first of equal distances in this block
            nearest = d[np.arange(len(q)), k]
            closer = nearest < best   # strictly: an earlier block keeps a tie
            best[closer] = nearest[closer]
            index[closer] = j + k[closer]
        out[i:i + step] = index
    return out


def nearest_neighbour_poses(train_images: np.ndarray, train_poses: np.ndarray, query_images: np.ndarray, *,
                            factor: int = 1, metric: str = "l1") -> tuple[np.ndarray, np.ndarray]:
    """``(poses (Q, 7), index (Q,))``: each query image gets the pose of its nearest training
    image (:func:`nearest_neighbours`), after block-averaging both by ``factor`` (L1 only; the
    Hamming distance counts differing pixels of the images as given, e.g. uint8 codes)."""
    train_poses = _poses(train_poses, "train_poses")
    train_images = np.asarray(train_images)
    if len(train_images) != len(train_poses):
        raise ValueError(f"{len(train_images)} training images for {len(train_poses)} poses")
    if factor != 1:
        if metric != "l1":
            raise ValueError("block averaging makes sense with the l1 metric only")
        train_images, query_images = downsample_images(train_images, factor), downsample_images(query_images, factor)
    index = nearest_neighbours(train_images, query_images, metric=metric)
    return train_poses[index].copy(), index


def oracle_nearest_poses(train_poses: np.ndarray, test_poses: np.ndarray, *,
                         max_elements: int = 1 << 22) -> tuple[np.ndarray, np.ndarray]:
    """ORACLE: ``(poses (Q, 7), index (Q,) int64)``, for each TEST pose the training pose that
    minimises position error (m) + orientation error (rad), the angle sign-invariant in q
    (:func:`eventpose.geometry.quaternion_angle_deg`); ties go to the lowest index.

    It reads the test labels, so it is not a method a model could use: it says how solvable a
    split is. Far below the mean pose, the test poses were visited in training (relocalization);
    close to it, the test asks for poses no training window had (extrapolation).
    ``train_poses`` (M, 7), ``test_poses`` (Q, 7) = [px, py, pz (m), qx, qy, qz, qw]; chunked so
    that a chunk's (queries, M) block has at most ``max_elements`` elements.

    >>> train = np.array([[0.0, 0, 0, 0, 0, 0, 1], [1.0, 0, 0, 0, 0, 0, 1]])
    >>> oracle_nearest_poses(train, np.array([[0.8, 0, 0, 0, 0, 0, -1]]))[1].tolist()
    [1]
    """
    train = _poses(train_poses, "train_poses")
    test = _poses(test_poses, "test_poses")
    index = nearest_pose_index(train, test, max_elements=max_elements)
    return train[index].copy(), index
