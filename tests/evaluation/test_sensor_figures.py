"""Sensor figures on hand-made streams with hand-computed answers, and against a brute force."""

import numpy as np
import pytest
from conftest import expect_input_error, make_sequence

from eventpose.evaluation.sensor import FIGURES, format_figures, middle_sample, sensor_figures
from eventpose.evaluation.summary import summarize_sequence
from eventpose.types import EventArray


def events(t, x, y, p) -> EventArray:
    return EventArray.from_columns(t, x, y, p)


def test_one_pixel_firing_plus_plus_minus_plus():
    # one pixel: +, +, -, + at 0, 1, 3, 7 ms; intervals 1, 2, 4 ms; runs ++ | - | +
    f = sensor_figures(events([0.000, 0.001, 0.003, 0.007], [5] * 4, [5] * 4, [1, 1, -1, 1]), 10, 10)
    assert set(f) == set(FIGURES)
    assert f["num_events"] == 4 and f["duration_s"] == pytest.approx(0.007)
    assert f["event_rate_m_per_s"] == pytest.approx(4 / 0.007 / 1e6)
    assert f["on_share"] == 0.75
    assert f["interval_median_ms"] == pytest.approx(2.0)
    assert f["interval_p5_ms"] == pytest.approx(1.0 + 0.05 * 2 * (2.0 - 1.0))  # linear between 1 and 2 ms
    assert f["polarity_run"] == pytest.approx(4 / 3)
    # 0 ms has 1 ms; 1 ms has 0 and 3 ms (2 ms: the window's end is included); 3 ms has 1 ms; 7 ms none
    assert f["isolated_share"] == 0.25
    assert f["hot_pixel_share"] == 1.0


def test_neighbours_one_ms_apart_are_not_isolated_three_ms_apart_are():
    near = sensor_figures(events([0.010, 0.011], [3, 4], [3, 4], [1, -1]), 10, 10)  # diagonal neighbours
    far = sensor_figures(events([0.010, 0.013], [3, 4], [3, 4], [1, -1]), 10, 10)
    assert near["isolated_share"] == 0.0 and far["isolated_share"] == 1.0
    # two pixels apart is outside the 3x3 neighbourhood, however close in time
    apart = sensor_figures(events([0.010, 0.010], [3, 5], [3, 3], [1, 1]), 10, 10)
    assert apart["isolated_share"] == 1.0
    # distinct pixels: no same-pixel interval; each pixel one run
    assert near["interval_median_ms"] is None and near["interval_p5_ms"] is None and near["polarity_run"] == 1.0


def test_the_neighbourhood_stops_at_the_sensor_border_and_does_not_wrap():
    # (9, 0) and (0, 1) are consecutive in row-major order but not neighbours on a 10-wide sensor
    f = sensor_figures(events([0.0, 0.0005], [9, 0], [0, 1], [1, 1]), 10, 10)
    assert f["isolated_share"] == 1.0
    corner = sensor_figures(events([0.0, 0.0005], [0, 1], [0, 1], [1, 1]), 10, 10)
    assert corner["isolated_share"] == 0.0


def test_polarity_runs_are_per_pixel_in_time_order():
    # pixel A: + + (one run), pixel B: - + - (three runs), interleaved in time: 5 events, 4 runs
    t = [0.0, 0.1, 0.2, 0.3, 0.4]
    x = [1, 7, 1, 7, 7]
    p = [1, -1, 1, 1, -1]
    f = sensor_figures(events(t, x, [2] * 5, p), 10, 10)
    assert f["polarity_run"] == pytest.approx(5 / 4)
    assert f["on_share"] == 0.6
    assert f["interval_median_ms"] == pytest.approx(200.0)  # intervals 200, 200, 100 ms


def test_order_of_the_events_does_not_matter():
    rng = np.random.default_rng(3)
    n = 400
    t, x, y, p = rng.uniform(0, 0.05, n), rng.integers(0, 8, n), rng.integers(0, 6, n), rng.integers(0, 2, n)
    order = np.argsort(t)
    a = sensor_figures(events(t[order], x[order], y[order], p[order]), 8, 6)
    b = sensor_figures(events(t, x, y, p), 8, 6)
    assert a == pytest.approx(b)


def test_isolated_share_and_runs_agree_with_a_brute_force():
    rng = np.random.default_rng(7)
    n = 300
    t = np.sort(rng.uniform(0, 0.2, n))
    x, y, p = rng.integers(0, 7, n), rng.integers(0, 5, n), rng.choice([-1, 1], n)
    f = sensor_figures(events(t, x, y, p), 7, 5)
    isolated = [not any(j != i and abs(int(x[j]) - int(x[i])) <= 1 and abs(int(y[j]) - int(y[i])) <= 1
                        and abs(t[j] - t[i]) <= 0.002 for j in range(n)) for i in range(n)]
    assert 0 < sum(isolated) < n
    assert f["isolated_share"] == pytest.approx(np.mean(isolated))
    runs = 0
    intervals = []
    for pixel in set(zip(x.tolist(), y.tolist())):
        at = [i for i in range(n) if (x[i], y[i]) == pixel]
        runs += 1 + sum(p[a] != p[b] for a, b in zip(at, at[1:]))
        intervals += [1e3 * (t[b] - t[a]) for a, b in zip(at, at[1:])]
    assert f["polarity_run"] == pytest.approx(n / runs)
    assert f["interval_median_ms"] == pytest.approx(np.median(intervals))
    assert f["interval_p5_ms"] == pytest.approx(np.percentile(intervals, 5))


def test_hot_pixel_share_counts_the_busiest_tenth_of_a_percent():
    # a 100 x 20 sensor: 0.1 % is 2 pixels; pixel (0, 0) fires 50 times, (1, 0) 30, twenty others once
    x = [0] * 50 + [1] * 30 + list(range(2, 22))
    y = [0] * 80 + [5] * 20
    t = np.arange(100) * 1e-3
    f = sensor_figures(events(t, x, y, [1] * 100), 100, 20)
    assert f["hot_pixel_share"] == pytest.approx(0.8)


def test_one_event_and_an_empty_stream():
    one = sensor_figures(events([1.5], [0], [0], [0]), 4, 4)
    assert one["num_events"] == 1 and one["duration_s"] == 0.0 and one["event_rate_m_per_s"] is None
    assert one["on_share"] == 0.0 and one["interval_median_ms"] is None
    assert one["polarity_run"] == 1.0 and one["isolated_share"] == 1.0 and one["hot_pixel_share"] == 1.0
    empty = sensor_figures(EventArray.empty(), 4, 4)
    assert empty["num_events"] == 0 and empty["duration_s"] == 0.0
    assert all(empty[k] is None for k in FIGURES if k not in ("num_events", "duration_s"))


def test_a_long_stream_on_a_large_sensor_still_resolves_the_window():
    # 10,000 s on a 1280 x 720 sensor overflows a 1 ns key; the figures stay right
    f = sensor_figures(events([0.0, 0.0015, 10_000.0], [640, 641, 3], [360, 360, 3], [1, 1, 1]), 1280, 720)
    assert f["isolated_share"] == pytest.approx(1 / 3)


def test_bad_input_is_named():
    expect_input_error(lambda: sensor_figures(events([0.0], [10], [0], [1]), 10, 10), "outside the 10 x 10", "x = 10")
    expect_input_error(lambda: sensor_figures(events([0.0], [0], [3], [1]), 10, 3), "y = 3")
    expect_input_error(lambda: sensor_figures(events([0.0], [0], [0], [1]), 0, 3), "positive")
    expect_input_error(lambda: sensor_figures(events([0.0], [0], [0], [1]), 4, 4, isolation_s=0), "isolation_s")


def test_middle_sample_bounds_a_long_stream():
    assert middle_sample(10, 4) == (3, 7) and middle_sample(11, 4) == (3, 7) and middle_sample(4, 4) == (0, 4)
    assert middle_sample(0, 4) == (0, 0)
    expect_input_error(lambda: middle_sample(10, 0), "at least one event")


def test_summary_takes_the_figures_of_the_middle_sample():
    seq = make_sequence()  # 2,000 events
    sensor = summarize_sequence(seq, sensor_max_events=500)["sensor"]
    assert sensor["sample"] == "the middle 500 of 2,000 events"
    assert (sensor["sample_start"], sensor["sample_stop"]) == (750, 1250)
    expected = sensor_figures(seq.events.slice(750, 1250), seq.width, seq.height)
    assert {k: sensor[k] for k in FIGURES} == pytest.approx(expected)
    assert "sensor" not in summarize_sequence(seq, sensor=False)


def test_format_figures_prints_none_as_a_dash():
    lines = dict(format_figures(sensor_figures(EventArray.empty(), 4, 4)))
    assert lines["ON share"] == "-" and lines["same-pixel interval p5/median (ms)"] == "-/-"
    assert lines["events, duration (s), rate (M events/s)"] == "0, 0.000, -"
    lines = dict(format_figures(sensor_figures(events([0.0, 0.001], [1, 1], [1, 1], [1, -1]), 4, 4)))
    assert lines["isolated events (none in 3x3, +-2 ms)"] == "0.0 %" and lines["mean polarity run (events)"] == "1.00"
