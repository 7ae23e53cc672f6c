"""Quaternion and pose maths in numpy. Quaternions are (*, 4) arrays (qx, qy, qz, qw), scalar last.

Every function is pure and vectorised over leading dimensions. Angles are in degrees where the
name says ``_deg``, radians otherwise. :func:`canonicalize_quaternion` also takes torch tensors,
so the qw >= 0 rule is written once for numpy and torch. The lens section at the end is the
dataset's camera model (pixels to rays and back).
"""

from __future__ import annotations

import sys
from functools import lru_cache

import numpy as np

from eventpose.types import Calibration, PoseArray

#: a quaternion whose norm is off by more than this is an input error; smaller is normalised
QUATERNION_NORM_TOLERANCE = 0.01


def normalize_quaternion(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (*, 4). Raises ValueError on a zero quaternion.

    >>> normalize_quaternion(np.array([0.0, 0.0, 0.0, 2.0])).tolist()
    [0.0, 0.0, 0.0, 1.0]
    """
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError("zero quaternion cannot be normalised")
    return q / norm


def canonicalize_quaternion(q):
    """Sign-canonical quaternions (*, 4): qw >= 0; where qw == 0, the first non-zero of
    (qx, qy, qz) is positive. q and -q are the same rotation, so this only picks one of the two.

    The one place this rule lives: a torch tensor stays a tensor of its dtype and device (the
    exported ONNX graph and Monte-Carlo sampling run it so), anything else becomes float64 numpy.

    >>> canonicalize_quaternion(np.array([0.0, 0.0, -1.0, -0.0])).tolist()
    [0.0, 0.0, 1.0, 0.0]
    """
    torch = sys.modules.get("torch")  # a tensor means torch is loaded; geometry never imports it
    if torch is not None and isinstance(q, torch.Tensor):
        where = torch.where
    else:
        q, where = np.asarray(q, dtype=np.float64), np.where
    # sign decided by the first non-zero component in the order qw, qx, qy, qz
    key = q[..., 3]
    for i in (0, 1, 2):
        key = where(key == 0, q[..., i], key)
    return where((key < 0)[..., None], -q, q) + 0.0  # + 0.0 turns -0.0 into 0.0


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (*, 4) quaternions (x, y, z, w); R(a*b) = R(a) R(b)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def mean_quaternion(q: np.ndarray) -> np.ndarray:
    """The mean rotation of quaternions ``q`` (N, 4) (any sign, any norm) -> (4,) unit, canonical.

    The principal eigenvector of the mean outer product q q^T (Markley et al. 2007): invariant to
    the sign of each sample, unlike the plain average.

    >>> mean_quaternion(np.array([[0.0, 0, 0, 1], [0.0, 0, 0, -1]])).tolist()
    [0.0, 0.0, 0.0, 1.0]
    """
    return _mean_rotations(np.asarray(q, dtype=np.float64).reshape(-1, 1, 4))[0]


def _mean_rotations(q: np.ndarray) -> np.ndarray:
    """(D, K, 4) quaternions -> (K, 4): each of the K columns' mean rotation (Markley's rule)."""
    q = normalize_quaternion(q)
    _, vectors = np.linalg.eigh(np.einsum("dki,dkj->kij", q, q) / len(q))
    return canonicalize_quaternion(vectors[..., -1])


def mean_poses(poses: np.ndarray) -> np.ndarray:
    """The mean of D estimates of K poses: ``poses`` (D, K, 7) [p, q] -> (K, 7) float64, the
    mean position and the mean rotation (:func:`mean_quaternion`'s rule, per pose: invariant to
    each estimate's quaternion sign), unit canonical quaternions.

    >>> mean_poses(np.array([[[0.0, 0, 0, 0, 0, 0, 1]], [[2.0, 0, 0, 0, 0, 0, -1]]])).tolist()
    [[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[2] != 7 or len(poses) == 0:
        raise ValueError(f"poses (D, K, 7) with D >= 1 expected, got {poses.shape}")
    return np.concatenate([poses[..., :3].mean(0), _mean_rotations(poses[..., 3:])], axis=-1)


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    """(*, 4) conjugate, the inverse of a unit quaternion."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quaternion_angle_deg(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Geodesic angle in degrees between rotations q1 and q2 (*, 4): 2 acos |<q1, q2>|.

    Both are normalised first; the dot product is clamped to [0, 1] before arccos, so the result
    is invariant to q vs -q and never NaN from rounding.

    >>> float(quaternion_angle_deg(np.array([0, 0, 0, 1.0]), np.array([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])))
    90.0
    """
    d = np.abs(np.sum(normalize_quaternion(q1) * normalize_quaternion(q2), axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(d, 0.0, 1.0)))


def nearest_pose_index(reference: np.ndarray, queries: np.ndarray, *, max_elements: int = 1 << 22) -> np.ndarray:
    """(Q,) int64: for each of the ``queries`` (Q, 7) the index of the ``reference`` pose (M, 7)
    that minimises position error (m) + orientation error (rad, :func:`quaternion_angle_deg`:
    sign-invariant in q); ties go to the lowest index. Poses are [px, py, pz, qx, qy, qz, qw];
    chunked so that a chunk's (queries, M) block has at most ``max_elements`` elements.

    Exact, and in about n log n for large sets (a trajectory of 200k poses in seconds): past
    :data:`NEAREST_BRUTE_FORCE_PAIRS` pairs both sets are cut into compact leaves of
    :data:`NEAREST_LEAF_SIZE` poses (median splits), and a query leaf is compared, pose by pose,
    only with the reference leaves whose lower bound (position box distance + twice the chord
    between the quaternion boxes, at most the angle) can beat the best pose of its nearest leaf.
    The distances are those of every pair (the same expression), so the answer, ties included,
    is the one comparing every pair gives.

    >>> nearest_pose_index(np.array([[0.0, 0, 0, 0, 0, 0, 1], [1.0, 0, 0, 0, 0, 0, 1]]),
    ...                    np.array([[0.8, 0, 0, 0, 0, 0, -1]])).tolist()
    [1]
    """
    reference = np.asarray(reference, dtype=np.float64)
    queries = np.asarray(queries, dtype=np.float64)
    if (len(reference) * len(queries) <= NEAREST_BRUTE_FORCE_PAIRS or len(reference) <= NEAREST_LEAF_SIZE
            or not (np.isfinite(reference).all() and np.isfinite(queries).all())):
        return _nearest_every_pair(reference, queries, max_elements)
    return _nearest_by_leaves(reference, queries, max_elements)


#: up to this many (query, reference) pairs, :func:`nearest_pose_index` compares every pair
NEAREST_BRUTE_FORCE_PAIRS = 1 << 24
#: poses a leaf of :func:`nearest_pose_index`'s median splits holds (at most), references and queries
NEAREST_LEAF_SIZE = 32
NEAREST_QUERY_LEAF_SIZE = 64
#: the reference leaves nearest a query leaf whose poses give each query a first upper bound
NEAREST_PROBE_LEAVES = 4


def _pose_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Position error (m) + orientation error (rad) between poses ``a`` and ``b`` (*, 8), broadcast:
    [px, py, pz, qx, qy, qz, qw] with the quaternion already unit (``_unit_quaternions``), then
    the pose's number (unused here); the value :func:`quaternion_angle_deg` gives, operation for
    operation, without normalising the same poses again for every pair."""
    position_m = np.linalg.norm(a[..., :3] - b[..., :3], axis=-1)
    dot = np.abs(np.sum(a[..., 3:7] * b[..., 3:7], axis=-1))
    return position_m + np.radians(np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0))))


def _unit_quaternions(poses: np.ndarray) -> np.ndarray:
    """(N, 8): ``poses`` (N, 7) with unit quaternions (as quaternion_angle_deg normalises them) and
    a last column of zeros (a pad that keeps the rows 64 bytes)."""
    return np.concatenate([poses[:, :3], normalize_quaternion(poses[:, 3:]), np.zeros((len(poses), 1))], axis=1)


def _nearest_every_pair(reference: np.ndarray, queries: np.ndarray, max_elements: int) -> np.ndarray:
    reference, queries = _unit_quaternions(reference), _unit_quaternions(queries)
    index = np.empty(len(queries), dtype=np.int64)
    step = max(1, max_elements // max(1, len(reference)))
    for i in range(0, len(queries), step):
        index[i:i + step] = np.argmin(_pose_distances(queries[i:i + step, None], reference[None]), axis=1)
    return index


def _leaves(points: np.ndarray, size: int) -> list[np.ndarray]:
    """Median splits of ``points`` (N, D) along the widest axis until each part has at most
    ``size`` points: the parts' indices, each sorted."""
    done, todo = [], [np.arange(len(points))]
    while todo:
        part = todo.pop()
        if len(part) <= size:
            done.append(np.sort(part))
            continue
        values = points[part]
        axis = int(np.argmax(values.max(axis=0) - values.min(axis=0)))
        half = len(part) // 2
        order = np.argpartition(values[:, axis], half)
        todo += [part[order[:half]], part[order[half:]]]
    return done


def _box_gap(low_a: np.ndarray, high_a: np.ndarray, low_b: np.ndarray, high_b: np.ndarray) -> np.ndarray:
    """The Euclidean distance between axis-aligned boxes [low, high] (*, D), broadcast (0 where they meet)."""
    return np.sqrt((np.maximum(0.0, np.maximum(low_a - high_b, low_b - high_a)) ** 2).sum(axis=-1))


def _pose_bound(low: np.ndarray, high: np.ndarray, ref_low: np.ndarray, ref_high: np.ndarray) -> np.ndarray:
    """A lower bound of the pose distance between the poses of two boxes of embedded poses
    (position, 2 x the canonical unit quaternion), broadcast: the position boxes' distance plus
    the nearer of the quaternion boxes' distances for q and -q (one rotation), which is twice
    the chord and at most the angle; less a margin for rounding (arccos near 1 loses 1e-8 rad)."""
    position = _box_gap(low[..., :3], high[..., :3], ref_low[..., :3], ref_high[..., :3])
    rotation = np.minimum(_box_gap(low[..., 3:], high[..., 3:], ref_low[..., 3:], ref_high[..., 3:]),
                          _box_gap(-high[..., 3:], -low[..., 3:], ref_low[..., 3:], ref_high[..., 3:]))
    return (position + rotation) * (1.0 - 1e-6) - 1e-6


def _nearest_by_leaves(reference: np.ndarray, queries: np.ndarray, max_elements: int) -> np.ndarray:
    def embed(poses):
        q = normalize_quaternion(poses[:, 3:])
        return np.concatenate([poses[:, :3], 2.0 * np.where(q[:, 3:] < 0, -q, q)], axis=1)

    ref_points, query_points = embed(reference), embed(queries)
    reference, queries = _unit_quaternions(reference), _unit_quaternions(queries)
    ref_leaves = _leaves(ref_points, NEAREST_LEAF_SIZE)
    ref_low = np.stack([ref_points[leaf].min(axis=0) for leaf in ref_leaves])
    ref_high = np.stack([ref_points[leaf].max(axis=0) for leaf in ref_leaves])
    # leaves padded to one size with their first (lowest) index: a pad repeats a real distance
    padded = np.stack([np.pad(leaf, (0, NEAREST_LEAF_SIZE - len(leaf)), mode="edge") for leaf in ref_leaves])
    padded_poses = reference[padded]  # (leaves, size, 7)
    step = max(1, max_elements // (8 * NEAREST_LEAF_SIZE))  # rows of a chunk: each pair gathers a pose of 8 floats
    index = np.empty(len(queries), dtype=np.int64)
    for leaf in _leaves(query_points, NEAREST_QUERY_LEAF_SIZE):
        chunk, points = queries[leaf], query_points[leaf]
        leaf_bound = _pose_bound(points.min(axis=0), points.max(axis=0), ref_low, ref_high)
        # each query's upper bound: its nearest pose among the leaves nearest its own
        probe = np.argsort(leaf_bound, kind="stable")[:NEAREST_PROBE_LEAVES]
        upper = _pose_distances(chunk[:, None, None], padded_poses[probe][None]).min(axis=(1, 2))
        candidates = np.flatnonzero(leaf_bound <= upper.max())
        # then the pairs (query, reference leaf) whose bound can reach that query's upper bound
        bound = _pose_bound(points[:, None], points[:, None], ref_low[candidates][None], ref_high[candidates][None])
        rows, cols = np.nonzero(bound <= upper[:, None])
        distance, nearest = np.empty(len(rows)), np.empty(len(rows), dtype=np.int64)
        for i in range(0, len(rows), step):
            r, c = rows[i:i + step], candidates[cols[i:i + step]]
            d = _pose_distances(chunk[r, None], padded_poses[c])
            at = np.argmin(d, axis=1)
            distance[i:i + step], nearest[i:i + step] = d[np.arange(len(r)), at], padded[c, at]
        # per query the least distance, ties to the lowest index
        order = np.lexsort((nearest, distance, rows))
        first = order[np.r_[True, rows[order][1:] != rows[order][:-1]]]
        index[leaf[rows[first]]] = nearest[first]
    return index


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (*, 3, 3) from quaternions (*, 4) (normalised first)."""
    x, y, z, w = np.moveaxis(normalize_quaternion(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quaternion(m: np.ndarray) -> np.ndarray:
    """Canonical quaternions (*, 4) from rotation matrices (*, 3, 3) (Shepperd's method)."""
    m = np.asarray(m, dtype=np.float64)
    flat = m.reshape(-1, 3, 3)
    out = np.empty((len(flat), 4))
    for i, r in enumerate(flat):
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            out[i] = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
        elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            out[i] = [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
        elif r[1, 1] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            out[i] = [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            out[i] = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s]
    return canonicalize_quaternion(normalize_quaternion(out)).reshape(m.shape[:-2] + (4,))


def axis_angle_to_quaternion(rotvec: np.ndarray) -> np.ndarray:
    """Quaternions (*, 4) from rotation vectors (*, 3) (axis times angle in radians)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle -> 0.5 as angle -> 0
    scale = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 1e-12, angle, 1.0), 0.5)
    return np.concatenate([rotvec * scale, np.cos(half)], axis=-1)


def quaternion_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (*, 3), angle in [0, pi], from quaternions (*, 4)."""
    q = canonicalize_quaternion(normalize_quaternion(q))
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:])
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return v * scale


def slerp(q0: np.ndarray, q1: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Spherical interpolation between unit quaternions (*, 4) at ``weight`` (*,) in [0, 1],
    along the shorter arc (q1 is flipped when <q0, q1> < 0)."""
    q0 = normalize_quaternion(q0)
    q1 = normalize_quaternion(q1)
    w = np.asarray(weight, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-9
    safe = np.where(near, 1.0, sin_theta)
    a = np.where(near, 1.0 - w, np.sin((1.0 - w) * theta) / safe)
    b = np.where(near, w, np.sin(w * theta) / safe)
    return normalize_quaternion(a * q0 + b * q1)


def interpolate_poses(poses: PoseArray, t: np.ndarray) -> PoseArray:
    """Poses at times ``t`` (K,): linear in position, slerp in rotation, canonical quaternions.

    ``t`` must lie within [poses.t[0], poses.t[-1]]; raises ValueError otherwise.
    """
    t = np.asarray(t, dtype=np.float64)
    if len(poses) == 0:
        raise ValueError("cannot interpolate an empty pose array")
    if t.size and (t.min() < poses.t[0] - 1e-12 or t.max() > poses.t[-1] + 1e-12):
        raise ValueError(
            f"times [{t.min():.6f}, {t.max():.6f}] s lie outside the poses' span "
            f"[{poses.t[0]:.6f}, {poses.t[-1]:.6f}] s"
        )
    if len(poses) == 1:
        idx = np.zeros(len(t), dtype=np.int64)
        return PoseArray(t.copy(), poses.position[idx], poses.quaternion[idx])
    hi = np.clip(np.searchsorted(poses.t, t, side="left"), 1, len(poses) - 1)
    lo = hi - 1
    span = poses.t[hi] - poses.t[lo]
    w = np.clip(np.where(span > 0, (t - poses.t[lo]) / np.where(span > 0, span, 1.0), 1.0), 0.0, 1.0)
    position = poses.position[lo] + w[:, None] * (poses.position[hi] - poses.position[lo])
    quaternion = canonicalize_quaternion(slerp(poses.quaternion[lo], poses.quaternion[hi], w))
    return PoseArray(t.copy(), position, quaternion)


# ------------------------------------------------------------------------------ lens
# The dataset's camera model in numpy: pixels to viewing rays and rays back to pixels.
#
# A :class:`~eventpose.types.Calibration` is a pinhole (fx, fy, cx, cy in pixels) with the Event
# Camera Dataset's lens distortion (k1, k2, p1, p2, k3 in its calib.txt: OpenCV's radial-tangential
# model). A normalised pinhole point (x, y) (the ray (x, y, 1) in the camera frame: x right, y down,
# z forward) lands at the distorted point
#
#     r2 = x^2 + y^2,  radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
#     xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2),  yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
#
# and the pixel (fx xd + cx, fy yd + cy). :func:`distort` is that map; :func:`undistort` inverts
# it by OpenCV's fixed-point iteration; :func:`pixel_rays` holds every pixel's ray, checked to
# reproject within 0.01 px (a distortion that cannot be inverted over the sensor is a ValueError,
# as the simulator's renderer says of it), and :func:`project` takes rays to pixels. Used by the
# view-rotation augmentation (:mod:`eventpose.data.augment`), which moves each event to the pixel
# a rotated camera sees its ray at; no OpenCV needed (the tests hold it against OpenCV's projection).

#: how far (px) the rays of :func:`pixel_rays` may reproject from their pixels
REPROJECTION_TOLERANCE_PX = 0.01


def distortion_coefficients(calibration: Calibration) -> np.ndarray:
    """(5,) float64 (k1, k2, p1, p2, k3) of ``calibration``, zeros where it gives fewer."""
    coeffs = np.zeros(5)
    given = np.asarray(calibration.distortion, dtype=np.float64)[:5]
    coeffs[:given.size] = given
    return coeffs


def distort(x: np.ndarray, y: np.ndarray, coeffs) -> tuple[np.ndarray, np.ndarray]:
    """Distorted normalised coordinates (xd, yd) of normalised pinhole ones (x, y) (the lens section's comment)."""
    k1, k2, p1, p2, k3 = np.asarray(coeffs, dtype=np.float64)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)


def undistort(xd: np.ndarray, yd: np.ndarray, coeffs, iterations: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Normalised pinhole coordinates (x, y) whose :func:`distort` is (xd, yd), by fixed-point
    iteration x = (xd - tangential(x)) / radial(x) from x = xd (OpenCV's undistortPoints)."""
    k1, k2, p1, p2, k3 = np.asarray(coeffs, dtype=np.float64)
    x, y = np.array(xd, dtype=np.float64), np.array(yd, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # a diverging one ends NaN or inf
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x, y = (xd - dx) / radial, (yd - dy) / radial
    return x, y


@lru_cache(maxsize=8)
def _pixel_rays(calibration: Calibration, shape: tuple[int, int]) -> tuple[np.ndarray, float]:
    height, width = shape
    coeffs = distortion_coefficients(calibration)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    xd, yd = (xs - calibration.cx) / calibration.fx, (ys - calibration.cy) / calibration.fy
    x, y = undistort(xd, yd, coeffs) if np.any(coeffs) else (xd, yd)
    rays = np.stack([x, y, np.ones_like(x)], axis=-1)
    u, v = project(rays.reshape(-1, 3), calibration)
    with np.errstate(over="ignore", invalid="ignore"):
        off = np.maximum(np.abs(u - xs.ravel()), np.abs(v - ys.ravel()))
    error = float(np.max(np.where(np.isfinite(off), off, np.inf), initial=0.0))
    if not error < REPROJECTION_TOLERANCE_PX:
        raise ValueError(f"the lens distortion {tuple(coeffs)} cannot be inverted over a {width} x {height} sensor "
                         f"(undistortion reprojects {error:.3g} px off)")
    rays.setflags(write=False)
    return rays, float((x * x + y * y).max(initial=0.0))


def pixel_rays(calibration: Calibration, shape: tuple[int, int]) -> np.ndarray:
    """(height, width, 3) float64 read-only: the ray (x, y, 1) each pixel's centre sees, lens
    distortion undone; computed once for a calibration and ``shape`` (height, width)."""
    return _pixel_rays(calibration, (int(shape[0]), int(shape[1])))[0]


def sensor_reach(calibration: Calibration, shape: tuple[int, int]) -> float:
    """The largest x^2 + y^2 of the rays of :func:`pixel_rays`: how far from the axis the sensor
    sees (computed with them, once)."""
    return _pixel_rays(calibration, (int(shape[0]), int(shape[1])))[1]


def project(rays: np.ndarray, calibration: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) float64 of camera-frame rays (N, 3), lens distortion applied;
    NaN for a ray that does not point forward (z <= 0)."""
    rays = np.asarray(rays, dtype=np.float64)
    z = rays[:, 2]
    forward = z > 0
    safe = np.where(forward, z, 1.0)
    xd, yd = distort(rays[:, 0] / safe, rays[:, 1] / safe, distortion_coefficients(calibration))
    u = np.where(forward, calibration.fx * xd + calibration.cx, np.nan)
    v = np.where(forward, calibration.fy * yd + calibration.cy, np.nan)
    return u, v
