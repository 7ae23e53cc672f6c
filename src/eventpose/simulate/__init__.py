"""Event simulator: planar procedural scenes, hand-held-like trajectories, ESIM-style events.

``simulate_sequence(scene, motion, duration_s, seed)`` returns a
:class:`~eventpose.types.Sequence`; ``write_simulated_sequence(out, ...)`` writes it in the Event
Camera Dataset layout; ``simulate_suite(out, ...)`` writes the paper's experiment archetypes.
"""

from eventpose.simulate.esim import (
    EventSimulatorConfig,
    sample_contrast_thresholds,
    simulate_events,
)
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

#: sequences of the paper's random split (70 % / 30 % of images drawn at random)
PAPER_RANDOM_SPLIT = ("shapes_rotation", "boxes_translation", "shapes_translation", "dynamic_6dof",
                      "hdr_poster", "poster_translation")
#: sequences of the paper's novel split (first 70 % in time train, last 30 % test)
PAPER_NOVEL_SPLIT = ("shapes_rotation", "shapes_translation", "shapes_6dof")

__all__ = [
    "GENERATOR_VERSION", "MOTIONS", "PAPER_NOVEL_SPLIT", "PAPER_RANDOM_SPLIT", "SCENES", "SUITE", "EventSimulatorConfig",
    "build_scene", "default_calibration", "make_trajectory", "sample_contrast_thresholds",
    "simulate_events", "simulate_sequence", "simulate_suite", "simulation_stamp", "write_frames", "write_simulated_sequence",
]
