import numpy as np
import pytest

from eventpose.geometry import (
    axis_angle_to_quaternion,
    canonicalize_quaternion,
    interpolate_poses,
    matrix_to_quaternion,
    normalize_quaternion,
    quaternion_angle_deg,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_to_axis_angle,
    quaternion_to_matrix,
    slerp,
)
from eventpose.types import PoseArray

Z90 = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])


def random_quaternions(n, seed=0):
    return normalize_quaternion(np.random.default_rng(seed).normal(size=(n, 4)))


def test_golden_90_degrees_about_z():
    # a hand-computed 90 degree turn about z maps x to y
    r = quaternion_to_matrix(Z90)
    np.testing.assert_allclose(r @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-12)
    assert quaternion_angle_deg(np.array([0, 0, 0, 1.0]), Z90) == pytest.approx(90.0)


def test_angle_is_sign_invariant_and_handles_180_and_rounding():
    q = random_quaternions(100)
    np.testing.assert_allclose(quaternion_angle_deg(q, -q), 0.0, atol=1e-5)
    assert quaternion_angle_deg(np.array([0, 0, 0, 1.0]), np.array([1.0, 0, 0, 0])) == pytest.approx(180.0)
    # a dot product a hair above 1 from rounding must not give NaN
    assert np.isfinite(quaternion_angle_deg(q[:1] * (1 + 1e-16), q[:1])).all()
    # unnormalised inputs are normalised first
    assert quaternion_angle_deg(2 * Z90, np.array([0, 0, 0, 3.0])) == pytest.approx(90.0)


def test_canonical_form():
    q = random_quaternions(1000, seed=1)
    c = canonicalize_quaternion(q)
    assert (c[:, 3] >= 0).all()
    np.testing.assert_allclose(np.abs(np.sum(c * q, axis=1)), 1.0)
    np.testing.assert_array_equal(canonicalize_quaternion(np.array([0.0, -1, 0, 0])), [0.0, 1, 0, 0])
    np.testing.assert_array_equal(canonicalize_quaternion(np.array([0.0, 0, -1, 0])), [0.0, 0, 1, 0])
    with pytest.raises(ValueError):
        normalize_quaternion(np.zeros(4))


def test_canonical_tie_break_at_qw_zero():
    # qw = 0: the first non-zero of (qx, qy, qz) decides; -0.0 comes out as 0.0
    ties = np.array([[-1.0, 2, 3, 0], [0, -2.0, 3, 0], [0, 0, -3.0, -0.0], [1.0, -2, 0, 0], [0.0, 0, 0, 0]])
    expected = [[1.0, -2, -3, 0], [0, 2.0, -3, 0], [0, 0, 3.0, 0], [1.0, -2, 0, 0], [0.0, 0, 0, 0]]
    c = canonicalize_quaternion(ties)
    np.testing.assert_array_equal(c, expected)
    assert not np.signbit(c[2]).any() and not np.signbit(c[4]).any()  # no -0.0 left
    np.testing.assert_array_equal(canonicalize_quaternion(c), c)  # idempotent
    np.testing.assert_array_equal(canonicalize_quaternion(-c), c)  # q and -q meet


def test_canonical_form_on_torch_tensors_is_the_same_rule():
    torch = pytest.importorskip("torch")
    q = np.concatenate([random_quaternions(50, seed=4), [[-1.0, 2, 3, 0], [0, 0, -3.0, -0.0]]])
    for dtype in (torch.float32, torch.float64):
        out = canonicalize_quaternion(torch.as_tensor(q, dtype=dtype))
        assert isinstance(out, torch.Tensor) and out.dtype == dtype
        np.testing.assert_allclose(out.numpy(), canonicalize_quaternion(q.astype(out.numpy().dtype)), rtol=0, atol=0)


def test_round_trips():
    q = canonicalize_quaternion(random_quaternions(200, seed=2))
    np.testing.assert_allclose(matrix_to_quaternion(quaternion_to_matrix(q)), q, atol=1e-10)
    np.testing.assert_allclose(canonicalize_quaternion(axis_angle_to_quaternion(quaternion_to_axis_angle(q))), q, atol=1e-10)
    ident = quaternion_multiply(q, quaternion_conjugate(q))
    np.testing.assert_allclose(canonicalize_quaternion(ident), np.tile([0, 0, 0, 1.0], (200, 1)), atol=1e-12)


def test_multiply_composes_rotations():
    a, b = random_quaternions(2, seed=3)
    np.testing.assert_allclose(quaternion_to_matrix(quaternion_multiply(a, b)),
                               quaternion_to_matrix(a) @ quaternion_to_matrix(b), atol=1e-12)


def test_slerp_takes_the_short_way_and_interpolates():
    half = slerp(np.array([0, 0, 0, 1.0]), Z90, 0.5)
    assert quaternion_angle_deg(half, np.array([0, 0, 0, 1.0])) == pytest.approx(45.0)
    # -Z90 is the same rotation: still 45 degrees, not 135
    assert quaternion_angle_deg(slerp(np.array([0, 0, 0, 1.0]), -Z90, 0.5), np.array([0, 0, 0, 1.0])) == pytest.approx(45.0)


def test_interpolate_poses_and_range_check():
    poses = PoseArray(np.array([0.0, 1.0]), np.array([[0.0, 0, 0], [1.0, 2, 3]]), np.stack([[0, 0, 0, 1.0], Z90]))
    mid = interpolate_poses(poses, np.array([0.25, 1.0]))
    np.testing.assert_allclose(mid.position, [[0.25, 0.5, 0.75], [1.0, 2, 3]])
    assert quaternion_angle_deg(mid.quaternion[0], np.array([0, 0, 0, 1.0])) == pytest.approx(22.5)
    with pytest.raises(ValueError, match="outside"):
        interpolate_poses(poses, np.array([1.5]))


# ------------------------------------------------------------------ nearest_pose_index
def every_pair_reference(reference, queries):
    """nearest_pose_index as it was: every pair compared (the definition the fast path keeps)."""
    index = []
    for i in range(0, len(queries), 20):
        chunk = queries[i:i + 20]
        position_m = np.linalg.norm(chunk[:, None, :3] - reference[None, :, :3], axis=2)
        orientation_rad = np.radians(quaternion_angle_deg(chunk[:, None, 3:], reference[None, :, 3:]))
        index.append(np.argmin(position_m + orientation_rad, axis=1))
    return np.concatenate(index)


def revisiting_trajectory(n, seed=1):
    """A hand-held-like trajectory over 100 s that revisits its poses (periods of 5, 10 and 20 s),
    with 1 mm and 0.1 degree of noise and q, -q at random."""
    r = np.random.default_rng(seed)
    t, w = np.linspace(0, 100, n), 2 * np.pi
    p = np.stack([0.3 * np.sin(w * t / 10), 0.2 * np.cos(w * t / 5), 0.1 * np.sin(w * t / 20)], 1)
    a, b = 0.8 * np.sin(w * t / 10) + r.normal(0, 2e-3, n), 0.5 * np.cos(w * t / 20)
    q = np.stack([np.sin(a / 2) * np.cos(b), np.sin(a / 2) * np.sin(b), 0.1 * np.sin(w * t / 5), np.cos(a / 2)], 1)
    q = q / np.linalg.norm(q, axis=1, keepdims=True) * np.where(r.random(n) < 0.3, -1, 1)[:, None]
    return np.concatenate([p + r.normal(0, 1e-3, (n, 3)), q], 1)


@pytest.mark.parametrize("case", ["random", "trajectory", "ties", "one_place"])
def test_the_leaf_search_finds_what_every_pair_finds_ties_included(monkeypatch, case):
    import eventpose.geometry as geometry

    monkeypatch.setattr(geometry, "NEAREST_BRUTE_FORCE_PAIRS", 0)  # the leaf search even for small sets
    rng = np.random.default_rng(3)
    if case == "trajectory":
        poses = revisiting_trajectory(4000)
        reference, queries = poses[:2800], poses[2800:]
    else:
        reference, queries = rng.normal(size=(3000, 7)), rng.normal(size=(1500, 7))
        reference[:, :3] *= 0.1
        if case == "ties":  # exact duplicates (the lowest index wins), queries on them, q and -q
            reference[1000:1500] = reference[:500]
            reference[1500:2000, :3], reference[1500:2000, 3:] = reference[:500, :3], -reference[:500, 3:]
            queries[:400] = reference[100:500]
        if case == "one_place":  # a camera that only turns: every position the same
            reference[:, :3], queries[:, :3] = 0.0, 0.0
    index = geometry.nearest_pose_index(reference, queries)
    np.testing.assert_array_equal(index, every_pair_reference(reference, queries))


def test_nearest_pose_index_is_not_quadratic(monkeypatch):
    """inspect's revisit statistics on a long trajectory: the pairs compared grow with the poses,
    not with their square (30k poses: under 2 % of the 190M pairs)."""
    import eventpose.geometry as geometry

    compared = []
    distances = geometry._pose_distances

    def counting(a, b):
        d = distances(a, b)
        compared.append(d.size)
        return d

    monkeypatch.setattr(geometry, "_pose_distances", counting)
    poses = revisiting_trajectory(30_000)
    reference, queries = poses[:21_000], poses[21_000:]
    index = geometry.nearest_pose_index(reference, queries)
    assert sum(compared) < 0.02 * len(reference) * len(queries)
    sample = np.random.default_rng(0).choice(len(queries), 200, replace=False)
    np.testing.assert_array_equal(index[sample], every_pair_reference(reference, queries[sample]))


@pytest.mark.slow
def test_nearest_pose_index_of_200k_poses():
    """200k poses (140k references, 60k queries; every pair: 8.4e9): a few seconds, the sampled
    answers those of every pair."""
    import eventpose.geometry as geometry

    poses = revisiting_trajectory(200_000)
    reference, queries = poses[:140_000], poses[140_000:]
    index = geometry.nearest_pose_index(reference, queries)
    sample = np.random.default_rng(1).choice(len(queries), 300, replace=False)
    np.testing.assert_array_equal(index[sample], every_pair_reference(reference, queries[sample]))
