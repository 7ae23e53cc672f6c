"""Training augmentations: each keeps the window's label, draws only from its generator, and
changes the events as it says."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_sequence

from eventpose.data.augment import Augmentation, augment_windows
from eventpose.data.datasets import EventWindowDataset
from eventpose.data.windows import Windows, sequence_windows
from eventpose.errors import InputError
from eventpose.types import EventArray

SHAPE = (18, 24)


@pytest.fixture(scope="module")
def seq_and_windows():
    seq = make_sequence(num_poses=21, events_per_window=200, seed=4)
    return seq, sequence_windows(seq)


def _events_of(events, windows, k):
    sl = slice(int(windows.start[k]), int(windows.stop[k]))
    return np.stack([events.t[sl], events.x[sl].astype(float), events.y[sl].astype(float), events.p[sl].astype(float)], 1)


def test_nothing_on_gives_the_windows_events(seq_and_windows):
    seq, w = seq_and_windows
    out, ow = augment_windows(seq.events, w, SHAPE, Augmentation(), np.random.default_rng(0))
    assert not Augmentation().active
    for k in range(len(w)):
        np.testing.assert_array_equal(_events_of(out, ow, k), _events_of(seq.events, w, k))


@pytest.mark.parametrize("aug", [Augmentation(fraction_min=0.3), Augmentation(drop_max=0.6),
                                 Augmentation(duration_jitter=0.5), Augmentation(noise_events=40.0),
                                 Augmentation(hot_pixels=3, hot_pixel_events=4),
                                 Augmentation(fraction_min=0.5, drop_max=0.3, duration_jitter=0.2, noise_events=5,
                                              hot_pixels=1)])
def test_each_keeps_labels_is_seeded_and_changes_events(seq_and_windows, aug):
    seq, w = seq_and_windows
    a, wa = augment_windows(seq.events, w, SHAPE, aug, np.random.default_rng(7))
    b, wb = augment_windows(seq.events, w, SHAPE, aug, np.random.default_rng(7))
    c, _ = augment_windows(seq.events, w, SHAPE, aug, np.random.default_rng(8))
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.x, b.x)
    assert not (len(a) == len(c) and np.array_equal(a.t, c.t) and np.array_equal(a.x, c.x))
    # labels and label times untouched; every event inside its window's (extended) span
    np.testing.assert_array_equal(wa.label_index, w.label_index)
    np.testing.assert_array_equal(wa.t_end, w.t_end)
    duration = w.t_end - w.t_start
    for k in range(len(w)):
        t = a.t[wa.start[k]:wa.stop[k]]
        assert np.all(t <= w.t_end[k])
        assert np.all(t > w.t_end[k] - duration[k] * (1 + aug.duration_jitter) - 1e-12)
        assert np.all(np.diff(t) >= 0)
    assert np.all(a.x < SHAPE[1]) and np.all(a.y < SHAPE[0])


def test_fraction_keeps_the_last_events_and_drop_a_subset(seq_and_windows):
    seq, w = seq_and_windows
    out, ow = augment_windows(seq.events, w, SHAPE, Augmentation(fraction_min=0.2), np.random.default_rng(1))
    for k in range(len(w)):
        mine, full = _events_of(out, ow, k), _events_of(seq.events, w, k)
        assert 0.2 * len(full) - 1 <= len(mine) <= len(full)
        np.testing.assert_array_equal(mine, full[len(full) - len(mine):])
    out, ow = augment_windows(seq.events, w, SHAPE, Augmentation(drop_max=0.9), np.random.default_rng(2))
    assert len(out) < len(seq.events.t[w.start[0]:w.stop[-1]])
    full = {tuple(r) for k in range(len(w)) for r in _events_of(seq.events, w, k)}
    assert all(tuple(r) in full for k in range(len(ow)) for r in _events_of(out, ow, k))


def test_hot_pixels_fire_one_polarity(seq_and_windows):
    seq, w = seq_and_windows
    none = EventArray(seq.events.t[:0], seq.events.x[:0], seq.events.y[:0], seq.events.p[:0])
    w0 = Windows(np.zeros(2, np.int64), np.zeros(2, np.int64), w.t_start[:2], w.t_end[:2], w.label_index[:2])
    out, ow = augment_windows(none, w0, SHAPE, Augmentation(hot_pixels=2, hot_pixel_events=5), np.random.default_rng(3))
    assert len(out) == 2 * 2 * 5
    for k in range(2):
        sl = slice(ow.start[k], ow.stop[k])
        pixels = out.y[sl].astype(int) * SHAPE[1] + out.x[sl]
        for pix in np.unique(pixels):
            assert len(np.unique(out.p[sl][pixels == pix])) == 1


def test_dataset_augments_only_with_a_generator(seq_and_windows):
    seq, w = seq_and_windows
    plain = EventWindowDataset(seq, w, np.arange(6))
    aug = EventWindowDataset(seq, w, np.arange(6), augmentation=Augmentation(drop_max=0.8, noise_events=30))
    pos = np.arange(6)
    assert np.array_equal(plain.images(pos).numpy(), aug.images(pos).numpy())       # evaluation: untouched
    x1 = aug.images(pos, np.random.default_rng(5)).numpy()
    x2 = aug.images(pos, np.random.default_rng(5)).numpy()
    assert np.array_equal(x1, x2) and not np.array_equal(x1, plain.images(pos).numpy())
    assert set(np.unique(x1)) <= {0.0, 0.5, 1.0}
    assert np.array_equal(aug.targets(pos).numpy(), plain.targets(pos).numpy())


def test_bad_augmentation_options_are_input_errors():
    with pytest.raises(InputError, match="unknown augmentation 'flip'"):
        Augmentation.from_dict({"flip": True})
    with pytest.raises(InputError, match="drop_max"):
        Augmentation.from_dict({"drop_max": 1.5})
    assert Augmentation.from_dict({"noise_events": 3}).to_dict()["noise_events"] == 3
