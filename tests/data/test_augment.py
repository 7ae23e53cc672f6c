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


# blake2b (8 bytes) of out.t, x, y, p and the windows' start, stop, from the code before ranges
# existed (commit da6e1a8): a fixed number draws exactly as it did
FIXED_DIGESTS = {("novel", 0): (2670, "d4d09dfd9ff7cc81"), ("novel", 1): (2371, "a225f92374756d8d"),
                 ("hot", 0): (4393, "b07a0f410fc98ab9"), ("hot", 1): (4397, "dbee677ba108886e")}


@pytest.mark.parametrize("name, seed", list(FIXED_DIGESTS))
def test_a_fixed_strength_gives_the_events_it_gave_before_ranges(seq_and_windows, name, seed):
    import hashlib

    seq, w = seq_and_windows
    aug = {"novel": Augmentation(fraction_min=0.3, drop_max=0.5, duration_jitter=0.3, noise_events=20.0, hot_pixels=2),
           "hot": Augmentation(noise_events=7.5, hot_pixels=3, hot_pixel_events=4)}[name]
    out, ow = augment_windows(seq.events, w, SHAPE, aug, np.random.default_rng(seed))
    digest = hashlib.blake2b(digest_size=8)
    for a in (out.t, out.x, out.y, out.p, ow.start, ow.stop):
        digest.update(np.ascontiguousarray(a).tobytes())
    assert (len(out), digest.hexdigest()) == FIXED_DIGESTS[name, seed]


def _empty_windows(num: int):
    none = EventArray.from_columns(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))
    t_end = (np.arange(num) + 1) * 0.005
    return none, Windows(np.zeros(num, np.int64), np.zeros(num, np.int64), t_end - 0.005, t_end, np.arange(num) + 1)


def test_ranged_strengths_are_drawn_per_window_within_their_range():
    none, w = _empty_windows(4000)
    # noise: a Poisson mean uniform in [10, 50] per window: mean 30, variance 30 + 40^2 / 12 = 163
    aug = Augmentation.from_dict({"noise_events": [10, 50]})
    assert aug.noise_events == (10, 50) and aug.active
    out, ow = augment_windows(none, w, SHAPE, aug, np.random.default_rng(0))
    counts = ow.num_events
    assert abs(counts.mean() - 30) < 0.6 and 140 < counts.var() < 190
    fixed, fw = augment_windows(none, w, SHAPE, Augmentation(noise_events=30.0), np.random.default_rng(0))
    assert abs(fw.num_events.mean() - 30) < 0.6 and fw.num_events.var() < 35  # a fixed mean: Poisson's 30
    # hot pixels: 1..3 pixels a window, 2..4 events each (a window's count for all its pixels)
    out, ow = augment_windows(none, w, SHAPE, Augmentation(hot_pixels=(1, 3), hot_pixel_events=(2, 4)),
                              np.random.default_rng(1))
    pixels, per_pixel = [], []
    for k in range(len(w)):
        sl = slice(ow.start[k], ow.stop[k])
        _, n = np.unique(out.y[sl].astype(int) * SHAPE[1] + out.x[sl], return_counts=True)
        pixels.append(len(n))
        per_pixel.append(set(n.tolist()))
    # two hot pixels of a window may share a pixel: at most 3 distinct, at least 1
    assert set(pixels) == {1, 2, 3}
    # a pixel fires 2..4 times (twice or three times that where hot pixels of a window coincide)
    seen = set().union(*per_pixel)
    assert {2, 3, 4} <= seen <= {r * m for r in (2, 3, 4) for m in (1, 2, 3)}
    assert all(len(counts) == 1 or counts <= {2, 4, 6} or counts <= {3, 6, 9} or counts <= {4, 8, 12}
               for counts in per_pixel)  # one count a window, for all its pixels
    assert ow.num_events.min() >= 2 and ow.num_events.max() <= 12
    # every event of a window inside its span
    owner = np.repeat(np.arange(len(w)), ow.num_events)
    assert np.all(out.t > w.t_start[owner]) and np.all(out.t <= w.t_end[owner])


def test_ranged_strengths_follow_the_seed(seq_and_windows):
    seq, w = seq_and_windows
    aug = Augmentation(noise_events=(0.0, 40.0), hot_pixels=(0, 4), hot_pixel_events=(1, 6), drop_max=0.3)
    a, wa = augment_windows(seq.events, w, SHAPE, aug, np.random.default_rng(9))
    b, wb = augment_windows(seq.events, w, SHAPE, aug, np.random.default_rng(9))
    c, wc = augment_windows(seq.events, w, SHAPE, aug, np.random.default_rng(10))
    for name in ("t", "x", "y", "p"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert np.array_equal(wa.start, wb.start) and not np.array_equal(wa.num_events, wc.num_events)
    # a range of one value is that value in every window (other draws, the same law)
    none, w0 = _empty_windows(500)
    out, ow = augment_windows(none, w0, SHAPE, Augmentation(hot_pixels=(2, 2), hot_pixel_events=(3, 3)),
                              np.random.default_rng(0))
    assert np.all(ow.num_events == 6)


@pytest.mark.parametrize("d, message", [({"noise_events": [5.0]}, "noise_events must be a number >= 0, or a"),
                                        ({"noise_events": [40.0, 5.0]}, "with low <= high"),
                                        ({"noise_events": -1.0}, "noise_events must be a number >= 0"),
                                        ({"hot_pixels": [0.5, 2]}, "hot_pixels must be an integer >= 0"),
                                        ({"hot_pixel_events": [0, 2]}, "hot_pixel_events must be an integer >= 1"),
                                        ({"hot_pixels": True}, "hot_pixels must be an integer")])
def test_bad_ranges_are_input_errors(d, message):
    with pytest.raises(InputError, match=message.replace("[", r"\[")):
        Augmentation.from_dict(d)
