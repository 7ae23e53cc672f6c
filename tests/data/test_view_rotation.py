"""The view rotation (data.augment.rotate_deg) and the lens model it stands on (eventpose.geometry)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import make_sequence

from eventpose.data.augment import Augmentation, augment_windows, draw_view_rotations, rotate_pixels
from eventpose.data.datasets import EventWindowDataset
from eventpose.data.windows import sequence_windows
from eventpose.errors import InputError
from eventpose.geometry import (
    distort,
    pixel_rays,
    project,
    quaternion_angle_deg,
    quaternion_multiply,
    quaternion_to_matrix,
    undistort,
)
from eventpose.types import Calibration

#: the Event Camera Dataset's DAVIS240C calib.txt (strong barrel distortion)
DAVIS = Calibration(199.092366542, 198.82882047, 132.192071378, 110.712660011,
                    (-0.368436311798, 0.150947243557, -0.000296130534385, -0.000759431726241, 0.0))
SHAPE = (180, 240)


def test_pixel_rays_reproject_to_their_pixels_and_agree_with_opencv():
    rays = pixel_rays(DAVIS, SHAPE)
    u, v = project(rays.reshape(-1, 3), DAVIS)
    ys, xs = np.mgrid[0:180, 0:240]
    assert np.abs(u - xs.ravel()).max() < 1e-6 and np.abs(v - ys.ravel()).max() < 1e-6
    assert not rays.flags.writeable and pixel_rays(DAVIS, SHAPE) is rays    # computed once
    cv2 = pytest.importorskip("cv2")
    pts = np.ascontiguousarray(rays.reshape(-1, 3)[::37]).reshape(-1, 1, 3)
    back, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), DAVIS.camera_matrix(), np.array(DAVIS.distortion))
    uu, vv = project(pts.reshape(-1, 3), DAVIS)
    assert np.abs(back.reshape(-1, 2) - np.stack([uu, vv], 1)).max() < 1e-9


def test_undistort_inverts_distort_and_backward_rays_do_not_project():
    x, y = np.array([0.0, 0.3, -0.5]), np.array([0.0, -0.2, 0.4])
    xd, yd = distort(x, y, DAVIS.distortion)
    xu, yu = undistort(xd, yd, DAVIS.distortion)
    assert np.allclose(xu, x, atol=1e-9) and np.allclose(yu, y, atol=1e-9)
    u, v = project(np.array([[0.1, 0.1, -1.0], [0.0, 0.0, 1.0]]), DAVIS)
    assert np.isnan(u[0]) and np.isnan(v[0]) and u[1] == pytest.approx(DAVIS.cx)


def test_an_uninvertible_distortion_is_a_value_error():
    folded = Calibration(100.0, 100.0, 120.0, 90.0, (-2.0, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="cannot be inverted"):
        pixel_rays(folded, SHAPE)


def test_view_rotations_lie_in_the_ball_and_follow_the_generator():
    q = draw_view_rotations(4000, 5.0, np.random.default_rng(3))
    angle = quaternion_angle_deg(q, np.tile([0.0, 0.0, 0.0, 1.0], (len(q), 1)))
    assert angle.max() <= 5.0 + 1e-9 and np.median(angle) > 3.0     # uniform in the ball: most near the edge
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.array_equal(q, draw_view_rotations(4000, 5.0, np.random.default_rng(3)))


def test_an_event_moves_to_where_the_turned_camera_sees_its_world_point():
    """Points at any depth, seen by a camera at pixel (x, y): the camera turned by dR (R' = R dR)
    sees them where rotate_pixels puts the event, to the nearest pixel, whatever the depth."""
    rng = np.random.default_rng(0)
    n = 3000
    x, y = rng.integers(0, 240, n), rng.integers(0, 180, n)
    depth = rng.uniform(0.3, 5.0, n)
    points = pixel_rays(DAVIS, SHAPE)[y, x] * depth[:, None]       # in the camera's frame
    q = draw_view_rotations(n, 6.0, rng)
    seen = np.einsum("nji,nj->ni", quaternion_to_matrix(q), points)  # in the turned camera's: dR^T p
    u, v = project(seen, DAVIS)
    xr, yr, inside = rotate_pixels(x, y, q, DAVIS, SHAPE)
    assert 0.8 < inside.mean() < 1.0                                  # some leave the sensor
    assert np.abs(xr[inside] - u[inside]).max() <= 0.5 + 1e-9 and np.abs(yr[inside] - v[inside]).max() <= 0.5 + 1e-9
    on = (u > -0.5) & (u < 239.5) & (v > -0.5) & (v < 179.5)
    assert np.array_equal(inside, on)
    same, same_y, all_in = rotate_pixels(x, y, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), DAVIS, SHAPE)
    assert np.array_equal(same, x) and np.array_equal(same_y, y) and all_in.all()
    # one rotation a window, given with the events' windows: the pixels of one rotation an event
    owner = rng.integers(0, 7, n)
    per_window = draw_view_rotations(7, 6.0, rng)
    by_event, by_window = rotate_pixels(x, y, per_window[owner], DAVIS, SHAPE), rotate_pixels(
        x, y, per_window, DAVIS, SHAPE, owner)
    assert all(np.array_equal(a, b) for a, b in zip(by_event, by_window)) and not by_event[2].all()


@pytest.fixture(scope="module")
def calibrated():
    seq = make_sequence(num_poses=21, events_per_window=300, width=48, height=36, seed=5)
    calibration = Calibration(40.0, 40.0, 24.0, 18.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
    return dataclasses.replace(seq, calibration=calibration), sequence_windows(seq)


def test_samples_turn_images_and_labels_by_the_same_rotation(calibrated):
    seq, w = calibrated
    pos = np.arange(8)
    aug = Augmentation(rotate_deg=10.0)
    ds = EventWindowDataset(seq, w, pos, augmentation=aug, representation="counts")
    x, y = ds.samples(pos, np.random.default_rng(7))
    q = draw_view_rotations(8, 10.0, np.random.default_rng(7))       # the same first draw
    expected = quaternion_multiply(ds.poses[pos, 3:], q)
    assert np.allclose(quaternion_angle_deg(y[:, 3:].numpy().astype(np.float64), expected), 0.0, atol=1e-3)
    assert np.array_equal(y[:, :3], ds.targets(pos)[:, :3])         # the position is kept
    assert quaternion_angle_deg(y[:, 3:].numpy().astype(np.float64), ds.poses[pos, 3:]).max() > 1.0
    # the images are the windows' events moved by those rotations, the ones leaving dropped
    events, windows = augment_windows(seq.events, w.take(pos), seq.shape, aug, np.random.default_rng(0),
                                      rotations=q, calibration=seq.calibration)
    for k in range(8):
        sl = slice(int(w.start[k]), int(w.stop[k]))
        xr, yr, inside = rotate_pixels(seq.events.x[sl], seq.events.y[sl], np.tile(q[k], (sl.stop - sl.start, 1)),
                                       seq.calibration, seq.shape)
        got = slice(int(windows.start[k]), int(windows.stop[k]))
        assert np.array_equal(events.x[got], xr[inside]) and np.array_equal(events.y[got], yr[inside])
        assert float(x[k].sum()) == inside.sum()                      # counts: one per kept event
    # evaluation (no generator) and a dataset without the rotation leave labels as they are
    assert np.array_equal(ds.samples(pos)[1], ds.targets(pos))
    plain = EventWindowDataset(seq, w, pos, augmentation=Augmentation(drop_max=0.5), representation="counts")
    assert np.array_equal(plain.samples(pos, np.random.default_rng(7))[1], plain.targets(pos))


def test_the_rotation_needs_a_calibration_and_a_sane_angle(calibrated):
    seq, w = calibrated
    bare = dataclasses.replace(seq, calibration=None)
    with pytest.raises(InputError, match="calibration"):
        EventWindowDataset(bare, w, np.arange(4), augmentation=Augmentation(rotate_deg=3.0))
    for bad in (-1.0, 90.0, True):
        with pytest.raises(InputError, match="rotate_deg"):
            Augmentation.from_dict({"rotate_deg": bad})
    with pytest.raises(ValueError, match="rotations"):
        augment_windows(seq.events, w, seq.shape, Augmentation(rotate_deg=3.0), np.random.default_rng(0))
