import numpy as np
import pytest

from eventpose.data.representations import (
    REPRESENTATIONS,
    event_counts,
    num_channels,
    polarity_codes,
    polarity_image,
    represent,
    sample_size,
    time_surface,
    voxel_grid,
)
from eventpose.data.windows import Windows, windows_between_stamps
from eventpose.types import EventArray


def one_window(n):
    return Windows(np.array([0]), np.array([n]), np.array([0.0]), np.array([1.0]), np.array([1]))


def test_paper_image_by_hand():
    # 2 x 3 sensor; pixel (x=0, y=0) is overwritten: +, -, + -> last is +; pixel (1, 0): +, - -> -
    ev = EventArray.from_columns([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0, 0, 1, 0, 1, 2], [0, 0, 0, 0, 0, 1], [1, 0, 1, 1, 0, 0])
    image = polarity_image(ev, one_window(6), (2, 3))
    assert image.dtype == np.float32 and image.shape == (1, 2, 3)
    assert image[0].tolist() == [[1.0, 0.0, 0.5], [0.5, 0.5, 0.0]]


def test_empty_window_is_all_background():
    ev = EventArray.from_columns([0.1], [0], [0], [1])
    w = Windows(np.array([0, 1]), np.array([1, 1]), np.zeros(2), np.ones(2), np.array([1, 2]))
    image = polarity_image(ev, w, (2, 2))
    assert image[1].tolist() == [[0.5, 0.5], [0.5, 0.5]]
    assert image[0, 0, 0] == 1.0


def test_last_event_wins_matches_a_reference_loop():
    # many overwrites, several windows, chunking across windows exercised
    rng = np.random.default_rng(3)
    n = 200_000
    t = np.sort(rng.uniform(0, 1, n))
    ev = EventArray.from_columns(t, rng.integers(0, 5, n), rng.integers(0, 4, n), rng.integers(0, 2, n))
    w = windows_between_stamps(t, np.linspace(0, 1, 301))
    got = polarity_codes(ev, w, (4, 5))
    expected = np.ones((len(w), 4, 5), dtype=np.uint8)
    for k, (a, b) in enumerate(zip(w.start, w.stop)):
        for i in range(a, b):
            expected[k, ev.y[i], ev.x[i]] = 2 if ev.p[i] > 0 else 0
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(polarity_image(ev, w, (4, 5)), expected.astype(np.float32) / 2)


def test_non_contiguous_windows_gather_the_right_events():
    ev = EventArray.from_columns(np.arange(6) / 10, [0, 1, 2, 0, 1, 2], [0] * 6, [1, 1, 1, 0, 0, 0])
    w = Windows(np.array([3, 0]), np.array([4, 2]), np.zeros(2), np.ones(2), np.array([1, 2]))
    image = polarity_image(ev, w, (1, 3))
    assert image.tolist() == [[[0.0, 0.5, 0.5]], [[1.0, 1.0, 0.5]]]


def test_counts_time_surface_voxel_by_hand():
    ev = EventArray.from_columns([0.25, 0.5, 0.75, 1.0], [0, 0, 1, 0], [0, 0, 0, 0], [1, 1, 0, 0])
    w = one_window(4)
    counts = event_counts(ev, w, (1, 2))
    assert counts.shape == (1, 2, 1, 2)
    assert counts[0, :, 0].tolist() == [[2.0, 0.0], [1.0, 1.0]]
    ts = time_surface(ev, w, (1, 2))  # tau = window duration = 1 s, t_end = 1
    np.testing.assert_allclose(ts[0, 0, 0], [np.exp(-0.5), 0.0], rtol=1e-6)
    np.testing.assert_allclose(ts[0, 1, 0], [1.0, np.exp(-0.25)], rtol=1e-6)
    vox = voxel_grid(ev, w, (1, 2), num_bins=3)  # bins at t = 0, 0.5, 1
    # pixel 0: +1 at 0.25 -> 0.5 / 0.5 in bins 0 / 1; +1 at 0.5 -> bin 1; -1 at 1.0 -> bin 2
    np.testing.assert_allclose(vox[0, :, 0, 0], [0.5, 1.5, -1.0])
    np.testing.assert_allclose(vox[0, :, 0, 1], [0.0, -0.5, -0.5])


def test_every_representation_has_the_stated_channels():
    ev = EventArray.from_columns(np.linspace(0, 1, 50), np.arange(50) % 4, np.arange(50) % 3, np.arange(50) % 2)
    w = windows_between_stamps(ev.t, np.linspace(0, 1, 6))
    for name in REPRESENTATIONS:
        out = represent(name, ev, w, (3, 4))
        assert out.shape == (len(w), num_channels(name), *sample_size(name, (3, 4))) and out.dtype == np.float32
    assert represent("voxel", ev, w, (3, 4), num_bins=7).shape[1] == num_channels("voxel", num_bins=7) == 7


def test_events_outside_the_sensor_are_rejected():
    ev = EventArray.from_columns([0.1], [5], [0], [1])
    with pytest.raises(ValueError, match="outside"):
        polarity_image(ev, one_window(1), (2, 3))
