"""The point representation (eventpose.data.representations.event_points): sampling rule, padding,
empty windows, determinism across batching and streaming."""

import numpy as np
import pytest

from eventpose.data.representations import (
    event_points,
    is_point_representation,
    num_channels,
    represent,
    sample_size,
)
from eventpose.data.windows import Windows, windows_fixed_duration
from eventpose.types import EventArray


def random_events(n=5000, width=24, height=18, seed=0, duration=1.0):
    rng = np.random.default_rng(seed)
    return EventArray.from_columns(np.sort(rng.uniform(0, duration, n)), rng.integers(0, width, n),
                                   rng.integers(0, height, n), rng.integers(0, 2, n))


def test_features_by_hand():
    # 2 x 4 sensor, one window (0, 1] with events at x = 1, 3; y = 0, 1; t = 0.25, 0.5; p = +, -
    ev = EventArray.from_columns([0.25, 0.5], [1, 3], [0, 1], [1, 0])
    w = Windows(np.array([0]), np.array([2]), np.zeros(1), np.ones(1), np.array([1]))
    pts = event_points(ev, w, (2, 4), num_points=2)
    assert pts.dtype == np.float32 and pts.shape == (1, 4, 2)
    assert pts[0].tolist() == [[0.25, 0.75], [0.0, 0.5], [0.25, 0.5], [1.0, -1.0]]
    assert event_points(ev, w, (2, 4), num_points=2, polarity=False).shape == (1, 3, 2)
    assert num_channels("points") == 4 and num_channels("points", polarity=False) == 3
    assert is_point_representation("points") and not is_point_representation("polarity")
    assert sample_size("points", (2, 4), num_points=7) == (7,)


def test_sampling_is_uniform_without_replacement_in_time_order():
    # 4 windows of 1000 events, each event of a window at its own pixel of a 64 x 64 sensor
    rng = np.random.default_rng(0)
    pixel = np.concatenate([rng.permutation(64 * 64)[:1000] for _ in range(4)])
    t = np.sort(rng.uniform(0, 1, 4000))
    ev = EventArray.from_columns(t, pixel % 64, pixel // 64, rng.integers(0, 2, 4000))
    w = Windows(np.arange(4) * 1000, np.arange(1, 5) * 1000, t[np.arange(4) * 1000] - 1e-9, t[np.arange(1, 5) * 1000 - 1],
                np.arange(4))
    pts = event_points(ev, w, (64, 64), num_points=256)
    for k in range(4):
        assert np.all(np.diff(pts[k, 2]) >= 0)  # time order kept
        chosen = np.round(pts[k, 1] * 64).astype(int) * 64 + np.round(pts[k, 0] * 64).astype(int)
        assert len(np.unique(chosen)) == 256  # no event twice
        assert set(chosen) <= set(pixel[k * 1000:(k + 1) * 1000])  # only the window's own
    # uniform: on a 100 x 1 sensor event o of each 100-event window sits at x = o; over 400
    # windows each is drawn about N / n = 1 / 2 of the time
    n, num = 100, 400
    ev = EventArray.from_columns(np.arange(n * num) / (n * num), np.tile(np.arange(n), num), np.zeros(n * num),
                                 np.ones(n * num))
    w = Windows(np.arange(num) * n, np.arange(1, num + 1) * n, np.arange(num) / num - 1e-9,
                np.arange(1, num + 1) / num, np.arange(num))
    x = np.round(event_points(ev, w, (1, n), num_points=n // 2)[:, 0] * n).astype(int)
    frequency = np.bincount(x.ravel(), minlength=n) / num
    assert np.all((frequency > 0.35) & (frequency < 0.65)), frequency  # binomial sd 0.025


def test_sampling_is_reproducible_and_seeded():
    ev = random_events(4000)
    w = windows_fixed_duration(ev.t, 0.1)
    assert len(w) >= 8
    a = event_points(ev, w, (18, 24), num_points=64)
    np.testing.assert_array_equal(a, event_points(ev, w, (18, 24), num_points=64))
    # the same window alone, or among others, gives the same points
    np.testing.assert_array_equal(a[3:5], event_points(ev, w.take(slice(3, 5)), (18, 24), num_points=64))
    np.testing.assert_array_equal(a[[6, 1]], event_points(ev, w.take(np.array([6, 1])), (18, 24), num_points=64))
    b = event_points(ev, w, (18, 24), num_points=64, seed=1)
    assert not np.array_equal(a, b)


def test_same_points_from_a_sliced_stream():
    # the relocalizer builds windows over a buffer that starts later: offsets, not indices, count
    ev = random_events(3000)
    w = windows_fixed_duration(ev.t, 0.1)
    full = event_points(ev, w, (18, 24), num_points=32)
    cut = int(w.start[4])
    tail = ev.slice(cut, len(ev))
    shifted = Windows(w.start[4:] - cut, w.stop[4:] - cut, w.t_start[4:], w.t_end[4:], w.label_index[4:])
    np.testing.assert_array_equal(full[4:], event_points(tail, shifted, (18, 24), num_points=32))


def test_fewer_events_than_points_repeat_each_event_evenly():
    ev = EventArray.from_columns([0.1, 0.2, 0.3], [0, 1, 2], [0, 0, 0], [1, 1, 0])
    w = Windows(np.array([0]), np.array([3]), np.zeros(1), np.ones(1), np.array([1]))
    pts = event_points(ev, w, (1, 4), num_points=8)
    # point j is event floor(3 j / 8): 0 0 0 1 1 1 2 2
    np.testing.assert_allclose(pts[0, 0], np.array([0, 0, 0, 1, 1, 1, 2, 2]) / 4)
    np.testing.assert_allclose(pts[0, 2], [0.1, 0.1, 0.1, 0.2, 0.2, 0.2, 0.3, 0.3], rtol=1e-6)
    assert pts[0, 3].tolist() == [1, 1, 1, 1, 1, 1, -1, -1]


def test_empty_window_is_the_centre():
    ev = EventArray.from_columns([0.5], [1], [1], [1])
    w = Windows(np.array([0, 1]), np.array([0, 1]), np.array([0.0, 0.5]), np.array([0.5, 1.0]), np.array([1, 2]))
    pts = event_points(ev, w, (4, 4), num_points=5)
    assert pts[0, :3].tolist() == [[0.5] * 5] * 3 and pts[0, 3].tolist() == [0.0] * 5
    assert pts[1].tolist() == pts[0].tolist()  # the event at 0.5 belongs to (0, 0.5]
    assert represent("points", ev, w.take(slice(0, 0)), (4, 4), num_points=5).shape == (0, 4, 5)


def test_bad_options_and_events_are_rejected():
    ev = EventArray.from_columns([0.5], [9], [0], [1])
    w = Windows(np.array([0]), np.array([1]), np.zeros(1), np.ones(1), np.array([1]))
    with pytest.raises(ValueError, match="num_points"):
        event_points(ev, w, (4, 4), num_points=0)
    with pytest.raises(ValueError, match="outside"):
        event_points(ev, w, (4, 4), num_points=4)


class RecordingPredictor:
    """Records the point sets the relocalizer builds; poses from their means."""

    representation, representation_options, sensor_shape, window_s = "points", {"num_points": 16}, (18, 24), 0.004

    def __init__(self):
        self.seen = []

    def predict(self, points):
        assert points.dtype == np.float32 and points.shape[1:] == (4, 16)
        self.seen.append(points.copy())
        poses = np.zeros((len(points), 7))
        poses[:, :3], poses[:, 6] = points.mean(axis=2)[:, :3], 1.0
        return poses


def test_any_chunking_of_a_stream_gives_the_batch_paths_points_exactly():
    from test_stream import awkward_events, random_chunks, stream

    from eventpose.deploy.stream import Relocalizer

    events = awkward_events()
    windows = windows_fixed_duration(events.t, RecordingPredictor.window_s)
    expected = represent("points", events, windows, (18, 24), num_points=16)
    assert (windows.num_events == 0).sum() >= 5 and (windows.num_events > 16).sum() >= 5
    rng = np.random.default_rng(1)
    for chunking in range(4):
        predictor = RecordingPredictor()
        chunks = [events] if chunking == 0 else random_chunks(events, rng)
        t, _ = stream(Relocalizer(predictor, batch_size=int(rng.integers(1, 9))), chunks)
        np.testing.assert_array_equal(t, windows.t_end)
        np.testing.assert_array_equal(np.concatenate(predictor.seen), expected)
