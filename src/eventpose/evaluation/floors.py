"""The three solvability floors every accuracy table carries beside its models (DESIGN.md, "Honest
accuracy"), fitted on exactly the windows the models trained on:

- "mean pose": the mean training pose for every test window (:func:`baselines.mean_pose`); a model
  no better has learnt nothing from the images;
- "nearest image": the pose of the training window whose image is nearest to the test window's
  (L1 on the paper's polarity image averaged over 4 x 4 blocks, :func:`floor_images`); a lookup;
- "oracle nearest pose": an ORACLE, not a method: for each test label the closest training label
  (:func:`baselines.oracle_nearest_poses`). It reads the test labels; it says how solvable a split is.

A retrieval run (a model with ``nearest_poses``: :mod:`eventpose.models.retrieval`) adds a fourth,
"learned nearest image" (:data:`LEARNED_FLOOR`): the pose of the training window nearest by the
run's own learned descriptor (k = 1, no relative head), beside the pixel-L1 nearest image; the
other models' evaluations do not compute it (:func:`floor_names` lists what a record holds).

The ratios oracle / mean pose of the median errors (position, orientation) measure that: well
below 1, the test poses were visited in training and the split tests relocalization; above
:data:`EXTRAPOLATION_RATIO` on a novel split, the test asks for poses no training window had,
and the split tests extrapolation rather than relocalization (:func:`extrapolation_note`).

Pure numpy: poses are (N, 7) float64 [px, py, pz (m), qx, qy, qz, qw]; errors in m and degrees.
"""

from __future__ import annotations

import numpy as np

from eventpose.data.representations import codes_to_image, polarity_codes
from eventpose.data.splits import STATIC_ORIENTATION_DEG, STATIC_POSITION_M
from eventpose.data.windows import Windows, select_fraction, window_labels
from eventpose.evaluation.baselines import (
    downsample_images,
    nearest_neighbour_poses,
    oracle_nearest_poses,
    predict_mean_pose,
)
from eventpose.evaluation.metrics import (
    MEDIAN_KEYS,
    pose_errors,
    ratio,
    summarize_errors,
)

#: the floors, in the order tables show them
FLOORS = ("mean pose", "nearest image", "oracle nearest pose")
ORACLE_FLOOR = "oracle nearest pose"
#: how a table labels each floor (the oracle says it is one wherever it is shown)
FLOOR_LABELS = {"mean pose": "mean pose (floor)", "nearest image": "nearest image (floor)",
                "oracle nearest pose": "oracle nearest pose (oracle: reads test labels)"}
#: a retrieval run's own floor: its learned descriptor's nearest training window (k = 1)
LEARNED_FLOOR = "learned nearest image"
FLOOR_LABELS[LEARNED_FLOOR] = "learned nearest image (floor: the run's descriptor, k = 1)"
#: the nearest image compares the paper's image averaged over blocks of this many pixels a side
NEAREST_IMAGE_FACTOR = 4
#: a novel split whose oracle / mean pose ratio exceeds this tests extrapolation
EXTRAPOLATION_RATIO = 0.25
#: the keys of :func:`oracle_to_mean`
RATIO_KEYS = ("oracle_to_mean_position", "oracle_to_mean_orientation")

#: windows turned into images at a time by :func:`floor_images` (bounds the uint8 temporary)
_CHUNK_WINDOWS = 512


def floor_names(floors: dict) -> tuple[str, ...]:
    """The floors ``floors`` (floor name -> anything) holds, in the order tables show them:
    :data:`FLOORS`, with :data:`LEARNED_FLOOR` after the pixel nearest image where a retrieval
    run's evaluation added it."""
    if LEARNED_FLOOR not in floors:
        return FLOORS
    at = FLOORS.index("nearest image") + 1
    return FLOORS[:at] + (LEARNED_FLOOR,) + FLOORS[at:]


def floor_images(events, windows: Windows, shape: tuple[int, int], *,
                 factor: int = NEAREST_IMAGE_FACTOR) -> np.ndarray:
    """(K, H // factor, W // factor) float32: the paper's polarity image of each window (0 / 0.5 /
    1, :func:`eventpose.data.representations.polarity_codes`) averaged over ``factor`` x ``factor``
    blocks, what the nearest-image floor compares. Built a chunk of windows at a time, so a long
    recording never holds all its full-size images."""
    height, width = shape
    out = np.empty((len(windows), height // factor, width // factor), dtype=np.float32)
    for i in range(0, len(windows), _CHUNK_WINDOWS):
        codes = polarity_codes(events, windows.take(slice(i, i + _CHUNK_WINDOWS)), shape)
        out[i:i + _CHUNK_WINDOWS] = downsample_images(codes_to_image(codes), factor)
    return out


def predict_floors(train_images: np.ndarray, train_poses: np.ndarray, test_images: np.ndarray,
                   test_poses: np.ndarray) -> dict[str, np.ndarray]:
    """The three floors' predictions (Q, 7) for the test windows, by name (:data:`FLOORS`).

    ``train_images`` (M, h, w) and ``train_poses`` (M, 7): the windows a model trained on;
    ``test_images`` (Q, h, w): the test windows' images (:func:`floor_images`), compared by L1 as
    given; ``test_poses`` (Q, 7): the test labels, read by the oracle only.

    >>> train = np.array([[0.0, 0, 0, 0, 0, 0, 1], [2.0, 0, 0, 0, 0, 0, 1]])
    >>> images = np.array([[[0.0, 1.0]], [[1.0, 1.0]]], dtype=np.float32)
    >>> out = predict_floors(images, train, images[:1], np.array([[1.9, 0, 0, 0, 0, 0, 1]]))
    >>> [float(out[name][0, 0]) for name in FLOORS]
    [1.0, 0.0, 2.0]
    """
    nearest, _ = nearest_neighbour_poses(train_images, train_poses, test_images)
    oracle, _ = oracle_nearest_poses(train_poses, test_poses)
    return {"mean pose": predict_mean_pose(train_poses, len(test_poses)), "nearest image": nearest,
            "oracle nearest pose": oracle}


def floor_errors(train_images: np.ndarray, train_poses: np.ndarray, test_images: np.ndarray,
                 test_poses: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each floor's per-window errors (position m (Q,), orientation degrees (Q,)) on the test
    windows, by name; arguments as :func:`predict_floors`."""
    predictions = predict_floors(train_images, train_poses, test_images, test_poses)
    return {name: pose_errors(predictions[name], test_poses) for name in FLOORS}


def score_floors(train_images: np.ndarray, train_poses: np.ndarray, test_images: np.ndarray,
                 test_poses: np.ndarray) -> dict[str, dict[str, float]]:
    """Each floor's four figures (:func:`eventpose.evaluation.metrics.summarize_errors`, m and degrees) on
    the test windows; arguments as :func:`predict_floors`."""
    errors = floor_errors(train_images, train_poses, test_images, test_poses)
    return {name: summarize_errors(*errors[name]) for name in FLOORS}


def sequence_floor_errors(sequence, windows: Windows, train: np.ndarray, test: np.ndarray, *,
                          fractions=(1.0,), train_fraction: float = 1.0,
                          factor: int = NEAREST_IMAGE_FACTOR) -> dict[float, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """The floors' per-window errors on one sequence's split: ``{fraction: {floor: (position m,
    orientation deg)}}``, in the order of ``test``.

    ``train``, ``test`` index ``windows`` (the sequence's windows; labels from its ground truth):
    the windows a model trained on and its test windows. The training images keep the last
    ``train_fraction`` of each window's events (as the model saw them); the test images the last
    ``fraction`` (the robustness study; only the nearest image depends on it). ``factor``: the
    nearest image's block size (:func:`floor_images`)."""
    train_windows = windows.take(np.asarray(train, dtype=np.int64))
    test_windows = windows.take(np.asarray(test, dtype=np.int64))
    train_poses = window_labels(train_windows, sequence.poses).as_array()
    test_poses = window_labels(test_windows, sequence.poses).as_array()
    def images(w: Windows, fraction: float) -> np.ndarray:
        return floor_images(sequence.events, select_fraction(w, fraction), sequence.shape, factor=factor)

    train_images = images(train_windows, train_fraction)
    return {float(f): floor_errors(train_images, train_poses, images(test_windows, f), test_poses) for f in fractions}


def score_sequence_floors(sequence, windows: Windows, train: np.ndarray, test: np.ndarray, *,
                          fractions=(1.0,), train_fraction: float = 1.0,
                          factor: int = NEAREST_IMAGE_FACTOR) -> dict[float, dict[str, dict[str, float]]]:
    """The floors of one sequence's split: ``{fraction: {floor: four figures}}``; arguments as
    :func:`sequence_floor_errors`."""
    errors = sequence_floor_errors(sequence, windows, train, test, fractions=fractions, train_fraction=train_fraction,
                                   factor=factor)
    return {f: {name: summarize_errors(*e[name]) for name in FLOORS} for f, e in errors.items()}


def oracle_to_mean(figures: dict[str, dict[str, float]]) -> dict[str, float | None]:
    """``{"oracle_to_mean_position", "oracle_to_mean_orientation"}``: the oracle's median errors
    over the mean pose's (``figures`` maps floor names to four figures): :func:`ratio`'s, None
    where the mean pose's error is 0.

    >>> oracle_to_mean({"mean pose": {"median_position_m": 0.2, "median_orientation_deg": 10.0},
    ...                 "oracle nearest pose": {"median_position_m": 0.05, "median_orientation_deg": 4.0}})
    {'oracle_to_mean_position': 0.25, 'oracle_to_mean_orientation': 0.4}
    """
    mean, oracle = figures["mean pose"], figures[ORACLE_FLOOR]
    return {key: ratio(oracle[figure], mean[figure])
            for key, figure in zip(RATIO_KEYS, MEDIAN_KEYS)}


def extrapolation_note(split: str, ratios: dict[str, dict[str, float | None]],
                       mean_errors: dict[str, dict[str, float]] | None = None) -> str | None:
    """The sentence a table carries when a novel split tests extrapolation: ``ratios`` maps
    sequence names to their :func:`oracle_to_mean`; None unless ``split`` is "novel" and a ratio
    exceeds :data:`EXTRAPOLATION_RATIO` on some sequence. With ``mean_errors`` (sequence name ->
    the mean pose's figures), a figure whose mean-pose median error is below
    :data:`STATIC_POSITION_M` / :data:`STATIC_ORIENTATION_DEG` is not counted (the sequence barely
    moves in it), and the sentence names those left out.

    >>> ratios = {"rot": {"oracle_to_mean_position": 0.9, "oracle_to_mean_orientation": 0.1}}
    >>> extrapolation_note("novel", ratios, {"rot": {"median_position_m": 0.04, "median_orientation_deg": 17.0}})
    >>> extrapolation_note("novel", ratios) is not None
    True
    """
    if split != "novel":
        return None
    over, still = [], []
    for name, r in ratios.items():
        counted = _moving_figures(mean_errors.get(name) if mean_errors else None)
        still += [f"{name}'s {label}" for key, label in zip(RATIO_KEYS, ("position", "orientation"))
                  if not counted[key]]
        if any(counted[k] and r[k] is not None and r[k] > EXTRAPOLATION_RATIO for k in RATIO_KEYS):
            position, orientation = ("-" if r[k] is None else f"{r[k]:.2f}" for k in RATIO_KEYS)
            over.append(f"{name} ({position} in position, {orientation} in orientation)")
    if not over:
        return None
    text = (f"this split tests extrapolation rather than relocalization: the oracle nearest training pose is above "
            f"{EXTRAPOLATION_RATIO:g} of the mean pose's median error on {', '.join(over)}, so the test asks for "
            "poses that no training window had")
    if still:
        text += (f" (not counted: {', '.join(still)}, where the mean pose is within {100 * STATIC_POSITION_M:g} cm / "
                 f"{STATIC_ORIENTATION_DEG:g} deg and there is nothing to relocalize)")
    return text


def _moving_figures(mean: dict[str, float] | None) -> dict[str, bool]:
    """Per ratio key, whether the sequence moves in that figure (True without the mean pose's figures)."""
    if mean is None:
        return {key: True for key in RATIO_KEYS}
    return {RATIO_KEYS[0]: not float(mean["median_position_m"]) < STATIC_POSITION_M,
            RATIO_KEYS[1]: not float(mean["median_orientation_deg"]) < STATIC_ORIENTATION_DEG}


def fitted_on_text(num_train: list[int], *, train_stride: int | None = 1, max_train_images: int | None = None,
                   who: str = "the model") -> str:
    """The line a table carries on what its floors were fitted on: ``num_train`` windows per
    sequence (those that trained), thinned by ``train_stride`` / ``max_train_images``
    (``train_stride`` None: the sequences were thinned differently).

    >>> fitted_on_text([25], train_stride=2)
    'floors fitted on exactly the 25 windows the model trained on (validation excluded; every 2nd training window)'
    """
    if len(num_train) == 1:
        what = f"the {num_train[0]} windows {who} trained on"
    else:
        what = f"the windows {who} trained on, each sequence's own ({', '.join(map(str, num_train))})"
    how = ["validation excluded"]
    if train_stride is None:
        how.append("thinned differently per sequence")
    elif train_stride > 1:
        how.append(f"every {_ordinal(train_stride)} training window")
    if train_stride is not None and max_train_images is not None:
        how.append(f"at most {max_train_images}")
    return f"floors fitted on exactly {what} ({'; '.join(how)})"


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


#: the keys of :func:`gap_closed_shares`
GAP_KEYS = ("gap_closed_position", "gap_closed_orientation")


def gap_closed_shares(model: dict[str, float], floors: dict[str, dict[str, float]]) -> dict[str, float | None]:
    """``{"gap_closed_position", "gap_closed_orientation"}``: :func:`gap_closed` of a model's
    median errors (``model``: the four figures) between the mean pose and the oracle
    (``floors``: floor name -> four figures)."""
    mean, oracle = floors["mean pose"], floors[ORACLE_FLOOR]
    return {key: gap_closed(mean[figure], model[figure], oracle[figure])
            for key, figure in zip(GAP_KEYS, MEDIAN_KEYS)}


def gap_closed_sentence(who: str, shares: dict[str, float | None], mean_pose: dict[str, float] | None = None, *,
                        gap: str = "of the gap between the mean pose and the oracle") -> str:
    """``who`` closes what share ``gap`` in each median figure (``shares``: :func:`gap_closed_shares`;
    "-" where there is no gap), as the tables count it: with ``mean_pose`` (the mean pose's
    figures), a figure the sequence barely moves in (:data:`STATIC_POSITION_M` /
    :data:`STATIC_ORIENTATION_DEG`, as :func:`extrapolation_note` counts) is not counted.

    >>> gap_closed_sentence("m", {"gap_closed_position": -0.28, "gap_closed_orientation": 0.94},
    ...                     {"median_position_m": 0.045, "median_orientation_deg": 17.8})
    'm closes 94 % of the gap between the mean pose and the oracle in orientation; position not counted (the mean pose is within 5 cm: nothing to relocalize)'
    """
    counted = _moving_figures(mean_pose)
    shown, left = [], []
    for key, ratio_key, label, within in zip(GAP_KEYS, RATIO_KEYS, ("position", "orientation"),
                                             (f"{100 * STATIC_POSITION_M:g} cm", f"{STATIC_ORIENTATION_DEG:g} deg")):
        if counted[ratio_key]:
            value = shares.get(key)
            shown.append(("-" if value is None else f"{100 * value:.0f} %", label))
        else:
            left.append((label, within))
    if shown:
        (share, label), rest = shown[0], shown[1:]
        text = f"{who} closes {share} {gap} in {label}" + "".join(f", {s} in {lab}" for s, lab in rest)
    else:
        text = f"{who}: no figure to count"
    if left:
        text += (f"; {' and '.join(label for label, _ in left)} not counted (the mean pose is within "
                 f"{' / '.join(within for _, within in left)}: nothing to relocalize)")
    return text


def gap_closed(mean: float, model: float, oracle: float) -> float | None:
    """The share of the mean-pose-to-oracle gap a model closes, (mean - model) / (mean - oracle):
    1 as good as the oracle, 0 no better than the mean pose, below 0 worse. None when the oracle
    is no better than the mean pose (no gap to close).

    >>> gap_closed(1.0, 0.75, 0.5)
    0.5
    """
    return ratio(float(mean) - float(model), float(mean) - float(oracle))
