"""Test windows that share events with training windows: measured, warned about in `train`, and
refused by the sealed suite's plan (the random split's test windows lie between training windows in
time, so a long count window takes its neighbours' events)."""

import logging
from dataclasses import replace

import numpy as np
import pytest
from conftest import make_sequence

from eventpose.config import TrainConfig, load_config, window_options
from eventpose.data.splits import make_split
from eventpose.data.windows import Windows, sequence_windows, shared_events
from eventpose.training.train import SHARED_EVENTS_LIMIT, shared_with_training


def test_between_stamp_windows_share_nothing_and_count_windows_share_their_neighbours():
    seq = make_sequence(num_poses=201, events_per_window=40)
    time = sequence_windows(seq)
    split = make_split(len(time), "random", seed=0)
    assert shared_events(seq.events.t, time, split.train, split.test).max() == 0.0
    # 400 events reach back about ten windows: with 70 % of them training, nearly all shared
    count = sequence_windows(seq, window="count", window_events=400)
    shares = shared_events(seq.events.t, count, split.train, split.test)
    assert np.median(shares) > 0.8 and shares.max() <= 1.0
    # by hand: window 1 of [0, 4), [4, 8), [8, 12) reached back by half its span takes 2 of window 0's events
    w = Windows(np.array([0, 4, 8]), np.array([4, 8, 12]), np.array([0.0, 0.4, 0.8]), np.array([0.4, 0.8, 1.2]),
                np.arange(3))
    t = np.arange(12) / 10 + 0.05
    assert shared_events(t, w, np.array([1]), np.array([0, 1, 2]), reach=0.5).tolist() == [0.5, 1.0, 0.0]
    assert shared_events(t, w, np.array([], dtype=np.int64), np.array([0])).tolist() == [0.0]


def test_the_novel_split_keeps_its_test_windows_apart_even_with_count_windows():
    seq = make_sequence(num_poses=201, events_per_window=40)
    config = TrainConfig.from_dict({"split": "novel", "data": {"window": "count", "window_events": 400}})
    windows = sequence_windows(seq, **window_options(config.data))
    split = make_split(len(windows), "novel")
    assert shared_with_training(config, seq, windows, split)["test"] == 0.0


def test_train_says_when_its_test_windows_share_training_events(tmp_path, caplog):
    from eventpose.training.train import prepare_data
    from eventpose.models import create_model

    seq = make_sequence(num_poses=201, events_per_window=40)
    model = create_model("posenet-compact", in_channels=1, input_size=(18, 24))
    leaky = load_config("baseline", ['data.window="count"', "data.window_events=400"])
    with caplog.at_level(logging.WARNING, logger="eventpose.training.train"):
        prepare_data(leaky, [seq], model)
    assert "on average" in caplog.text and "not relocalization" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="eventpose.training.train"):
        prepare_data(load_config("baseline"), [seq], model)
    assert "not relocalization" not in caplog.text


def test_the_sealed_suite_refuses_a_recipe_whose_test_windows_share_training_events():
    from benchmarks import bench_accuracy as acc

    seq = make_sequence(num_poses=201, events_per_window=2000)
    plan = acc.reduce_plan(acc.FULL, models=("splstm-compact",), splits=("random",), num_seeds=1)
    budget = plan.budgets["splstm-compact"]
    config = acc.run_config(plan, "splstm-compact", budget, 0, "random")
    assert acc.shared_events_of(config, seq)["test"] <= SHARED_EVENTS_LIMIT
    acc.refuse_shared_events(plan, "splstm-compact", budget, "random", seq)  # today's recipe: nothing shared
    leaky = replace(plan, recipe_overrides={"random": ('data.window="count"', "data.window_events=100000")})
    with pytest.raises(RuntimeError, match=r"share \d+ % of their events with its training windows on average.* refused"):
        acc.refuse_shared_events(leaky, "splstm-compact", budget, "random", seq)
