"""Event simulator units: threshold crossings, event generation invariants, rendering geometry,
trajectories. Small sensors and short durations keep the whole file to a few seconds."""

from __future__ import annotations

import numpy as np
import pytest

from eventpose.geometry import (
    quaternion_to_matrix,
)
from eventpose.simulate.esim import (
    EventSimulatorConfig,
    sample_contrast_thresholds,
    simulate_events,
    threshold_crossings,
)
from eventpose.simulate.render import SceneRenderer
from eventpose.simulate.scene import SCENES, Scene, build_scene, make_wall
from eventpose.simulate.sequence import default_calibration
from eventpose.simulate.trajectory import (
    HOME_POSITION,
    HOME_ROTATION,
    MOTION_SPECS,
    MOTIONS,
    make_trajectory,
)
from eventpose.types import Calibration

W, H = 48, 36
QUIET = EventSimulatorConfig.ideal()


@pytest.fixture(scope="module")
def shapes_scene() -> Scene:
    return build_scene("shapes", np.random.default_rng(0))


# ------------------------------------------------------------------------------ crossings (golden)
def test_threshold_crossings_hand_computed():
    # pixel 0 rises 0 -> 0.5 with C+ = 0.2: levels 0.2 and 0.4, at 0.4 and 0.8 of the step
    # pixel 1 falls 0.1 -> -0.28 from reference 0.05 with C- = 0.1: levels -0.05, -0.15, -0.25
    # pixel 2 moves by less than its threshold: no event
    prev = np.array([0.0, 0.1, 0.0], np.float32)
    new = np.array([0.5, -0.28, 0.15], np.float32)
    ref = np.array([0.0, 0.05, 0.0], np.float32)
    c_pos = np.array([0.2, 0.2, 0.2], np.float32)
    c_neg = np.array([0.2, 0.1, 0.2], np.float32)
    pixel, pol, frac, active, new_ref = threshold_crossings(prev, new, ref, c_pos, c_neg)
    assert pixel.tolist() == [0, 0, 1, 1, 1]
    assert pol.tolist() == [1, 1, -1, -1, -1]
    np.testing.assert_allclose(frac, [0.4, 0.8, 0.15 / 0.38, 0.25 / 0.38, 0.35 / 0.38], atol=1e-6)
    assert active.tolist() == [0, 1]
    np.testing.assert_allclose(new_ref, [0.4, -0.25], atol=1e-6)
    # inputs untouched
    assert ref.tolist() == pytest.approx([0.0, 0.05, 0.0])


def test_threshold_crossings_none():
    z = np.zeros(4, np.float32)
    c = np.full(4, 0.2, np.float32)
    pixel, pol, frac, active, new_ref = threshold_crossings(z, z + 0.1, z, c, c)
    assert pixel.size == pol.size == frac.size == active.size == new_ref.size == 0


def test_config_validation():
    with pytest.raises(ValueError, match="min_dt_s"):
        EventSimulatorConfig(min_dt_s=1e-2, max_dt_s=1e-3)
    with pytest.raises(ValueError, match="refractory_s"):
        EventSimulatorConfig(refractory_s=-1.0)


# -------------------------------------------------------------------------- event generation
def _moving_grating(t: float) -> np.ndarray:
    """A drifting, brightening sinusoidal grating: log intensity (H, W) at t s."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    return (0.8 * np.sin(0.3 * x + 0.2 * y - 40.0 * t) + 0.5 * t).astype(np.float32)


def test_polarity_sum_matches_log_change_synthetic():
    rng = np.random.default_rng(1)
    config = EventSimulatorConfig.ideal(contrast_threshold_sigma_pos=0.03, contrast_threshold_sigma_neg=0.03)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    ev = simulate_events(_moving_grating, 0.0, 0.2, c_pos, c_neg, config, rng)
    assert len(ev) > 1000
    pixel = ev.y.astype(np.int64) * W + ev.x
    weight = np.where(ev.p > 0, c_pos.ravel()[pixel], -c_neg.ravel()[pixel])
    total = np.bincount(pixel, weights=weight, minlength=H * W)
    change = (_moving_grating(0.2) - _moving_grating(0.0)).ravel()
    c_max = np.maximum(c_pos, c_neg).ravel()
    assert np.all(np.abs(total - change) < c_max + 1e-5)


def test_polarity_sum_matches_rendered_log_change(shapes_scene):
    """One pixel of a rendered scene (and in fact all of them): sum(p * C) tracks the change of
    rendered log intensity between start and end to within one threshold."""
    cal = default_calibration(W, H)
    traj = make_trajectory("rotation", 0.3, np.random.default_rng(2))  # quick from the start
    renderer = SceneRenderer(shapes_scene, cal, W, H)

    def render_log(t):
        r, c = traj.pose_matrix(t)
        return renderer.render_log(r, c, t, QUIET.log_eps)

    rng = np.random.default_rng(3)
    c_pos, c_neg = sample_contrast_thresholds((H, W), QUIET, rng)
    ev = simulate_events(render_log, 0.0, 0.3, c_pos, c_neg, QUIET, rng)
    change = (render_log(0.3) - render_log(0.0)).ravel()
    pixel = ev.y.astype(np.int64) * W + ev.x
    weight = np.where(ev.p > 0, c_pos.ravel()[pixel], -c_neg.ravel()[pixel])
    total = np.bincount(pixel, weights=weight, minlength=H * W)
    busiest = int(np.argmax(np.bincount(pixel, minlength=H * W)))
    assert np.bincount(pixel, minlength=H * W)[busiest] >= 5
    assert abs(total[busiest] - change[busiest]) < max(c_pos.ravel()[busiest], c_neg.ravel()[busiest])
    assert np.all(np.abs(total - change) < np.maximum(c_pos, c_neg).ravel() + 1e-5)


def test_refractory_noise_quantisation_and_order():
    rng = np.random.default_rng(4)
    config = EventSimulatorConfig(shot_noise_rate_hz=50.0, refractory_s=5e-4)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    ev = simulate_events(_moving_grating, 0.0, 0.2, c_pos, c_neg, config, rng)
    assert np.all(np.diff(ev.t) >= 0)
    assert ev.t.min() > 0 and ev.t.max() <= 0.2 + 1e-12
    ticks = ev.t * 1e6
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-6)  # 1 us resolution
    pixel = ev.y.astype(np.int64) * W + ev.x
    order = np.lexsort((ev.t, pixel))
    same = pixel[order][1:] == pixel[order][:-1]
    gaps = np.diff(ev.t[order])[same]
    assert gaps.min() >= 5e-4 - 1e-9
    assert set(np.unique(ev.p).tolist()) == {-1, 1}


def test_noise_only_rate():
    """A static scene gives only background activity, at about the configured rate."""
    rng = np.random.default_rng(5)
    config = EventSimulatorConfig.ideal(shot_noise_rate_hz=20.0)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    ev = simulate_events(lambda t: np.zeros((H, W), np.float32), 0.0, 1.0, c_pos, c_neg, config, rng)
    expected = 20.0 * H * W
    assert abs(len(ev) - expected) < 5 * np.sqrt(expected)
    assert abs(np.mean(ev.p > 0) - 0.5) < 0.05


def test_adaptive_step_bounds_change_per_sample(shapes_scene):
    """The samples the simulator asks for are fine enough that log intensity rarely changes by
    more than the threshold between two of them."""
    cal = default_calibration(W, H)
    traj = make_trajectory("rotation", 0.2, np.random.default_rng(6))
    renderer = SceneRenderer(shapes_scene, cal, W, H)
    times = []

    def render_log(t):
        times.append(t)
        r, c = traj.pose_matrix(t)
        return renderer.render_log(r, c, t)

    rng = np.random.default_rng(7)
    c_pos, c_neg = sample_contrast_thresholds((H, W), QUIET, rng)
    simulate_events(render_log, 0.0, 0.2, c_pos, c_neg, QUIET, rng)
    times = np.array(times)
    assert np.all(np.diff(times) > 0) and times[-1] == 0.2
    assert np.diff(times).min() >= QUIET.min_dt_s * 0.099 and np.diff(times).max() <= QUIET.max_dt_s + 1e-12
    logs = [renderer.render_log(*traj.pose_matrix(t), t) for t in times[:200]]
    jumps = np.array([np.abs(b - a).max() for a, b in zip(logs[:-1], logs[1:])])
    assert np.median(jumps) < 0.5 * QUIET.contrast_threshold_pos * 1.5
    assert np.mean(jumps < QUIET.contrast_threshold_pos) > 0.9


# -------------------------------------------------------------------------------- rendering
@pytest.mark.slow
@pytest.mark.parametrize("lens", ["pinhole", "distorted"])
def test_reprojection_of_a_bright_dot(lens):
    """A dot on the wall renders where cv2.projectPoints of R^T (X - c) with the calibration's
    distortion says (K R^T (X - c) for the pinhole), with R, c from the ground-truth poses."""
    import cv2

    rows, cols = 600, 800
    texel = 0.004
    yy, xx = np.mgrid[0:rows, 0:cols]
    dot_rc = (310.0, 455.0)
    tex = 0.05 + 0.9 * np.exp(-((yy - dot_rc[0]) ** 2 + (xx - dot_rc[1]) ** 2) / (2 * 3.0**2))
    wall = make_wall(tex.astype(np.float32), texel)
    scene = Scene("dot", wall)
    X = wall.world_points(np.array([[dot_rc[1], dot_rc[0]]]))[0]
    cal = default_calibration()
    if lens == "pinhole":
        cal = Calibration(cal.fx, cal.fy, cal.cx, cal.cy)
    else:
        assert cal.distortion[0] < -0.3  # the dataset's barrel lens
    renderer = SceneRenderer(scene, cal, 240, 180)
    traj = make_trajectory("6dof", 2.0, np.random.default_rng(8))
    poses = traj.poses(np.linspace(0.0, 2.0, 41))
    K = cal.camera_matrix()
    checked = 0
    for position, quaternion, t in zip(poses.position, poses.quaternion, poses.t):
        R = quaternion_to_matrix(quaternion)
        x_cam = R.T @ (X - position)
        u = cv2.projectPoints(x_cam.reshape(1, 3), np.zeros(3), np.zeros(3), K, np.array(cal.distortion))[0].ravel()
        if not (10 <= u[0] <= 229 and 10 <= u[1] <= 169):
            continue
        r_traj, c_traj = traj.pose_matrix(t)
        img = renderer.render(r_traj, c_traj, t)
        y0, x0 = np.unravel_index(np.argmax(img), img.shape)
        win = img[y0 - 4:y0 + 5, x0 - 4:x0 + 5] - 0.05
        wy, wx = np.mgrid[y0 - 4:y0 + 5, x0 - 4:x0 + 5]
        peak = np.array([(wx * win).sum() / win.sum(), (wy * win).sum() / win.sum()])
        pinhole = (K @ x_cam)[:2] / x_cam[2]
        assert np.linalg.norm(peak - u) < 1.0, (t, peak, u)
        if lens == "distorted" and np.linalg.norm(pinhole - cal.camera_matrix()[:2, 2]) > 60:
            assert np.linalg.norm(peak - pinhole) > 2.0  # far out, the lens moves the dot visibly
        checked += 1
    assert checked >= 10


def test_home_view_is_upright_and_centred():
    """At the home pose the camera looks at the wall centre along +y; camera x is world +x and
    camera y (down) is world -z."""
    assert np.allclose(HOME_ROTATION @ [0, 0, 1], [0, 1, 0])
    assert np.allclose(HOME_ROTATION @ [1, 0, 0], [1, 0, 0])
    assert np.allclose(HOME_ROTATION @ [0, 1, 0], [0, 0, -1])
    assert np.isclose(np.linalg.det(HOME_ROTATION), 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_scenes_render(name):
    scene = build_scene(name, np.random.default_rng(9))
    renderer = SceneRenderer(scene, default_calibration(W, H), W, H)
    a = renderer.render(HOME_ROTATION, HOME_POSITION, 0.0)
    b = renderer.render(HOME_ROTATION, HOME_POSITION, 0.5)
    assert a.shape == (H, W) and a.dtype == np.float32
    assert np.all(np.isfinite(a)) and a.min() > 0 and a.max() <= 1.0 + 1e-5
    assert a.std() > 0.02  # textured
    assert np.array_equal(a, b) == (name != "dynamic")  # only the dynamic scene moves on its own
    if name == "boxes":
        assert len(scene.groups) >= 5


# ------------------------------------------------------------------------------ trajectories
@pytest.mark.slow
@pytest.mark.parametrize("motion", MOTIONS)
def test_trajectory_meets_its_targets(motion):
    """Each archetype's calibrated statistics equal the real recording's (within the calibration's
    tolerance), its tails lie near them, the camera stays in front of the wall, and the novel
    split's test part revisits the training part."""
    from eventpose.evaluation.motion import motion_statistics

    duration = 30.0
    spec = MOTION_SPECS[motion]
    poses = make_trajectory(motion, duration, np.random.default_rng(10)).poses(np.arange(0.0, duration + 1e-9, 0.005))
    stats = motion_statistics(poses)
    assert stats["angle_to_mean_deg"]["median"] == pytest.approx(spec.angle_median_deg, rel=0.1)
    assert stats["swings_per_s_rotation"] == pytest.approx(spec.rotation_swings_per_s, rel=0.2)
    np.testing.assert_allclose(stats["position_std_m"], spec.position_std_m, rtol=0.15)
    assert stats["linear_speed_m_s"]["median"] == pytest.approx(spec.linear_speed_median_m_s, rel=0.15)
    if spec.position_swings_per_s is not None:
        assert stats["swings_per_s_position"] == pytest.approx(spec.position_swings_per_s, rel=0.25)
    if motion == "rotation":  # the jitter band can only add speed: where it is off, the speed is what it is
        assert stats["angular_speed_deg_s"]["median"] == pytest.approx(spec.angular_speed_median_deg_s, rel=0.15)
    # tails: heavier than the medians, as the real recordings'
    assert stats["angle_to_mean_deg"]["p95"] > 1.8 * stats["angle_to_mean_deg"]["median"]
    assert stats["angular_speed_deg_s"]["p95"] > 2.0 * stats["angular_speed_deg_s"]["median"]
    # the speed ramp: the last 30 % faster than the first 70 %
    assert 1.2 < stats["speed_ratio_rotation"] < 3.5
    distance_to_wall = -poses.position[:, 1]
    assert distance_to_wall.min() >= 0.35
    assert np.all(poses.quaternion[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(poses.quaternion, axis=1), 1.0, atol=1e-12)
    assert stats["revisit_share"] > (0.3 if motion == "rotation" else 0.01)


@pytest.mark.slow
def test_trajectory_is_seeded_and_not_periodic():
    a = make_trajectory("6dof", 4.0, np.random.default_rng(11))
    b = make_trajectory("6dof", 4.0, np.random.default_rng(11))
    c = make_trajectory("6dof", 4.0, np.random.default_rng(12))
    t = np.linspace(0, 4, 801)
    assert np.array_equal(a.poses(t).as_array(), b.poses(t).as_array())
    assert not np.allclose(a.poses(t).as_array(), c.poses(t).as_array())
    # each axis mixes several incommensurate frequencies: no single dominant line, no repeat
    assert a.main.frequency.shape[1] >= 3 and np.unique(np.round(a.main.frequency, 9)).size == a.main.frequency.size
    off = a.offsets(t)
    assert np.all(off.std(axis=0) > 0)


@pytest.mark.slow
@pytest.mark.parametrize("motion", MOTIONS)
def test_short_trajectory_is_the_start_of_a_long_one(motion):
    short = make_trajectory(motion, 2.0, np.random.default_rng(5))
    long = make_trajectory(motion, 20.0, np.random.default_rng(5))
    t = np.linspace(0, 2, 201)
    np.testing.assert_allclose(short.poses(t).as_array(), long.poses(t).as_array(), atol=1e-12)
    assert short.duration_s == 2.0


def _speed_stats(spec, seed: int = 21, duration: float = 30.0) -> dict:
    from eventpose.evaluation.motion import motion_statistics

    traj = make_trajectory("6dof", duration, np.random.default_rng(seed), spec=spec)
    return motion_statistics(traj.poses(np.arange(0.0, duration + 1e-9, 0.005)))


@pytest.mark.slow
def test_speed_evenness_thins_the_speed_tail():
    """Pacing the phase by the path's own speed (evenness a) leaves the calibrated median and
    thins the tail: the 95th percentile and the maximum come nearer the median."""
    from dataclasses import replace

    spec = replace(MOTION_SPECS["translation"], speed_evenness=(0.0, 0.0))
    plain = _speed_stats(spec)["linear_speed_m_s"]
    even = _speed_stats(replace(spec, speed_evenness=(0.0, 0.8)))["linear_speed_m_s"]
    assert even["median"] == pytest.approx(plain["median"], rel=0.15)
    assert even["p95"] / even["median"] < 0.9 * plain["p95"] / plain["median"]
    assert even["max"] / even["median"] < 0.9 * plain["max"] / plain["median"]


@pytest.mark.slow
def test_envelope_pacing_makes_the_wide_swings_the_quick_ones():
    """With envelope pacing the rotation's phase runs faster while its envelope is wide: for the
    same median angle, the median angular speed falls against its 95th percentile."""
    from dataclasses import replace

    spec = replace(MOTION_SPECS["6dof"], envelope_pacing=(0.0, 0.0))
    plain = _speed_stats(spec)["angular_speed_deg_s"]
    paced = _speed_stats(replace(spec, envelope_pacing=(1.5, 0.0)))["angular_speed_deg_s"]
    assert paced["p95"] / paced["median"] > 1.2 * plain["p95"] / plain["median"]


@pytest.mark.slow
def test_envelope_limit_bounds_the_log_envelope():
    from dataclasses import replace

    spec = replace(MOTION_SPECS["6dof"], envelope_limit=1.5)
    traj = make_trajectory("6dof", 20.0, np.random.default_rng(3), spec=spec)
    t = np.linspace(0.0, 20.0, 4001)
    log_env = traj.log_envelope(np.broadcast_to(t[:, None], (len(t), 6)))
    assert np.all(np.abs(log_env) <= 1.5 * traj.envelope_sigma + 1e-12)
    free = replace(traj, envelope_limit=None).log_envelope(np.broadcast_to(t[:, None], (len(t), 6)))
    small = np.abs(free) < 0.3 * traj.envelope_sigma  # near zero the soft limit is the identity
    np.testing.assert_allclose(log_env[small], free[small], rtol=0.05, atol=1e-9)


@pytest.mark.slow
def test_pose_matrix_matches_poses():
    traj = make_trajectory("6dof", 3.0, np.random.default_rng(13))
    for t in (0.0, 1.234, 3.0):
        r, c = traj.pose_matrix(t)
        p = traj.poses(np.array([t]))
        np.testing.assert_allclose(r, quaternion_to_matrix(p.quaternion[0]), atol=1e-12)
        np.testing.assert_allclose(c, p.position[0], atol=1e-12)


def test_bad_motion():
    from eventpose.errors import InputError

    with pytest.raises(InputError, match="unknown motion"):
        make_trajectory("wobble", 1.0, np.random.default_rng(0))
    with pytest.raises(InputError, match="duration"):
        make_trajectory("6dof", 0.0, np.random.default_rng(0))


@pytest.mark.slow
def test_render_is_finite_where_the_view_grazes_the_wall():
    """A view whose horizon runs through a pixel (here yaw 94.54 deg, pitch 0.3 deg from the home
    view) made warpPerspective return NaN there, and the event simulator wrote NaN times."""
    import cv2

    renderer = SceneRenderer(build_scene("hdr", np.random.default_rng(0)), default_calibration(), 240, 180)
    for yaw in (94.54, 90.0, 89.5, 95.0):
        rot, _ = cv2.Rodrigues(np.radians([0.3, yaw, 0.0]))
        image = renderer.render_log(HOME_ROTATION @ rot, HOME_POSITION, 0.0)
        assert np.isfinite(image).all()
