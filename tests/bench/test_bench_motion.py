"""benchmarks.bench_motion: the real figures computed from a ground-truth file (``--real``) and
the band check counted per suite seed. Fast: a synthetic trajectory written here, the suite's
trajectories alone (no rendering), no third-party data."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import bench_motion as bm  # noqa: E402

RATE_DEG_S = 90.0


def _rotation_groundtruth(folder: Path, duration_s: float = 1.0, hz: float = 200.0) -> Path:
    """A camera standing at (1, 2, 3) m turning about z at RATE_DEG_S for ``duration_s``: every
    50 ms apart pair of poses is 4.5 deg apart, so every angular speed is 90 deg/s; nothing moves."""
    t = np.arange(0.0, duration_s + 0.5 / hz, 1.0 / hz)
    half = np.radians(RATE_DEG_S * t) / 2
    lines = [f"{ti:.6f} 1.0 2.0 3.0 0.0 0.0 {np.sin(h):.12f} {np.cos(h):.12f}" for ti, h in zip(t, half)]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "groundtruth.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_real_figures_of_a_known_rotation(tmp_path):
    path = _rotation_groundtruth(tmp_path / "spin")
    f = bm.real_figures(path)
    assert bm.recording_name(path) == "spin"
    assert set(bm.REAL_KEYS) <= set(f)
    assert f["angular_speed_deg_s"] == pytest.approx((RATE_DEG_S,) * 3, rel=1e-6)
    assert f["linear_speed_m_s"] == pytest.approx((0.0,) * 3, abs=1e-12)
    assert f["position_std_m"] == pytest.approx((0.0,) * 3, abs=1e-12)
    # angles spread evenly over 0..90 deg about the mean rotation (45 deg): the max is 45 deg
    assert f["angle_to_mean_deg"][2] == pytest.approx(45.0, abs=0.3)
    # novel split: test angles 63..90, the oracle's nearest training pose at 63 (median error 13.5 deg),
    # the mean training rotation at 31.5 (median error 45 deg); no position error: no position ratio
    assert f["oracle_to_mean_orientation"] == pytest.approx(13.5 / 45.0, abs=0.01)
    assert f["oracle_to_mean_position"] is None
    assert f["num_poses"] == 201 and f["duration_s"] == pytest.approx(1.0)
    entry = bm.format_real("spin", f)
    assert entry.startswith('"spin": {') and '"angular_speed_deg_s": (90.0, 90.0, 90.0)' in entry


def test_novel_split_ratios_agree_with_motion_statistics(tmp_path):
    from eventpose.evaluation.motion import motion_statistics
    from eventpose.io.ecd import read_groundtruth

    t = np.arange(0.0, 4.0, 0.005)
    rng = np.random.default_rng(0)
    position = np.cumsum(rng.normal(0, 0.002, (len(t), 3)), axis=0)
    half = np.radians(30.0 * np.sin(2 * np.pi * 0.7 * t)) / 2
    lines = [f"{ti:.6f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {np.sin(h):.12f} 0.0 0.0 {np.cos(h):.12f}"
             for ti, p, h in zip(t, position, half)]
    path = tmp_path / "walk.txt"
    path.write_text("\n".join(lines) + "\n")
    poses = read_groundtruth(path)
    stats = motion_statistics(poses)
    ratios = bm.novel_split_ratios(poses)
    assert ratios["oracle_to_mean_position"] == pytest.approx(stats["oracle_to_mean_position"])
    assert ratios["oracle_to_mean_orientation"] == pytest.approx(stats["oracle_to_mean_orientation"])
    assert bm.recording_name(path) == "walk"


def test_real_rows_say_where_the_file_differs_from_the_constant(tmp_path):
    f = bm.real_figures(_rotation_groundtruth(tmp_path / "shapes_rotation"))
    rows = {r.name: r for r in bm.real_rows({"shapes_rotation": f})}
    speed = rows["real file shapes_rotation: angular speed deg s median"]
    assert speed.value == pytest.approx(RATE_DEG_S) and speed.baseline == bm.REAL["shapes_rotation"]["angular_speed_deg_s"][0]
    assert speed.note.startswith("DIFFERS")  # 90 deg/s is not the real recording's 196
    unknown = bm.real_rows({"spin": f})
    assert unknown and all(r.baseline is None and r.note == "no REAL constant for this recording" for r in unknown)


def test_real_argument_reaches_the_motion_benchmark(tmp_path, monkeypatch):
    """``python -m benchmarks --only motion --real A B`` passes the files to the motion runner."""
    import benchmarks.__main__ as cli

    seen = {}

    def fake_run(names, **kwargs):
        seen.update(kwargs, names=names)
        return {}

    monkeypatch.setattr(cli, "run_benchmarks", fake_run)
    assert cli.main(["--only", "motion", "--real", "a/groundtruth.txt", "b.txt", "--out", str(tmp_path / "B.md")]) == 0
    assert seen["names"] == ["motion"] and seen["real"] == ["a/groundtruth.txt", "b.txt"]
    seen.clear()
    assert cli.main(["--only", "motion", "--out", str(tmp_path / "B.md")]) == 0
    assert "real" not in seen


def test_motion_section_with_a_real_file(tmp_path):
    """The motion runner, end to end on one short held-out seed: the real file's REAL entry is in
    the section, its rows beside the suite's."""
    from benchmarks import run_benchmarks

    gt = _rotation_groundtruth(tmp_path / "spin")
    out = tmp_path / "B.md"
    results = run_benchmarks(["motion"], quick=True, out=out, real=[str(gt)], motion_seeds=(1,),
                             motion_duration=5.0)
    text = out.read_text()
    assert '"spin": {' in text and '"angular_speed_deg_s": (90.0, 90.0, 90.0)' in text
    assert "| 1 (held out) |" in text and "tuned on" in text
    names = [r.name for r in results["motion"]]
    assert any(n.startswith("real file spin: angular speed") for n in names)
    assert any(n.startswith("seed 1 suite shapes_rotation:") for n in names)


def _stats(seed: int) -> dict:
    return bm.suite_statistics(10.0, seed, ("shapes_rotation", "shapes_translation"))


def test_band_check_counts_a_seed():
    stats = _stats(2)
    entries = bm.band_check(stats, 2)
    counts = bm.band_counts(entries)
    assert set(counts) == {2}
    fitted, ratios = counts[2]["fitted"], counts[2]["novel split"]
    # rotation: 3 stds + 3 angles + 3 angular + 3 linear speeds + swings; translation: 3 stds + 3 speeds + swings
    assert fitted[1] == 13 + 7
    # the ratios: position and orientation for the rotation archetype, position alone for translation
    assert ratios[1] == 3
    assert [e["key"] for e in entries if e["kind"] == "novel split"] == [
        "oracle_to_mean_position", "oracle_to_mean_orientation", "oracle_to_mean_position"]
    assert fitted[0] == sum(e["within"] for e in entries if e["kind"] == "fitted")
    for e in entries:
        assert e["within"] == (abs(e["value"] / e["real"] - 1.0) <= bm.TOLERANCE)
    rows = bm.motion_rows(stats, 2)
    assert len(rows) == len(entries)
    assert sum(r.name.endswith("[novel split, not fitted]") for r in rows) == 3
    assert all(r.name.startswith("seed 2 suite ") for r in rows)


def test_band_check_turns_outside_when_the_real_figure_moves():
    stats = _stats(1)
    real = {k: dict(v) for k, v in bm.REAL.items()}
    value = stats["shapes_rotation"]["angular_speed_deg_s"]["median"]
    real["shapes_rotation"]["angular_speed_deg_s"] = (value, *bm.REAL["shapes_rotation"]["angular_speed_deg_s"][1:])
    entry = next(e for e in bm.band_check(stats, 1, real) if e["figure"] == "angular speed deg s median")
    assert entry["within"] and entry["real"] == value
    real["shapes_rotation"]["angular_speed_deg_s"] = (value * 1.5, *bm.REAL["shapes_rotation"]["angular_speed_deg_s"][1:])
    entry = next(e for e in bm.band_check(stats, 1, real) if e["figure"] == "angular speed deg s median")
    assert not entry["within"]
    base = bm.band_check(stats, 1)
    base_within = next(e for e in base if e["figure"] == "angular speed deg s median")["within"]
    moved = bm.band_counts(bm.band_check(stats, 1, real))[1]["fitted"]
    assert moved == (bm.band_counts(base)[1]["fitted"][0] - int(base_within), bm.band_counts(base)[1]["fitted"][1])


def test_counts_table_marks_the_tuned_seed():
    entries = bm.band_check(_stats(1), 1)
    table = bm.counts_table(entries, (bm.TUNED_SEED, 1))
    assert f"| {bm.TUNED_SEED} (tuned on" in table and "| 1 (held out) |" in table
    w, t = bm.band_counts(entries)[1]["fitted"]
    assert f"| 1 (held out) | {w} of {t} |" in table
