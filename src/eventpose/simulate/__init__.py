"""Event simulator: planar procedural scenes, hand-held-like trajectories, ESIM-style events.

``simulate_sequence(scene, motion, duration_s, seed)`` returns a
:class:`~eventpose.types.Sequence`; ``write_simulated_sequence(out, ...)`` writes it in the Event
Camera Dataset layout; ``simulate_suite(out, ...)`` writes the paper's experiment archetypes. Their
ground truth is what a motion capture would record (``MocapModel``: noise, a clock offset, dropped
poses; ``mocap=None`` for the exact poses).

The simulator draws with OpenCV (``cv2``: the ``simulate`` extra, or any OpenCV build already
installed); importing it without one is one :class:`~eventpose.errors.MissingExtraError` line.
"""

from eventpose.errors import require_extra

# the modules below import cv2: checked first, so that its absence is one line, not a traceback
require_extra("cv2", "simulate", "the event simulator")

from eventpose.simulate.esim import (
    EventSimulatorConfig,
    sample_contrast_thresholds,
    simulate_events,
)
from eventpose.simulate.mocap import MocapModel, apply_mocap
from eventpose.simulate.scene import SCENES, build_scene
from eventpose.simulate.sequence import (
    GENERATOR_VERSION,
    SUITE,
    default_calibration,
    simulate_sequence,
    simulate_suite,
    simulation_stamp,
    write_frames,
    write_simulated_sequence,
)
from eventpose.simulate.trajectory import MOTIONS, make_trajectory

__all__ = [
    "GENERATOR_VERSION", "MOTIONS", "SCENES", "SUITE", "EventSimulatorConfig", "MocapModel", "apply_mocap",
    "build_scene", "default_calibration", "make_trajectory", "sample_contrast_thresholds",
    "simulate_events", "simulate_sequence", "simulate_suite", "simulation_stamp", "write_frames", "write_simulated_sequence",
]
