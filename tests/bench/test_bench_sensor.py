"""benchmarks.bench_sensor: the rate-matched stretch, and the section on a tiny synthetic
"excerpt" written here (never the genuine files), skipped cleanly without excerpts."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import bench_sensor as bs  # noqa: E402


def test_rate_matched_stretch_picks_the_window_nearest_the_target_rate():
    # 100 events 10 ms apart (100 events/s), then 100 events 1 ms apart (1,000/s), then 0.1 ms (10,000/s)
    t = np.concatenate([np.arange(100) * 1e-2, 1.0 + np.arange(100) * 1e-3, 1.1 + np.arange(100) * 1e-4])
    start, stop = bs.rate_matched_stretch(t, 50, 1000 * 50 / 49 / 1e6)  # 50 events spanning 49 ms
    assert (start, stop) == (100, 150)
    start, stop = bs.rate_matched_stretch(t, 50, 1.0)  # far above every rate: a window of the fastest part
    assert 200 <= start <= 250 and stop == start + 50
    assert bs.rate_matched_stretch(t[:10], 50, 1e-3) == (0, 10)  # fewer events than the window: all of them
    rates = bs.window_rates(t, 50)
    assert len(rates) == 251 and rates[0] == pytest.approx(50 / 0.49 / 1e6)


def test_targets_are_issue_28s():
    assert bs.within_target("on_share", 0.42, 0.44) and not bs.within_target("on_share", 0.42, 0.45)
    assert bs.within_target("polarity_run", 2.0, 1.5) and not bs.within_target("polarity_run", 2.0, 1.49)
    assert bs.within_target("isolated_share", 0.05, 0.07) and not bs.within_target("isolated_share", 0.05, 0.0299)
    assert bs.within_target("hot_pixel_share", 0.01, 0.5) is None and bs.within_target("on_share", None, 0.5) is None
    assert bs.target_text("on_share") == "+-0.02" and bs.target_text("interval_p5_ms") == "+-25 %"


def test_the_interval_is_centred_on_the_excerpt_and_kept_in_the_trajectory():
    assert bs.excerpt_interval(43.5, 2.0, 60.0) == (42.5, 44.5)
    assert bs.excerpt_interval(0.4, 2.0, 60.0) == (0.0, 2.0)  # shifted, not cut, at either end
    assert bs.excerpt_interval(59.9, 6.0, 60.0) == (54.0, 60.0)
    assert bs.excerpt_interval(1.0, 8.0, 5.0) == (0.0, 5.0)  # longer than the trajectory: all of it


def test_excerpts_dir_from_argument_environment_or_default(monkeypatch, tmp_path):
    monkeypatch.delenv(bs.ENV_VAR, raising=False)
    assert bs.resolve_excerpts_dir() == bs.DEFAULT_EXCERPTS_DIR
    assert bs.DEFAULT_EXCERPTS_DIR == ROOT.parent / "shared" / "ecd_excerpts"
    monkeypatch.setenv(bs.ENV_VAR, str(tmp_path))
    assert bs.resolve_excerpts_dir() == tmp_path
    assert bs.resolve_excerpts_dir(tmp_path / "x") == tmp_path / "x"


def test_without_excerpts_the_section_is_skipped(tmp_path):
    from benchmarks import run_benchmarks

    said = []
    assert bs.bench_sensor(tmp_path / "none", say=said.append) == ([], None)
    assert "no excerpts in" in said[0] and "skipped" in said[0]
    out = tmp_path / "B.md"
    out.write_text("# Benchmarks\n\n<!-- bench:sensor:start -->\nearlier rows\n<!-- bench:sensor:end -->\n")
    assert run_benchmarks(["sensor"], out=out, excerpts=str(tmp_path / "none")) == {}
    assert "earlier rows" in out.read_text()


def _write_excerpt(folder: Path, num_events: int, rate_m_per_s: float, seed: int = 0) -> Path:
    """A made-up excerpt in the dataset's text layout: ``t x y p`` CRLF lines, p 0/1."""
    rng = np.random.default_rng(seed)
    t = 1.0 + np.sort(rng.uniform(0.0, num_events / rate_m_per_s / 1e6, num_events))
    x, y, p = rng.integers(0, 240, num_events), rng.integers(0, 180, num_events), rng.integers(0, 2, num_events)
    folder.mkdir(parents=True)
    (folder / "events.txt").write_bytes("".join(f"{a:.9f} {b} {c} {d}\r\n" for a, b, c, d in zip(t, x, y, p)).encode())
    return folder


@pytest.mark.slow
def test_the_section_runs_on_a_synthetic_excerpt_and_matches_its_rate(tmp_path, monkeypatch):
    from benchmarks import run_benchmarks
    from eventpose.evaluation.sensor import sensor_figures

    excerpts = tmp_path / "excerpts"
    _write_excerpt(excerpts / "shapes_rotation", 2000, 0.05)
    simulated = []
    original = bs.simulate_interval

    def keep(*args, **kwargs):
        simulated.append((args, kwargs, original(*args, **kwargs)))
        return simulated[-1][2]

    monkeypatch.setattr(bs, "simulate_interval", keep)
    out = tmp_path / "B.md"
    results = run_benchmarks(["sensor"], out=out, excerpts=str(excerpts), sensor_duration=0.5,
                             sensor_wide_duration=None, command="python -m benchmarks --only sensor")
    rows = results["sensor"]
    assert len(rows) == len(bs.COMPARED) and all("[CALIBRATION]" in r.name for r in rows)
    text = out.read_text()
    assert "<!-- bench:sensor:start -->" in text and "| shapes_rotation | CALIBRATION | shapes/rotation |" in text

    # the stretch measured is the simulated window of 2,000 events whose rate is nearest the excerpt's
    # simulated: 0.5 s centred on the excerpt's first timestamp (about 1.0 s) of a 60-s trajectory
    ((args, kwargs, events),) = simulated
    genuine_events = bs.read_excerpt(excerpts / "shapes_rotation")
    t0 = float(genuine_events.t[0])
    assert args[:4] == ("shapes", "rotation", pytest.approx(t0 - 0.25), pytest.approx(t0 + 0.25))
    assert kwargs["trajectory_duration_s"] == 60.0
    assert len(events) > 2000 and t0 - 0.25 < events.t[0] and events.t[-1] <= t0 + 0.25
    genuine = sensor_figures(genuine_events, 240, 180)
    rates = np.array([2000 / (events.t[i + 1999] - events.t[i]) / 1e6 for i in range(len(events) - 1999)])
    best = int(np.argmin(np.abs(rates - genuine["event_rate_m_per_s"])))
    rate_row = next(r for r in rows if r.name.endswith("event_rate_m_per_s"))
    assert rate_row.value == pytest.approx(rates[best]) and rate_row.baseline == pytest.approx(genuine["event_rate_m_per_s"])
    assert f"stretch {events.t[best]:.3f}-{events.t[best + 1999]:.3f} s" in rate_row.note
    expected = sensor_figures(events.slice(best, best + 2000), 240, 180)
    isolated = next(r for r in rows if r.name.endswith("isolated_share"))
    assert isolated.value == pytest.approx(expected["isolated_share"])
    assert isolated.ratio == pytest.approx(expected["isolated_share"] / genuine["isolated_share"])

    comparison = bs.compare_to_excerpts(excerpts_dir=excerpts, duration_s=0.2, wide_duration_s=None,
                                        names=("shapes_rotation",))
    assert {c["figure"] for c in comparison} == set(bs.COMPARED) and comparison[0]["role"] == "calibration"
    assert comparison[0]["interval_start_s"] == pytest.approx(t0 - 0.1) and comparison[0]["excerpt_start_s"] == t0
    for c in comparison:
        assert c["within"] == bs.within_target(c["figure"], c["genuine"], c["simulated"])
    with pytest.raises(ValueError, match="no such excerpt"):
        bs.compare_to_excerpts(excerpts_dir=excerpts, names=("nope",))
