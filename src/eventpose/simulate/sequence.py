"""Simulated sequences end to end: scene x motion -> :class:`~eventpose.types.Sequence`, written in
the Event Camera Dataset's layout, and the suite of the paper's experiments."""

from __future__ import annotations

import logging
import os
import zlib
from pathlib import Path

import numpy as np

from eventpose.atomic import atomic_folder, check_output
from eventpose.errors import InputError
from eventpose.io import write_sequence
from eventpose.simulate.esim import (
    EventSimulatorConfig,
    sample_contrast_thresholds,
    simulate_events,
)
from eventpose.simulate.mocap import MocapModel, apply_mocap
from eventpose.simulate.render import SceneRenderer
from eventpose.simulate.scene import SCENES, Scene, build_scene
from eventpose.simulate.trajectory import MOTIONS, Trajectory, make_trajectory
from eventpose.types import DEFAULT_HEIGHT, DEFAULT_WIDTH, Calibration, Sequence

log = logging.getLogger(__name__)

#: the simulator's version: raised whenever a seed's sequence changes, so a folder simulated by
#: an older one is not taken for this one's (3: the DAVIS240C-like sensor: asymmetric thresholds
#: with per-event noise, photoreceptor low-pass, leak, shot noise, hot pixels, and the dataset's
#: lens distortion and intrinsics, and ground truth like a motion capture; 2: the trajectories' speed evenness, envelope pacing and
#: envelope limit; 1: before them, and folders without a stamp)
GENERATOR_VERSION = 3
#: the stamp a simulated folder carries: the version and the settings it was simulated with
SIMULATION_STAMP = "simulation.json"

#: (scene, motion) of each suite sequence, by the dataset's folder names
SUITE = {
    "shapes_rotation": ("shapes", "rotation"),
    "boxes_translation": ("boxes", "translation"),
    "shapes_translation": ("shapes", "translation"),
    "dynamic_6dof": ("dynamic", "6dof"),
    "hdr_poster": ("hdr", "6dof"),
    "poster_translation": ("poster", "translation"),
    "shapes_6dof": ("shapes", "6dof"),
}


#: the Event Camera Dataset's DAVIS240C calibration (its calib.txt): fx fy cx cy in px of the
#: 240 x 180 sensor, and radial-tangential distortion k1 k2 p1 p2 k3
DAVIS240C_CALIBRATION = Calibration(199.092366542, 198.82882047, 132.192071378, 110.712660011,
                                    distortion=(-0.368436311798, 0.150947243557, -0.000296130534385,
                                                -0.000759431726241, 0.0))


def default_calibration(width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT) -> Calibration:
    """The dataset's DAVIS240C calibration (:data:`DAVIS240C_CALIBRATION`, with its lens
    distortion) for a 240 x 180 sensor; for another size its focal lengths and cx scaled with
    ``width`` / 240 and cy with ``height`` / 180 (the distortion, in normalised coordinates, as it
    is)."""
    c = DAVIS240C_CALIBRATION
    sx, sy = width / DEFAULT_WIDTH, height / DEFAULT_HEIGHT
    return Calibration(c.fx * sx, c.fy * sx, c.cx * sx, c.cy * sy, distortion=c.distortion)


def simulation_streams(seed: int, scene_seed: int | None = None) -> dict[str, np.random.Generator]:
    """Independent generators per part ("scene", "trajectory", "thresholds", "noise", "mocap") of
    the simulation with ``seed`` (textures from ``scene_seed``, default ``seed``), so e.g. a longer
    duration keeps the same textures, the trajectory can be drawn without rendering, and the
    ground truth's mocap errors (:mod:`eventpose.simulate.mocap`) leave the events as they are."""
    scene_seq = np.random.SeedSequence([seed if scene_seed is None else scene_seed, 0])
    trajectory_seq, threshold_seq, noise_seq = np.random.SeedSequence([seed, 1]).spawn(3)
    return {
        "scene": np.random.default_rng(scene_seq),
        "trajectory": np.random.default_rng(trajectory_seq),
        "thresholds": np.random.default_rng(threshold_seq),
        "noise": np.random.default_rng(noise_seq),
        # its own root, so that no other stream moves with it (nor it with them)
        "mocap": np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(b"mocap")])),
    }


def _check(scene: str, motion: str, duration_s: float, rate_hz: float) -> None:
    if scene not in SCENES:
        raise InputError(f"unknown scene; choose one of {', '.join(SCENES)}", value=scene)
    if motion not in MOTIONS:
        raise InputError(f"unknown motion; choose one of {', '.join(MOTIONS)}", value=motion)
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise InputError("duration must be a positive number of seconds", value=duration_s)
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise InputError("ground-truth rate must be a positive number of Hz", value=rate_hz)


def ground_truth_times(duration_s: float, rate_hz: float) -> np.ndarray:
    """(M,) float64 s: k / rate_hz for k = 0 .. floor(duration_s * rate_hz)."""
    return np.arange(int(np.floor(duration_s * rate_hz + 1e-9)) + 1) / rate_hz


def simulate_sequence(scene: str, motion: str, duration_s: float, seed: int, rate_hz: float = 200.0, *,
                      width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT,
                      calibration: Calibration | None = None, config: EventSimulatorConfig | None = None,
                      scene_seed: int | None = None, name: str | None = None,
                      mocap: MocapModel | None = MocapModel(), progress: bool = False) -> Sequence:
    """Simulate ``duration_s`` s of scene ``scene`` (see :data:`eventpose.simulate.SCENES`) seen
    along a ``motion`` trajectory (see :data:`eventpose.simulate.MOTIONS`).

    Returns a :class:`~eventpose.types.Sequence`: events in (0, duration_s] s, ground truth at
    ``rate_hz`` (camera poses in the world from t = 0) as the motion capture ``mocap`` records
    them (default :class:`~eventpose.simulate.mocap.MocapModel`'s: noise, a clock offset, dropped
    poses; None or ``MocapModel.exact()``: the exact poses at k / ``rate_hz``), ``calibration``
    (default :func:`default_calibration`), sensor ``width`` x ``height``. Deterministic for a given
    ``seed``; ``scene_seed`` (default ``seed``) draws the textures alone, so sequences of one scene
    can share it; ``mocap`` draws from a stream of its own, so the events do not depend on it.
    ``progress`` shows a tqdm bar on stderr.

    >>> seq = simulate_sequence("shapes", "6dof", 0.01, seed=0, width=48, height=36, mocap=None)
    >>> seq.shape, float(seq.poses.t[-1])
    ((36, 48), 0.01)
    """
    _check(scene, motion, duration_s, rate_hz)
    streams = simulation_streams(seed, scene_seed)
    world = build_scene(scene, streams["scene"])
    trajectory = make_trajectory(motion, duration_s, streams["trajectory"])
    calibration = calibration if calibration is not None else default_calibration(width, height)
    config = config if config is not None else EventSimulatorConfig()
    events = simulate_scene_events(world, trajectory, calibration, width, height, config,
                                   streams["thresholds"], streams["noise"], progress=progress)
    poses = apply_mocap(trajectory.poses(ground_truth_times(duration_s, rate_hz)), mocap, streams["mocap"])
    return Sequence(name or f"{scene}_{motion}", events, poses, calibration, width, height)


def simulate_scene_events(scene: Scene, trajectory: Trajectory, calibration: Calibration, width: int,
                          height: int, config: EventSimulatorConfig, threshold_rng: np.random.Generator,
                          noise_rng: np.random.Generator, *, progress: bool = False,
                          t_start_s: float = 0.0, t_end_s: float | None = None):
    """Events (an :class:`~eventpose.types.EventArray`) of ``scene`` along ``trajectory`` over
    (t_start_s, t_end_s] s (default all of it: (0, trajectory.duration_s]); the renderer is
    stateless and the thresholds are drawn per pixel, so an interval can be simulated alone (the
    pixels start settled at ``t_start_s``)."""
    c_pos, c_neg = sample_contrast_thresholds((height, width), config, threshold_rng)

    renderer = SceneRenderer(scene, calibration, width, height)

    def render_log(t: float) -> np.ndarray:
        rotation, position = trajectory.pose_matrix(t)
        return renderer.render_log(rotation, position, t, config.log_eps)

    t_end_s = trajectory.duration_s if t_end_s is None else t_end_s
    return simulate_events(render_log, t_start_s, t_end_s, c_pos, c_neg, config, noise_rng, progress=progress)


def write_simulated_sequence(out: str | os.PathLike, scene: str, motion: str, duration_s: float, seed: int,
                             rate_hz: float = 200.0, *, frames_hz: float | None = None, progress: bool = False,
                             force: bool = False, **kwargs) -> Path:
    """:func:`simulate_sequence`, written to folder ``out`` (events.txt, groundtruth.txt,
    calib.txt, via :func:`eventpose.io.write_sequence`); with ``frames_hz`` also intensity frames
    like the DAVIS's APS (images.txt ``t images/frame_XXXXXXXX.png``, 8-bit gamma-encoded PNGs).
    ``kwargs`` go to :func:`simulate_sequence` (its ``mocap`` model too: the stamp records its
    settings, ``"mocap": null`` for the exact poses). Returns the folder.

    The folder appears whole when it is complete (:func:`eventpose.atomic.atomic_folder`); one
    that holds anything already (a recording, an earlier simulation) is an InputError before
    anything is simulated, unless ``force``, which replaces it whole."""

    with atomic_folder(out, force=force) as tmp:
        seq = simulate_sequence(scene, motion, duration_s, seed, rate_hz, progress=progress, **kwargs)
        # events.txt carries no sensor size; a non-default one goes into a "width height" first line
        header = (seq.width, seq.height) != (DEFAULT_WIDTH, DEFAULT_HEIGHT)
        write_sequence(tmp, seq, write_header=header)
        config = kwargs.get("config") or EventSimulatorConfig()
        c = seq.calibration
        _write_stamp(tmp, {"scene": scene, "motion": motion, "duration_s": float(duration_s), "seed": int(seed),
                           "rate_hz": float(rate_hz), "scene_seed": kwargs.get("scene_seed"),
                           "width": seq.width, "height": seq.height, "mocap": _mocap_settings(kwargs),
                           "calibration": [float(v) for v in (c.fx, c.fy, c.cx, c.cy, *c.distortion)],
                           "sensor": config.as_dict()})
        if frames_hz is not None:
            write_frames(tmp, scene, motion, duration_s, seed, frames_hz, width=seq.width, height=seq.height,
                         calibration=seq.calibration, scene_seed=kwargs.get("scene_seed"))
    path = Path(out)
    log.info("wrote %s: %d events, %d poses", path, len(seq.events), len(seq.poses))
    return path


def _mocap_settings(kwargs: dict) -> dict | None:
    """The stamp's record of the mocap model ``kwargs`` give :func:`simulate_sequence` (its
    default when they give none): its settings, or None for the exact poses."""
    model = kwargs.get("mocap", MocapModel())
    return None if model is None or model.is_exact else model.to_dict()


def _write_stamp(folder: Path, settings: dict) -> None:
    """``folder/simulation.json``: GENERATOR_VERSION and ``settings`` (a temporary file, renamed)."""
    import json

    tmp = folder / (SIMULATION_STAMP + ".tmp")
    tmp.write_text(json.dumps({"generator_version": GENERATOR_VERSION, **settings}, indent=1) + "\n")
    os.replace(tmp, folder / SIMULATION_STAMP)


def simulation_stamp(folder: str | os.PathLike) -> dict | None:
    """The stamp of a simulated folder (``generator_version`` and the settings), or None for a
    folder without one (a recording, or simulated before stamps: version 1)."""
    import json

    path = Path(folder) / SIMULATION_STAMP
    if not path.exists():
        return None
    try:
        stamp = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"unreadable simulation stamp ({err})", path=path) from err
    if not isinstance(stamp, dict) or not isinstance(stamp.get("generator_version"), int):
        raise InputError("a simulation stamp must be a JSON object with an integer generator_version", path=path,
                         value=str(stamp)[:80])
    return stamp


def write_frames(folder: str | os.PathLike, scene: str, motion: str, duration_s: float, seed: int,
                 frames_hz: float, *, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT,
                 calibration: Calibration | None = None, scene_seed: int | None = None) -> Path:
    """Intensity frames of the sequence :func:`simulate_sequence` makes with the same arguments,
    at ``frames_hz``: ``folder/images/frame_XXXXXXXX.png`` (uint8, gamma 1/2.2) and
    ``folder/images.txt`` (``t images/frame_XXXXXXXX.png``). Returns images.txt's path."""
    import cv2

    _check(scene, motion, duration_s, frames_hz)
    streams = simulation_streams(seed, scene_seed)
    renderer = SceneRenderer(build_scene(scene, streams["scene"]),
                             calibration if calibration is not None else default_calibration(width, height),
                             width, height)
    trajectory = make_trajectory(motion, duration_s, streams["trajectory"])
    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    lines = []
    for k, t in enumerate(ground_truth_times(duration_s, frames_hz)):
        rotation, position = trajectory.pose_matrix(float(t))
        image = renderer.render(rotation, position, float(t))
        name = f"images/frame_{k:08d}.png"
        cv2.imwrite(str(folder / name), np.round(255 * np.clip(image, 0, 1) ** (1 / 2.2)).astype(np.uint8))
        lines.append(f"{t:.9f} {name}\n")
    path = folder / "images.txt"
    path.write_text("".join(lines))
    return path


def suite_seed(seed: int, name: str) -> int:
    """The seed of suite sequence ``name`` derived from the suite's ``seed``."""
    return int(np.random.SeedSequence([seed, zlib.crc32(name.encode())]).generate_state(1)[0])


#: the suite's default length per sequence, as the dataset's recordings (about 60 s each)
SUITE_DURATION_S = 60.0


def simulate_suite(out: str | os.PathLike, duration_s: float = SUITE_DURATION_S, seed: int = 0,
                   progress: bool = False, names: tuple[str, ...] | None = None, jobs: int = 1,
                   force: bool = False, **kwargs) -> list[Path]:
    """Write the archetypes of the paper's experiments (:data:`SUITE`, or the subset ``names``),
    each into ``out/NAME`` like the dataset's folders. Sequences of one scene share its textures
    (``scene_seed`` = ``seed``); their trajectories, thresholds and noise differ. ``jobs`` > 1
    simulates that many sequences at once in worker processes (the result is the same; ``progress``
    then counts the sequences done instead of each one's frames). Returns
    the folders, in the order of ``names``. A member's folder that holds anything already is an
    InputError before any is simulated, unless ``force``, which replaces each whole
    (:func:`write_simulated_sequence`)."""
    names = tuple(SUITE) if names is None else tuple(names)
    unknown = [n for n in names if n not in SUITE]
    if unknown:
        raise InputError(f"unknown suite sequence; choose from {', '.join(SUITE)}", value=unknown[0])
    tasks = [(Path(out) / name, *SUITE[name], duration_s, suite_seed(seed, name), seed, name) for name in names]
    for task in tasks:
        check_output(task[0], force=force)
    kwargs["force"] = force
    if jobs <= 1 or len(tasks) <= 1:
        return [_simulate_suite_member(task, progress, kwargs) for task in tasks]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from eventpose.progress import progress_bar

    log.info("simulating %d sequences in %d worker processes", len(tasks), jobs)
    # the workers draw no bars of their own (they would overwrite each other): one bar counts the
    # sequences done of all
    bar = progress_bar(len(tasks), unit="seq", desc=f"simulate-suite ({jobs} jobs)", enabled=progress)
    try:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(_simulate_suite_member, task, False, kwargs) for task in tasks]
            for future in as_completed(futures):
                future.result()  # a worker's error, at once
                if bar is not None:
                    bar.update(1)
            return [future.result() for future in futures]
    finally:
        if bar is not None:
            bar.close()


def _simulate_suite_member(task: tuple, progress: bool, kwargs: dict) -> Path:
    folder, scene, motion, duration_s, member_seed, scene_seed, name = task
    log.info("simulating %s (%s, %s, %.1f s)", name, scene, motion, duration_s)
    return write_simulated_sequence(folder, scene, motion, duration_s, member_seed, progress=progress,
                                    scene_seed=scene_seed, name=name, **kwargs)
