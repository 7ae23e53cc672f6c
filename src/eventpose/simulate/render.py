"""Rendering a planar scene into the sensor: one homography per plane, warped with
``cv2.warpPerspective`` (INTER_LINEAR) from a mip-mapped texture, composited far to near.

Conventions: ``rotation`` (3, 3) and ``position`` (3,) m are the camera's pose in the world
(camera-to-world rotation, camera centre), the camera frame is x right, y down, z forward, and a
world point X projects to ``K R^T (X - c)``, pixel x the column, y the row, pixel centres at integer
coordinates. Images are float32 (height, width).

Lens distortion: with a calibration's radial-tangential coefficients (k1, k2, p1, p2, k3, as the
dataset's calib.txt and ``cv2.projectPoints``) nonzero, the scene is first drawn as an ideal pinhole
image on a canvas large enough to hold every raw pixel's undistorted position (same focal lengths,
shifted principal point), then ``cv2.remap``-ped into raw pixel coordinates, so a world point lands
where ``cv2.projectPoints`` with those coefficients puts it. The maps are computed once per
renderer.

Mip-mapping: each plane picks a continuous level from its texel footprint at the centre of the
region it covers and blends the two nearest levels (trilinear filtering), so edges stay
band-limited at any distance and the rendered intensity changes smoothly with the pose, which the
event simulator's adaptive time step relies on.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from eventpose.geometry import distortion_coefficients
from eventpose.simulate.scene import Scene, TexturedPlane
from eventpose.types import Calibration

#: a plane corner closer to the camera plane than this (m) makes the plane "straddle" the camera
_MIN_DEPTH_M = 1e-3
#: intensity shown where no surface is seen (only when a plane is hit behind the camera)
_VOID_INTENSITY = 0.5


def plane_to_image_homography(plane: TexturedPlane, rotation: np.ndarray, position: np.ndarray,
                              camera_matrix: np.ndarray, group_rotation: np.ndarray | None = None,
                              group_translation: np.ndarray | None = None) -> np.ndarray:
    """(3, 3) homography from the plane's level-0 texel coordinates (col, row, 1) to pixel
    coordinates (x, y, 1): ``K R^T [s u, s v, o - c]``, the plane first moved by its group's
    placement (X -> group_rotation X + group_translation)."""
    origin, axis_u, axis_v = _placed_frame(plane, group_rotation, group_translation)
    basis = np.stack([plane.texel_m * axis_u, plane.texel_m * axis_v, origin - position], axis=1)
    return camera_matrix @ (rotation.T @ basis)


def _placed_frame(plane, group_rotation, group_translation):
    if group_rotation is None:
        return plane.origin, plane.axis_u, plane.axis_v
    return (group_rotation @ plane.origin + group_translation, group_rotation @ plane.axis_u,
            group_rotation @ plane.axis_v)


def _inverse3(m: np.ndarray) -> np.ndarray:
    """Inverse of a (3, 3) matrix by the adjugate (much faster than np.linalg.inv at this size)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    co_a, co_b, co_c = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co_a + b * co_b + c * co_c
    if det == 0.0:
        raise ValueError("singular homography (the camera lies in a plane of the scene)")
    r = 1.0 / det
    return np.array([[co_a * r, (c * h - b * i) * r, (b * f - c * e) * r],
                     [co_b * r, (a * i - c * g) * r, (c * d - a * f) * r],
                     [co_c * r, (b * g - a * h) * r, (a * e - b * d) * r]])


def _footprint_level(h_inv: np.ndarray, x: float, y: float, num_levels: int) -> float:
    """Continuous mip level at pixel (x, y): log2 of the largest texel step per pixel step."""
    (h00, h01, h02), (h10, h11, h12), (h20, h21, h22) = h_inv.tolist()
    w = h20 * x + h21 * y + h22
    a = (h00 * x + h01 * y + h02) / w
    b = (h10 * x + h11 * y + h12) / w
    # Jacobian of (a, b) with respect to (x, y)
    j00, j01 = (h00 - a * h20) / w, (h01 - a * h21) / w
    j10, j11 = (h10 - b * h20) / w, (h11 - b * h21) / w
    footprint = max(math.hypot(j00, j10), math.hypot(j01, j11), 1e-12)
    return min(max(math.log2(footprint), 0.0), num_levels - 1.0)


def _warp_levels(plane: TexturedPlane, h_inv: np.ndarray, roi: tuple[int, int, int, int]
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """Premultiplied intensity and alpha (each float32 (rows, cols) of ``roi`` = (x0, y0, x1, y1),
    exclusive ends), trilinearly filtered; alpha None for an unbounded plane."""
    x0, y0, x1, y1 = roi
    level = _footprint_level(h_inv, 0.5 * (x0 + x1 - 1), 0.5 * (y0 + y1 - 1), plane.num_levels)
    base = int(level)
    frac = level - base
    size = (x1 - x0, y1 - y0)
    border = cv2.BORDER_REPLICATE if plane.alpha is None else cv2.BORDER_CONSTANT
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    if frac > 1e-4 and base + 1 < plane.num_levels:
        levels = ((base, 1.0 - frac), (base + 1, frac))
    else:
        levels = ((base, 1.0),)
    warped = []
    for lvl, _ in levels:
        # texel i of level l sits on level-0 texel i * 2**l; the ROI shifts the output pixels
        m = h_inv * np.array([[0.5**lvl], [0.5**lvl], [1.0]])
        m = m @ np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
        intensity = cv2.warpPerspective(plane.intensity[lvl], m, size, flags=flags, borderMode=border, borderValue=0.0)
        alpha = None if plane.alpha is None else cv2.warpPerspective(
            plane.alpha[lvl], m, size, flags=flags, borderMode=border, borderValue=0.0)
        warped.append((intensity, alpha))
    if len(levels) == 1:
        return warped[0]
    (i0, a0), (i1, a1) = warped
    w0, w1 = levels[0][1], levels[1][1]
    intensity = cv2.addWeighted(i0, w0, i1, w1, 0.0)
    alpha = None if a0 is None else cv2.addWeighted(a0, w0, a1, w1, 0.0)
    return intensity, alpha


class SceneRenderer:
    """Renders ``scene`` for one camera (``calibration``, ``width`` x ``height``); holds the
    constants a sequence of renders shares (K, its inverse, the image corners' rays).

    >>> from eventpose.simulate.scene import build_scene
    >>> from eventpose.simulate.trajectory import HOME_POSITION, HOME_ROTATION
    >>> r = SceneRenderer(build_scene("shapes", np.random.default_rng(0)), Calibration(50, 50, 30, 20), 60, 40)
    >>> r.render(HOME_ROTATION, HOME_POSITION, 0.0).shape
    (40, 60)
    """

    def __init__(self, scene: Scene, calibration: Calibration, width: int, height: int) -> None:
        self.scene = scene
        self.width = int(width)
        self.height = int(height)
        #: the raw sensor's K; the scene is drawn with the canvas's (the same without distortion)
        self.camera_matrix = calibration.camera_matrix()
        canvas_k, (canvas_w, canvas_h), self._maps = distortion_maps(calibration, self.width, self.height)
        self._canvas_k = canvas_k
        self._canvas_w, self._canvas_h = canvas_w, canvas_h
        self.k_inv = np.linalg.inv(canvas_k)
        corners = np.array([[0.0, canvas_w - 1.0, 0.0, canvas_w - 1.0], [0.0, 0.0, canvas_h - 1.0, canvas_h - 1.0],
                            [1.0, 1.0, 1.0, 1.0]])
        self._corner_rays = self.k_inv @ corners  # (3, 4), camera frame

    def render(self, rotation: np.ndarray, position: np.ndarray, t: float) -> np.ndarray:
        """Linear intensity float32 (height, width) from camera pose (``rotation`` (3, 3)
        camera-to-world, ``position`` (3,) m) at time ``t`` s (which places moving groups)."""
        rotation = np.asarray(rotation, dtype=np.float64)
        position = np.asarray(position, dtype=np.float64)
        image = self._draw(None, self.scene.background, rotation, position, None, None)
        if self.scene.groups:
            placed = [(g, *g.placement(t)) for g in self.scene.groups]
            # painter's order: farthest group first
            dist = [float(np.linalg.norm(gr @ g.centre + gt - position)) for g, gr, gt in placed]
            for i in np.argsort(dist)[::-1]:
                group, gr, gt = placed[i]
                moving = group.motion is not None
                for plane in group.planes:
                    image = self._draw(image, plane, rotation, position, gr if moving else None,
                                       gt if moving else None)
        # a ray that grazes a plane (its horizon runs through the pixel) can come back NaN from
        # warpPerspective: show the void there, so log intensity and events stay finite
        cv2.patchNaNs(image, _VOID_INTENSITY)
        if self._maps is not None:  # the ideal canvas into the raw (distorted) pixels
            image = cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return image

    def render_log(self, rotation: np.ndarray, position: np.ndarray, t: float, eps: float = 1e-3) -> np.ndarray:
        """``log(I + eps)`` float32 (height, width) of :meth:`render`."""
        image = self.render(rotation, position, t)
        return cv2.log(cv2.add(image, float(eps)))

    def _draw(self, image, plane: TexturedPlane, rotation, position, group_rotation, group_translation):
        """Composite ``plane`` over ``image`` (float32 (height, width)), which is modified and
        returned; with ``image`` None (the background plane) a new image is returned. Drawn on
        the ideal pinhole canvas."""
        width, height = self._canvas_w, self._canvas_h
        origin, axis_u, axis_v = _placed_frame(plane, group_rotation, group_translation)
        normal = plane.normal if group_rotation is None else group_rotation @ plane.normal
        plane_offset = float(normal @ (origin - position))
        if plane_offset <= 0 and image is not None:
            return image  # seen from behind (back-face culling)
        h_inv = _inverse3(plane_to_image_homography(plane, rotation, position, self._canvas_k,
                                                    group_rotation, group_translation))
        normal_cam = normal @ rotation  # R^T n
        roi = (0, 0, width, height)
        needs_mask = False
        if plane.alpha is not None:
            corners = plane.corner_offsets
            cam = (origin - position + corners[:, :1] * axis_u + corners[:, 1:] * axis_v) @ rotation
            if np.all(cam[:, 2] > _MIN_DEPTH_M):
                pix = cam @ self._canvas_k.T
                px, py = pix[:, 0] / pix[:, 2], pix[:, 1] / pix[:, 2]
                x0 = max(int(np.floor(px.min())) - 1, 0)
                y0 = max(int(np.floor(py.min())) - 1, 0)
                x1 = min(int(np.ceil(px.max())) + 2, width)
                y1 = min(int(np.ceil(py.max())) + 2, height)
                if x1 <= x0 or y1 <= y0:
                    return image
                roi = (x0, y0, x1, y1)
            else:
                needs_mask = True
        else:
            denom = normal_cam @ self._corner_rays
            needs_mask = not bool(np.all(plane_offset * denom > 0))
        intensity, alpha = _warp_levels(plane, h_inv, roi)
        x0, y0, x1, y1 = roi
        if needs_mask:
            ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float64)
            valid = _ray_depth_sign_ok(normal_cam, plane_offset, self.k_inv, xs, ys).astype(np.float32)
            # where/not multiply: at a ray that grazes the plane warpPerspective can give NaN
            intensity = np.where(valid > 0, intensity, np.float32(0.0))
            alpha = valid if alpha is None else alpha * valid
            if image is None:
                return intensity + np.float32(_VOID_INTENSITY) * (1.0 - alpha)
        if image is None:
            return intensity
        region = image[y0:y1, x0:x1]
        region *= 1.0 - alpha
        region += intensity
        return image


def distortion_maps(calibration: Calibration, width: int, height: int, margin: int = 2
                    ) -> tuple[np.ndarray, tuple[int, int], tuple[np.ndarray, np.ndarray] | None]:
    """The ideal pinhole canvas of a distorted ``calibration`` and the maps from raw pixels into it.

    Returns ``(canvas_k, (canvas_width, canvas_height), maps)``: the canvas's (3, 3) float64 K (the
    calibration's focal lengths, its principal point shifted so that every raw pixel's undistorted
    position lies at least ``margin`` px inside), and ``maps`` the ``cv2.remap`` pair (float32
    (height, width) each: x and y; faster than the fixed-point ones here) taking raw pixel (x, y)
    to its canvas position. Without distortion (all
    coefficients zero): the calibration's K, (width, height) and None. A distortion that cannot be
    inverted over the sensor (the iterative undistortion does not reproject within 0.01 px) is a
    ValueError."""
    k = calibration.camera_matrix()
    coeffs = distortion_coefficients(calibration)
    if not np.any(coeffs):
        return k, (width, height), None
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    raw = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    normal = cv2.undistortPoints(raw, k, coeffs, R=None, P=None, criteria=criteria).reshape(-1, 2)
    back, _ = cv2.projectPoints(np.concatenate([normal, np.ones((normal.shape[0], 1))], axis=1), np.zeros(3),
                                np.zeros(3), k, coeffs)
    error = float(np.abs(back.reshape(-1, 2) - raw.reshape(-1, 2)).max())
    if not error < 0.01:
        raise ValueError(f"the lens distortion {tuple(coeffs)} cannot be inverted over a {width} x {height} sensor "
                         f"(undistortion reprojects {error:.3g} px off)")
    ideal_x = calibration.fx * normal[:, 0] + calibration.cx
    ideal_y = calibration.fy * normal[:, 1] + calibration.cy
    x0 = math.floor(ideal_x.min()) - margin
    y0 = math.floor(ideal_y.min()) - margin
    canvas = (math.ceil(ideal_x.max()) + margin - x0 + 1, math.ceil(ideal_y.max()) + margin - y0 + 1)
    canvas_k = k.copy()
    canvas_k[0, 2] -= x0
    canvas_k[1, 2] -= y0
    map_x = (ideal_x - x0).reshape(height, width).astype(np.float32)
    map_y = (ideal_y - y0).reshape(height, width).astype(np.float32)
    return canvas_k, canvas, (map_x, map_y)


def _ray_depth_sign_ok(normal_cam: np.ndarray, plane_offset: float, k_inv: np.ndarray,
                       xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Whether rays through pixels (xs, ys) hit the plane in front of the camera (boolean array).
    ``normal_cam`` (3,) is the plane normal in the camera frame, ``plane_offset`` = n . (o - c)."""
    denom = normal_cam @ (k_inv @ np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)]))
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = plane_offset / denom
    return (np.isfinite(depth) & (depth > 0)).reshape(xs.shape)


def render_intensity(scene: Scene, rotation: np.ndarray, position: np.ndarray, t: float,
                     calibration: Calibration, width: int, height: int) -> np.ndarray:
    """Linear intensity float32 (height, width) of ``scene`` seen from camera pose (``rotation``
    (3, 3) camera-to-world, ``position`` (3,) m) at time ``t`` s, in raw pixel coordinates of
    ``calibration``'s lens (its distortion applied). For many renders build one
    :class:`SceneRenderer`."""
    return SceneRenderer(scene, calibration, width, height).render(rotation, position, t)


def render_log_intensity(scene: Scene, rotation: np.ndarray, position: np.ndarray, t: float,
                         calibration: Calibration, width: int, height: int, eps: float = 1e-3) -> np.ndarray:
    """``log(I + eps)`` float32 (height, width) of :func:`render_intensity`."""
    return SceneRenderer(scene, calibration, width, height).render_log(rotation, position, t, eps)
