"""Ground truth like a motion capture: the noise levels, the clock offset, the dropped poses, the
exact mode, and its place in the simulation (its own stream, the stamp, the CLI)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eventpose import cli
from eventpose.errors import InputError
from eventpose.geometry import (
    quaternion_angle_deg,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_to_axis_angle,
)
from eventpose.simulate import mocap as mocap_module
from eventpose.simulate.mocap import MocapModel, apply_mocap
from eventpose.simulate.sequence import (
    simulate_sequence,
    simulation_stamp,
    simulation_streams,
    write_simulated_sequence,
)
from eventpose.types import PoseArray

SMALL = {"width": 48, "height": 36}


def _exact(m: int = 20_000, rate_hz: float = 200.0) -> PoseArray:
    """m poses on a slow spin about a tilted axis, at k / rate_hz."""
    t = np.arange(m) / rate_hz
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    half = 0.5 * 0.3 * t
    q = np.concatenate([axis * np.sin(half)[:, None], np.cos(half)[:, None]], axis=1)
    q = np.where(q[:, 3:] < 0, -q, q)
    return PoseArray(t, np.stack([np.sin(t), np.cos(t), 0.1 * t], 1), q)


def test_noise_levels_match_the_settings():
    exact = _exact()
    model = MocapModel(position_noise_m=0.002, orientation_noise_deg=0.3, time_offset_s=0.0, drop_rate=0.0)
    out = apply_mocap(exact, model, np.random.default_rng(0))
    assert len(out) == len(exact) and np.array_equal(out.t, exact.t)
    error = out.position - exact.position
    # per axis: zero mean, std = the setting (20,000 draws: within 2 %)
    np.testing.assert_allclose(error.std(axis=0), 0.002, rtol=0.02)
    assert np.all(np.abs(error.mean(axis=0)) < 0.002 * 4 / np.sqrt(len(exact)))
    # the error rotation q_true^-1 q_recorded, as a rotation vector: each component's std the
    # setting, the angle's RMS sqrt(3) times it
    delta = quaternion_multiply(quaternion_conjugate(exact.quaternion), out.quaternion)
    rotvec_deg = np.rad2deg(quaternion_to_axis_angle(delta))
    np.testing.assert_allclose(rotvec_deg.std(axis=0), 0.3, rtol=0.02)
    angle = quaternion_angle_deg(out.quaternion, exact.quaternion)
    np.testing.assert_allclose(np.sqrt(np.mean(angle ** 2)), 0.3 * np.sqrt(3), rtol=0.02)
    # unit, canonical
    np.testing.assert_allclose(np.linalg.norm(out.quaternion, axis=1), 1.0, atol=1e-12)
    assert np.all(out.quaternion[:, 3] >= 0)


def test_the_offset_shifts_every_stamp_exactly():
    exact = _exact(500)
    for offset in (0.003, -0.004):
        out = apply_mocap(exact, MocapModel(0.0, 0.0, offset, 0.0), np.random.default_rng(1))
        np.testing.assert_array_equal(out.t, exact.t + offset)
        np.testing.assert_array_equal(out.position, exact.position)  # no noise asked: none added
        np.testing.assert_allclose(out.quaternion, exact.quaternion, atol=1e-15)


def test_drops_keep_the_ends_and_no_two_neighbours():
    exact = _exact(50_000)
    out = apply_mocap(exact, MocapModel(0.0, 0.0, 0.0, 0.01), np.random.default_rng(2))
    index = np.flatnonzero(np.isin(exact.t, out.t, assume_unique=True))
    dropped = np.setdiff1d(np.arange(len(exact)), index)
    assert index[0] == 0 and index[-1] == len(exact) - 1
    # rate: 1 % of 50,000 = 500, a little less for the no-neighbours rule (1 % of drawn drops)
    assert 430 <= len(dropped) <= 560
    assert np.all(np.diff(dropped) >= 2)
    assert np.diff(out.t).max() == pytest.approx(2 / 200.0)
    assert np.all(np.diff(out.t) > 0)
    np.testing.assert_array_equal(out.position, exact.position[index])


def test_the_default_model_and_its_rng():
    model = MocapModel()
    assert (model.position_noise_m, model.orientation_noise_deg, model.time_offset_s, model.drop_rate) == \
        (0.001, 0.1, 0.003, 0.002)
    exact = _exact(3000)
    a = apply_mocap(exact, model, np.random.default_rng(5))
    b = apply_mocap(exact, model, np.random.default_rng(5))
    c = apply_mocap(exact, model, np.random.default_rng(6))
    assert np.array_equal(a.as_array(), b.as_array()) and np.array_equal(a.t, b.t)
    assert not np.array_equal(a.position[:100], c.position[:100])
    # the same seed drops the same poses at any noise level (every draw is made whatever the settings)
    quiet = apply_mocap(exact, MocapModel(position_noise_m=0.0, orientation_noise_deg=0.0), np.random.default_rng(5))
    np.testing.assert_array_equal(quiet.t, a.t)


def test_exact_mode_gives_the_poses_back():
    exact = _exact(10)
    assert MocapModel.exact().is_exact and not MocapModel().is_exact
    assert apply_mocap(exact, None, np.random.default_rng(0)) is exact
    assert apply_mocap(exact, MocapModel.exact(), np.random.default_rng(0)) is exact
    # two poses: nothing to drop
    two = exact.take(slice(0, 2))
    assert len(apply_mocap(two, MocapModel(drop_rate=0.5), np.random.default_rng(0))) == 2


@pytest.mark.parametrize("kwargs, name", [({"position_noise_m": -0.001}, "position_noise_m"),
                                          ({"orientation_noise_deg": 11.0}, "orientation_noise_deg"),
                                          ({"time_offset_s": float("nan")}, "time_offset_s"),
                                          ({"time_offset_s": -2.0}, "time_offset_s"),
                                          ({"drop_rate": 0.6}, "drop_rate"),
                                          ({"drop_rate": True}, "drop_rate")])
def test_bad_settings_name_the_setting(kwargs, name):
    with pytest.raises(InputError, match=f"mocap {name} must be"):
        MocapModel(**kwargs)


def test_the_mocap_stream_is_its_own():
    a, b = simulation_streams(3), simulation_streams(3)
    assert set(a) == {"scene", "trajectory", "thresholds", "noise", "mocap"}
    assert a["mocap"].random() == b["mocap"].random()
    first = {k: g.random() for k, g in simulation_streams(3).items()}
    assert len(set(first.values())) == len(first)  # no two streams start alike


def test_the_cli_bounds_are_the_models():
    assert cli.POSE_NOISE_MM_MAX == mocap_module.MAX_POSITION_NOISE_M * 1e3
    assert cli.POSE_NOISE_DEG_MAX == mocap_module.MAX_ORIENTATION_NOISE_DEG
    assert cli.POSE_OFFSET_MS_MAX == mocap_module.MAX_TIME_OFFSET_S * 1e3
    assert cli.POSE_DROP_MAX == mocap_module.MAX_DROP_RATE
    defaults = MocapModel()
    assert (cli.POSE_NOISE_MM_DEFAULT * 1e-3, cli.POSE_NOISE_DEG_DEFAULT, cli.POSE_OFFSET_MS_DEFAULT * 1e-3,
            cli.POSE_DROP_DEFAULT) == (defaults.position_noise_m, defaults.orientation_noise_deg,
                                       defaults.time_offset_s, defaults.drop_rate)


@pytest.mark.parametrize("argv, message", [(["--pose-noise-mm", "-1"], "--pose-noise-mm must be a number of mm"),
                                           (["--pose-drop", "0.7"], "--pose-drop must be a fraction from 0 to 0.5"),
                                           (["--pose-offset-ms", "nan"], "--pose-offset-ms must be"),
                                           (["--pose-noise-deg", "x"], "--pose-noise-deg must be")])
def test_the_cli_refuses_bad_mocap_options_at_parse_time(tmp_path, capsys, argv, message):
    assert cli.main(["simulate", str(tmp_path / "x"), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_the_cli_builds_the_model(tmp_path):
    parser = cli.build_parser()
    args = parser.parse_args(["simulate-suite", str(tmp_path), "--pose-noise-mm", "2", "--pose-offset-ms", "-5"])
    assert cli._mocap_model(args) == MocapModel(position_noise_m=0.002, time_offset_s=-0.005)
    assert cli._mocap_model(parser.parse_args(["simulate", "x"])) == MocapModel()
    assert cli._mocap_model(parser.parse_args(["simulate", "x", "--exact-groundtruth"])) is None
    with pytest.raises(InputError, match="--exact-groundtruth takes no mocap settings.*--pose-drop"):
        cli._mocap_model(parser.parse_args(["simulate", "x", "--exact-groundtruth", "--pose-drop", "0.1"]))


@pytest.mark.slow
def test_the_events_do_not_move_with_the_mocap_and_the_stamp_records_it(tmp_path):
    exact = simulate_sequence("shapes", "6dof", 0.05, seed=4, mocap=None, **SMALL)
    noisy = simulate_sequence("shapes", "6dof", 0.05, seed=4, mocap=MocapModel(0.01, 1.0, 0.002, 0.2), **SMALL)
    for name in ("t", "x", "y", "p"):
        assert np.array_equal(getattr(exact.events, name), getattr(noisy.events, name))
    # exact: today's 200 Hz poses, exactly
    np.testing.assert_array_equal(exact.poses.t, np.arange(11) / 200.0)
    assert np.all(np.isin(noisy.poses.t, exact.poses.t + 0.002))
    assert len(noisy.poses) < 11 and noisy.poses.t[0] == 0.002
    default = simulate_sequence("shapes", "6dof", 0.05, seed=4, **SMALL)
    np.testing.assert_array_equal(default.events.t, exact.events.t)
    np.testing.assert_allclose(default.poses.t[:3], np.arange(3) / 200.0 + 0.003)

    folder = write_simulated_sequence(tmp_path / "a", "shapes", "6dof", 0.02, seed=4, **SMALL)
    assert simulation_stamp(folder)["mocap"] == MocapModel().to_dict()
    folder = write_simulated_sequence(tmp_path / "b", "shapes", "6dof", 0.02, seed=4, mocap=None, **SMALL)
    assert simulation_stamp(folder)["mocap"] is None
    folder = write_simulated_sequence(tmp_path / "c", "shapes", "6dof", 0.02, seed=4,
                                      mocap=MocapModel(drop_rate=0.0), **SMALL)
    assert json.loads((folder / "simulation.json").read_text())["mocap"]["drop_rate"] == 0.0
