"""Quaternion and pose maths in numpy. Quaternions are (*, 4) arrays (qx, qy, qz, qw), scalar last.

Every function is pure and vectorised over leading dimensions. Angles are in degrees where the
name says ``_deg``, radians otherwise. :func:`canonicalize_quaternion` also takes torch tensors,
so the qw >= 0 rule is written once for numpy and torch.
"""

from __future__ import annotations

import sys

import numpy as np

from eventpose.types import PoseArray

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

    >>> nearest_pose_index(np.array([[0.0, 0, 0, 0, 0, 0, 1], [1.0, 0, 0, 0, 0, 0, 1]]),
    ...                    np.array([[0.8, 0, 0, 0, 0, 0, -1]])).tolist()
    [1]
    """
    reference = np.asarray(reference, dtype=np.float64)
    queries = np.asarray(queries, dtype=np.float64)
    index = np.empty(len(queries), dtype=np.int64)
    step = max(1, max_elements // max(1, len(reference)))
    for i in range(0, len(queries), step):
        chunk = queries[i:i + step]
        position_m = np.linalg.norm(chunk[:, None, :3] - reference[None, :, :3], axis=2)
        orientation_rad = np.radians(quaternion_angle_deg(chunk[:, None, 3:], reference[None, :, 3:]))
        index[i:i + step] = np.argmin(position_m + orientation_rad, axis=1)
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
