"""Shared fixtures: tiny hand-made sequences (no downloads).

The tests are grouped by layer (core, io, simulate, data, models, runs, training, evaluation,
deploy, workflows, cli, bench), one folder each. Some take a helper from another layer's test
module (``from test_train import tiny_config``), so every layer folder is on ``sys.path``
from the start, whatever the order pytest collects them in.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from eventpose.errors import InputError
from eventpose.types import EventArray, PoseArray, Sequence

for _layer in sorted(p for p in Path(__file__).parent.iterdir() if p.is_dir() and not p.name.startswith((".", "_"))):
    if str(_layer) not in sys.path:
        sys.path.append(str(_layer))


def make_sequence(num_poses: int = 41, rate_hz: float = 200.0, events_per_window: int = 50, *,
                  width: int = 24, height: int = 18, seed: int = 0) -> Sequence:
    """A small random sequence: poses on a smooth path, random events between stamps."""
    rng = np.random.default_rng(seed)
    t_pose = np.arange(num_poses) / rate_hz
    n = (num_poses - 1) * events_per_window
    t = np.sort(rng.uniform(t_pose[0], t_pose[-1], n))
    t[0], t[-1] = t_pose[0], t_pose[-1]
    events = EventArray.from_columns(t, rng.integers(0, width, n), rng.integers(0, height, n), rng.integers(0, 2, n))
    angle = 0.5 * np.sin(2 * np.pi * t_pose)
    position = np.stack([np.cos(t_pose), np.sin(t_pose), 1.0 + 0.1 * t_pose], axis=1)
    quaternion = np.stack([np.zeros_like(angle), np.sin(angle / 2), np.zeros_like(angle), np.cos(angle / 2)], axis=1)
    return Sequence("tiny", events, PoseArray(t_pose, position, quaternion), None, width, height)


@pytest.fixture
def tiny_sequence() -> Sequence:
    return make_sequence()


def expect_input_error(fn, *parts) -> str:
    """Call ``fn``; it must raise one InputError whose one-line message contains every ``part``."""
    with pytest.raises(InputError) as err:
        fn()
    text = str(err.value)
    assert "\n" not in text
    for part in parts:
        assert part in text, text
    return text
