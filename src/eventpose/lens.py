"""The dataset's camera model in numpy: pixels to viewing rays and rays back to pixels.

A :class:`~eventpose.types.Calibration` is a pinhole (fx, fy, cx, cy in pixels) with the Event
Camera Dataset's lens distortion (k1, k2, p1, p2, k3 in its calib.txt: OpenCV's radial-tangential
model). A normalised pinhole point (x, y) (the ray (x, y, 1) in the camera frame: x right, y down,
z forward) lands at the distorted point

    r2 = x^2 + y^2,  radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2),  yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

and the pixel (fx xd + cx, fy yd + cy). :func:`distort` is that map; :func:`undistort` inverts
it by OpenCV's fixed-point iteration; :func:`pixel_rays` holds every pixel's ray, checked to
reproject within 0.01 px (a distortion that cannot be inverted over the sensor is a ValueError,
as the simulator's renderer says of it), and :func:`project` takes rays to pixels. Used by the
view-rotation augmentation (:mod:`eventpose.data.augment`), which moves each event to the pixel
a rotated camera sees its ray at; no OpenCV needed.

>>> from eventpose.types import Calibration
>>> c = Calibration(200.0, 200.0, 120.0, 90.0, (-0.37, 0.15, 0.0, 0.0, 0.0))
>>> rays = pixel_rays(c, (180, 240))
>>> u, v = project(rays[10, 20][None], c)
>>> round(float(u[0]), 6), round(float(v[0]), 6)
(20.0, 10.0)
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from eventpose.types import Calibration

#: how far (px) the rays of :func:`pixel_rays` may reproject from their pixels
REPROJECTION_TOLERANCE_PX = 0.01


def _coefficients(calibration: Calibration) -> np.ndarray:
    coeffs = np.zeros(5)
    given = np.asarray(calibration.distortion, dtype=np.float64)[:5]
    coeffs[:given.size] = given
    return coeffs


def distort(x: np.ndarray, y: np.ndarray, coeffs) -> tuple[np.ndarray, np.ndarray]:
    """Distorted normalised coordinates (xd, yd) of normalised pinhole ones (x, y) (module docstring)."""
    k1, k2, p1, p2, k3 = np.asarray(coeffs, dtype=np.float64)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)


def undistort(xd: np.ndarray, yd: np.ndarray, coeffs, iterations: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Normalised pinhole coordinates (x, y) whose :func:`distort` is (xd, yd), by fixed-point
    iteration x = (xd - tangential(x)) / radial(x) from x = xd (OpenCV's undistortPoints)."""
    k1, k2, p1, p2, k3 = np.asarray(coeffs, dtype=np.float64)
    x, y = np.array(xd, dtype=np.float64), np.array(yd, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # a diverging one ends NaN or inf
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x, y = (xd - dx) / radial, (yd - dy) / radial
    return x, y


@lru_cache(maxsize=8)
def _pixel_rays(calibration: Calibration, shape: tuple[int, int]) -> np.ndarray:
    height, width = shape
    coeffs = _coefficients(calibration)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    xd, yd = (xs - calibration.cx) / calibration.fx, (ys - calibration.cy) / calibration.fy
    x, y = undistort(xd, yd, coeffs) if np.any(coeffs) else (xd, yd)
    rays = np.stack([x, y, np.ones_like(x)], axis=-1)
    u, v = project(rays.reshape(-1, 3), calibration)
    with np.errstate(over="ignore", invalid="ignore"):
        off = np.maximum(np.abs(u - xs.ravel()), np.abs(v - ys.ravel()))
    error = float(np.max(np.where(np.isfinite(off), off, np.inf), initial=0.0))
    if not error < REPROJECTION_TOLERANCE_PX:
        raise ValueError(f"the lens distortion {tuple(coeffs)} cannot be inverted over a {width} x {height} sensor "
                         f"(undistortion reprojects {error:.3g} px off)")
    rays.setflags(write=False)
    return rays


def pixel_rays(calibration: Calibration, shape: tuple[int, int]) -> np.ndarray:
    """(height, width, 3) float64 read-only: the ray (x, y, 1) each pixel's centre sees, lens
    distortion undone; computed once for a calibration and ``shape`` (height, width)."""
    return _pixel_rays(calibration, (int(shape[0]), int(shape[1])))


def project(rays: np.ndarray, calibration: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) float64 of camera-frame rays (N, 3), lens distortion applied;
    NaN for a ray that does not point forward (z <= 0)."""
    rays = np.asarray(rays, dtype=np.float64)
    z = rays[:, 2]
    forward = z > 0
    safe = np.where(forward, z, 1.0)
    xd, yd = distort(rays[:, 0] / safe, rays[:, 1] / safe, _coefficients(calibration))
    u = np.where(forward, calibration.fx * xd + calibration.cx, np.nan)
    v = np.where(forward, calibration.fy * yd + calibration.cy, np.nan)
    return u, v
