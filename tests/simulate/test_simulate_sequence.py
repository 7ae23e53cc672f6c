"""Simulated sequences end to end: determinism, the ECD layout read back through eventpose.io,
the suite, and the CLI."""

from __future__ import annotations

import logging
import warnings

import numpy as np
import pytest

from eventpose.cli import main
from eventpose.data.splits import PAPER_NOVEL_SPLIT, PAPER_RANDOM_SPLIT
from eventpose.errors import InputError
from eventpose.io import read_sequence
from eventpose.simulate import (
    SUITE,
    EventSimulatorConfig,
    default_calibration,
    simulate_sequence,
    simulate_suite,
    simulation_stamp,
    write_simulated_sequence,
)
from eventpose.types import Calibration

SMALL = {"width": 48, "height": 36}


@pytest.fixture(scope="module")
def small_seq():
    return simulate_sequence("shapes", "6dof", 0.2, seed=5, **SMALL)


@pytest.mark.slow
def test_sequence_contents(small_seq):
    seq = small_seq
    assert seq.name == "shapes_6dof" and seq.shape == (36, 48)
    assert seq.calibration == default_calibration(48, 36)
    # the default mocap model's ground truth: 200 Hz stamps 3 ms late, a pose dropped now and then
    assert np.all(np.isin(np.round(seq.poses.t - 0.003, 9), np.round(np.arange(41) / 200.0, 9)))
    assert len(seq.poses) >= 39 and seq.poses.t[0] == 0.003
    ev = seq.events
    assert len(ev) > 1000
    assert np.all(np.diff(ev.t) >= 0) and ev.t[0] > 0 and ev.t[-1] <= 0.2
    assert ev.x.max() < 48 and ev.y.max() < 36
    # events per pixel per second where the real DAVIS240C sequences are (0.2-5 M events/s over
    # 43,200 pixels is about 5-115); this small sensor's pixels see more of the wall each
    rate = len(ev) / 0.2 / (48 * 36)
    assert 2.0 < rate < 500.0


def test_default_calibration_is_the_dataset_davis240c():
    # generator version 3: the dataset's calib.txt, lens distortion included (was an ideal pinhole)
    cal = default_calibration()
    assert (cal.fx, cal.fy, cal.cx, cal.cy) == (199.092366542, 198.82882047, 132.192071378, 110.712660011)
    assert cal.distortion == (-0.368436311798, 0.150947243557, -0.000296130534385, -0.000759431726241, 0.0)


@pytest.mark.slow
def test_determinism_by_seed(small_seq):
    again = simulate_sequence("shapes", "6dof", 0.2, seed=5, **SMALL)
    for name in ("t", "x", "y", "p"):
        assert np.array_equal(getattr(again.events, name), getattr(small_seq.events, name))
    assert np.array_equal(again.poses.as_array(), small_seq.poses.as_array())
    other = simulate_sequence("shapes", "6dof", 0.2, seed=6, **SMALL)
    assert len(other.events) != len(small_seq.events) or not np.array_equal(other.events.t, small_seq.events.t)
    assert not np.allclose(other.poses.as_array(), small_seq.poses.as_array())


@pytest.mark.slow
def test_rate_option():
    seq = simulate_sequence("poster", "translation", 0.1, seed=0, rate_hz=50.0, mocap=None, **SMALL)
    np.testing.assert_allclose(seq.poses.t, np.arange(6) / 50.0)


@pytest.mark.slow
def test_round_trip_through_io_without_warnings(tmp_path, caplog):
    out = tmp_path / "shapes_rotation"
    config = EventSimulatorConfig(shot_noise_rate_hz=1.0)
    path = write_simulated_sequence(out, "shapes", "rotation", 0.1, seed=2, config=config, **SMALL)
    assert path == out
    assert {p.name for p in out.iterdir()} >= {"events.txt", "groundtruth.txt", "calib.txt"}
    expected = simulate_sequence("shapes", "rotation", 0.1, seed=2, config=config, **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with caplog.at_level(logging.WARNING):
            seq = read_sequence(out, use_cache=False)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert seq.shape == (36, 48)
    assert np.array_equal(seq.events.x, expected.events.x) and np.array_equal(seq.events.y, expected.events.y)
    assert np.array_equal(seq.events.p, expected.events.p)
    np.testing.assert_allclose(seq.events.t, expected.events.t, atol=1e-9)
    np.testing.assert_allclose(seq.poses.as_array(), expected.poses.as_array(), atol=1e-9)
    assert isinstance(seq.calibration, Calibration)
    np.testing.assert_allclose(seq.calibration.camera_matrix(), expected.calibration.camera_matrix())
    assert seq.calibration.distortion == expected.calibration.distortion and seq.calibration.distortion[0] < 0


def test_bad_input():
    with pytest.raises(InputError, match="unknown scene"):
        simulate_sequence("forest", "6dof", 1.0, seed=0)
    with pytest.raises(InputError, match="unknown motion"):
        simulate_sequence("shapes", "hover", 1.0, seed=0)
    with pytest.raises(InputError, match="duration"):
        simulate_sequence("shapes", "6dof", -1.0, seed=0)
    with pytest.raises(InputError, match="rate"):
        simulate_sequence("shapes", "6dof", 1.0, seed=0, rate_hz=0.0)


@pytest.mark.slow
def test_suite_names_and_layout(tmp_path):
    assert set(PAPER_RANDOM_SPLIT) | set(PAPER_NOVEL_SPLIT) == set(SUITE)
    assert PAPER_RANDOM_SPLIT == ("shapes_rotation", "boxes_translation", "shapes_translation", "dynamic_6dof",
                                  "hdr_poster", "poster_translation")
    assert PAPER_NOVEL_SPLIT == ("shapes_rotation", "shapes_translation", "shapes_6dof")
    folders = simulate_suite(tmp_path, 0.03, seed=1, names=("shapes_rotation", "shapes_translation"), **SMALL)
    assert [f.name for f in folders] == ["shapes_rotation", "shapes_translation"]
    a, b = (read_sequence(f, use_cache=False) for f in folders)
    assert a.name == "shapes_rotation" and len(a.events) > 0 and len(b.events) > 0
    # same scene, different trajectories
    assert not np.allclose(a.poses.as_array(), b.poses.as_array())
    with pytest.raises(InputError, match="unknown suite sequence"):
        simulate_suite(tmp_path, 0.03, names=("shapes_wobble",))


@pytest.mark.slow
def test_simulated_folders_carry_the_generator_version(tmp_path):
    from eventpose.simulate import GENERATOR_VERSION

    (folder,) = simulate_suite(tmp_path, 0.03, seed=1, names=("shapes_6dof",), **SMALL)
    stamp = simulation_stamp(folder)
    assert stamp["generator_version"] == GENERATOR_VERSION and (stamp["scene"], stamp["motion"]) == ("shapes", "6dof")
    assert stamp["duration_s"] == 0.03 and stamp["seed"] != 1  # the member's own seed, drawn from the suite's
    # the sensor's settings and the calibration, distortion included
    assert stamp["sensor"] == EventSimulatorConfig().as_dict() and stamp["sensor"]["refractory_s"] > 0
    cal = default_calibration(48, 36)
    assert stamp["calibration"] == [cal.fx, cal.fy, cal.cx, cal.cy, *cal.distortion]
    assert simulation_stamp(tmp_path) is None  # no stamp: not simulated, or before stamps
    (tmp_path / "simulation.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="generator_version"):
        simulation_stamp(tmp_path)


@pytest.mark.slow
def test_cli_simulate(tmp_path, capsys):
    out = tmp_path / "sim"
    rc = main(["simulate", str(out), "--scene", "shapes", "--motion", "6dof", "--duration", "0.03", "--seed", "3",
               "--rate", "100", "--no-progress"])
    assert rc == 0
    assert str(out) in capsys.readouterr().out
    seq = read_sequence(out, use_cache=False)
    assert seq.shape == (180, 240) and len(seq.poses) == 4 and len(seq.events) > 0
    assert seq.calibration == default_calibration()  # calib.txt carries the lens distortion


def test_cli_bad_scene(tmp_path, capsys):
    rc = main(["simulate", str(tmp_path / "x"), "--scene", "forest", "--duration", "0.01"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("eventpose: error:") and "forest" in err and "Traceback" not in err


@pytest.mark.slow
def test_optional_frames(tmp_path):
    out = write_simulated_sequence(tmp_path / "f", "dynamic", "6dof", 0.1, seed=0, frames_hz=20.0, **SMALL)
    lines = (out / "images.txt").read_text().splitlines()
    assert len(lines) == 3 and lines[1].split() == ["0.050000000", "images/frame_00000001.png"]
    import cv2

    frame = cv2.imread(str(out / "images" / "frame_00000002.png"), cv2.IMREAD_UNCHANGED)
    assert frame.shape == (36, 48) and frame.dtype == np.uint8 and frame.std() > 5


@pytest.mark.slow
def test_a_simulation_never_writes_over_a_folder_that_holds_anything(tmp_path):
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "events.txt").write_text("0.001 1 2 1\n")
    with pytest.raises(InputError, match=r"rec: holds events.txt already: give --force"):
        write_simulated_sequence(tmp_path / "rec", "shapes", "rotation", 0.03, seed=0, **SMALL)
    assert (tmp_path / "rec" / "events.txt").read_text() == "0.001 1 2 1\n"
    suite = simulate_suite(tmp_path / "suite", 0.03, names=("shapes_rotation",), **SMALL)
    with pytest.raises(InputError, match="shapes_rotation: holds calib.txt, events.txt"):
        simulate_suite(tmp_path / "suite", 0.03, names=("shapes_6dof", "shapes_rotation"), **SMALL)
    assert sorted(p.name for p in (tmp_path / "suite").iterdir()) == ["shapes_rotation"]  # nothing simulated
    again = simulate_suite(tmp_path / "suite", 0.03, names=("shapes_rotation",), force=True, **SMALL)
    assert again == suite and simulation_stamp(suite[0])["duration_s"] == 0.03
