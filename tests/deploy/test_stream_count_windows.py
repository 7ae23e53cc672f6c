"""The streaming relocalizer with a model trained on count windows: at each fixed-duration end,
the last N events; no pose before N events have arrived; any chunking gives the batch path."""

import numpy as np
import pytest
from test_stream import SHAPE, FakePredictor, awkward_events, random_chunks, stream

from eventpose.data.representations import represent
from eventpose.data.windows import windows_ending_at, windows_fixed_duration
from eventpose.deploy.stream import Relocalizer
from eventpose.types import EventArray


class CountPredictor(FakePredictor):
    """A FakePredictor of a model trained on windows of ``window_events`` events."""

    def __init__(self, window_events, representation="polarity", options=None, window_s=0.004):
        super().__init__(representation, options, window_s)
        self.window_events = window_events


def count_reference(predictor, events):
    """The batch path: the fixed-duration ends, each with the last N events, those with N kept."""
    ends = windows_fixed_duration(events.t, predictor.window_s).t_end
    windows = windows_ending_at(events.t, ends, count=predictor.window_events)
    windows = windows.take(windows.num_events == predictor.window_events)
    images = represent(predictor.representation, events, windows, SHAPE, **predictor.representation_options)
    return windows, predictor.predict(images), images


@pytest.mark.parametrize("representation,options", [("polarity", {}), ("time-surface", {}), ("voxel", {"num_bins": 3})])
def test_any_chunking_gives_the_count_batch_path_exactly(representation, options):
    events = awkward_events()
    reference = CountPredictor(120, representation, options)
    windows, poses_ref, images_ref = count_reference(reference, events)
    assert 10 < len(windows) < 32  # some ends lack 120 events behind them (the start, after the gap: not)
    rng = np.random.default_rng(3)
    for chunking in range(5):
        predictor = CountPredictor(120, representation, options)
        relocalizer = Relocalizer(predictor, batch_size=int(rng.integers(1, 6)))
        assert relocalizer.last_events == 120
        chunks = [events] if chunking == 0 else random_chunks(events, rng)
        t, poses = stream(relocalizer, chunks)
        np.testing.assert_array_equal(t, windows.t_end)
        np.testing.assert_array_equal(poses, poses_ref)
        np.testing.assert_array_equal(predictor.all_images(), images_ref)
        assert relocalizer.num_windows == len(windows)


def test_the_buffer_holds_n_events_and_the_open_window():
    events = awkward_events()
    relocalizer = Relocalizer(CountPredictor(120))
    relocalizer.push(events)
    ends = windows_fixed_duration(events.t, relocalizer.window_s).t_end
    # every window but perhaps the last has closed: kept are its 120 events and those after it
    assert relocalizer.num_buffered <= 120 + int(np.sum(events.t > ends[-2]))
    assert relocalizer.num_buffered < len(events) // 4


def hand_events(num=20):
    """Events at k / 1024 s, k = 1 .. num (exact in binary), one per pixel column in turn."""
    k = np.arange(1, num + 1)
    return EventArray.from_columns(k / 1024, k % SHAPE[1], np.zeros(num), np.ones(num))


def test_no_pose_before_n_events_then_the_last_n_at_each_end():
    # windows of 4/1024 s from t0 = 1/1024: ends 5, 9, 13, 17 (/1024); 6 events per window
    predictor = CountPredictor(6, window_s=4 / 1024)
    relocalizer = Relocalizer(predictor)
    poses = relocalizer.push(hand_events())
    poses = [poses, relocalizer.flush()]
    t = np.concatenate([p.t for p in poses])
    np.testing.assert_array_equal(t, np.array([9, 13, 17]) / 1024)  # the end at 5/1024 has 5 events: no pose
    images = predictor.all_images()
    # the first pose's window: the events at 4 .. 9 (/1024), pixels 4 .. 9 of row 0 positive
    expected = np.full(SHAPE, 0.5, dtype=np.float32)
    expected[0, 4:10] = 1.0
    np.testing.assert_array_equal(images[0, 0], expected)
    assert relocalizer.num_windows == 3


def test_a_short_stream_gives_no_pose_at_all():
    relocalizer = Relocalizer(CountPredictor(50, window_s=4 / 1024))
    assert len(relocalizer.push(hand_events())) == 0 and len(relocalizer.flush()) == 0
    assert relocalizer.num_windows == 0 and relocalizer.num_events == 20


def test_the_count_can_be_set_and_a_time_model_keeps_its_windows():
    events = awkward_events()
    time_model = Relocalizer(FakePredictor())
    assert time_model.last_events is None
    chosen = Relocalizer(FakePredictor(), last_events=120)
    reference = CountPredictor(120)
    windows, _, _ = count_reference(reference, events)
    t, _ = stream(chosen, [events])
    np.testing.assert_array_equal(t, windows.t_end)
    # explicit consecutive count windows win over the model's own count
    assert Relocalizer(CountPredictor(120), window_events=50).last_events is None
    with pytest.raises(ValueError):
        Relocalizer(FakePredictor(), last_events=2.5)
