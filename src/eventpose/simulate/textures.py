"""Procedural, seeded textures for the simulated scenes (nothing is downloaded).

Every texture is a float32 (rows, cols) array of linear intensity in (0, 1]; row 0 is the top of
the surface as a viewer in front of it sees it, column 0 its left. Shapes are drawn anti-aliased
(OpenCV ``LINE_AA`` with sub-pixel ``shift``) and lightly blurred, so edges are band-limited before
the renderer's mip-mapping takes over.
"""

from __future__ import annotations

import cv2
import numpy as np

#: sub-pixel bits for cv2 drawing calls
_SHIFT = 4
_ONE = 1 << _SHIFT

#: darkest and brightest intensity any texture holds
MIN_INTENSITY = 0.02
MAX_INTENSITY = 1.0


def _fixed(points: np.ndarray) -> np.ndarray:
    """Float pixel coordinates (*, 2) to cv2's fixed-point int32 with ``_SHIFT`` fractional bits."""
    return np.round(np.asarray(points) * _ONE).astype(np.int32)


def _polygon(kind: str, radius_px: float, rng: np.random.Generator) -> np.ndarray:
    """Vertices (V, 2) of a shape centred at the origin; ``radius_px`` is its outer radius."""
    angle0 = rng.uniform(0.0, 2.0 * np.pi)
    if kind == "circle":
        a = np.linspace(0.0, 2.0 * np.pi, 96, endpoint=False)
        return radius_px * np.stack([np.cos(a), np.sin(a)], axis=1)
    if kind == "ellipse":
        a = np.linspace(0.0, 2.0 * np.pi, 96, endpoint=False)
        ratio = rng.uniform(0.4, 0.7)
        pts = radius_px * np.stack([np.cos(a), ratio * np.sin(a)], axis=1)
    elif kind == "star":
        num = int(rng.integers(5, 8))
        a = angle0 + np.arange(2 * num) * np.pi / num
        r = np.where(np.arange(2 * num) % 2 == 0, radius_px, radius_px * rng.uniform(0.4, 0.55))
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    elif kind == "cross":
        h = radius_px * rng.uniform(0.25, 0.4)
        r = radius_px
        pts = np.array([[-h, -r], [h, -r], [h, -h], [r, -h], [r, h], [h, h], [h, r], [-h, r],
                        [-h, h], [-r, h], [-r, -h], [-h, -h]], dtype=np.float64)
    else:  # regular polygons: triangle, square, pentagon, hexagon
        sides = {"triangle": 3, "square": 4, "pentagon": 5, "hexagon": 6}[kind]
        a = angle0 + np.arange(sides) * 2.0 * np.pi / sides
        return radius_px * np.stack([np.cos(a), np.sin(a)], axis=1)
    c, s = np.cos(angle0), np.sin(angle0)
    return pts @ np.array([[c, s], [-s, c]])


SHAPE_KINDS = ("circle", "ellipse", "triangle", "square", "pentagon", "hexagon", "star", "cross")


def pink_noise(shape: tuple[int, int], rng: np.random.Generator, exponent: float = 1.0,
               min_period_px: float = 4.0) -> np.ndarray:
    """Zero-mean, unit-std float32 (rows, cols) noise with a 1/f^exponent amplitude spectrum,
    band-limited to periods of at least ``min_period_px`` texels (natural images are close to 1/f)."""
    rows, cols = shape
    fy = np.fft.fftfreq(rows)[:, None]
    fx = np.fft.rfftfreq(cols)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    amplitude = np.where(f > 0, 1.0 / np.maximum(f, 1e-6) ** exponent, 0.0)
    amplitude *= np.exp(-((f * min_period_px) ** 2))
    spectrum = amplitude * np.exp(2j * np.pi * rng.random(f.shape))
    field = np.fft.irfft2(spectrum, s=shape)
    field -= field.mean()
    field /= max(float(field.std()), 1e-12)
    return field.astype(np.float32)


def draw_dead_leaves(canvas: np.ndarray, rng: np.random.Generator, num_leaves: int,
                     radius_px: tuple[float, float], gray: tuple[int, int] = (10, 245),
                     region: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """A copy of uint8 ``canvas`` (rows, cols) with ``num_leaves`` anti-aliased discs, ellipses and
    rectangles painted over it ("dead leaves", a classic model of natural-image statistics).
    Radii follow a 1/r^3 law between ``radius_px[0]`` and ``radius_px[1]``; ``region`` =
    (col0, row0, col1, row1) limits where centres fall (default: the whole canvas)."""
    out = canvas.copy()
    rows, cols = out.shape
    c0, r0, c1, r1 = region if region is not None else (0, 0, cols, rows)
    rmin, rmax = radius_px
    # inverse CDF of p(r) ~ r^-3 on [rmin, rmax]
    u = rng.random(num_leaves)
    radius = 1.0 / np.sqrt((1 - u) / rmin**2 + u / rmax**2)
    cx = rng.uniform(c0, c1, num_leaves)
    cy = rng.uniform(r0, r1, num_leaves)
    value = rng.integers(gray[0], gray[1] + 1, num_leaves)
    kind = rng.integers(0, 3, num_leaves)
    angle = rng.uniform(0.0, 180.0, num_leaves)
    ratio = rng.uniform(0.3, 1.0, num_leaves)
    for i in range(num_leaves):
        colour = int(value[i])
        if kind[i] == 0:
            cv2.circle(out, tuple(_fixed([cx[i], cy[i]])), int(radius[i] * _ONE), colour, -1,
                       cv2.LINE_AA, _SHIFT)
        elif kind[i] == 1:
            cv2.ellipse(out, tuple(_fixed([cx[i], cy[i]])),
                        (int(radius[i] * _ONE), int(radius[i] * ratio[i] * _ONE)), float(angle[i]),
                        0.0, 360.0, colour, -1, cv2.LINE_AA, _SHIFT)
        else:
            box = cv2.boxPoints(((cx[i], cy[i]), (2 * radius[i], 2 * radius[i] * ratio[i]), angle[i]))
            cv2.fillPoly(out, [_fixed(box)], colour, cv2.LINE_AA, _SHIFT)
    return out


def _to_intensity(canvas_u8: np.ndarray, blur_px: float = 0.7) -> np.ndarray:
    """uint8 canvas to float32 intensity in [MIN_INTENSITY, MAX_INTENSITY], lightly blurred."""
    img = canvas_u8.astype(np.float32) / 255.0
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    return np.clip(img, MIN_INTENSITY, MAX_INTENSITY)


def shapes_texture(shape: tuple[int, int], texel_m: float, rng: np.random.Generator, *,
                   spacing_m: float = 0.5, radius_m: tuple[float, float] = (0.07, 0.17),
                   wall: float = 0.8) -> np.ndarray:
    """A light wall with dark, distinct flat shapes on a jittered grid ``spacing_m`` apart, so any
    view of about a metre of wall sees several of them. float32 (rows, cols) intensity."""
    rows, cols = shape
    canvas = np.full(shape, int(round(wall * 255)), dtype=np.uint8)
    step = spacing_m / texel_m
    ys = np.arange(step / 2, rows, step)
    xs = np.arange(step / 2, cols, step)
    for yc in ys:
        for xc in xs:
            kind = SHAPE_KINDS[int(rng.integers(len(SHAPE_KINDS)))]
            radius = rng.uniform(*radius_m) / texel_m
            jitter = rng.uniform(-0.5, 0.5, 2) * max(step - 2 * radius, 0.0)
            centre = np.array([xc, yc]) + jitter
            verts = _polygon(kind, radius, rng) + centre
            colour = int(rng.integers(5, 70))
            cv2.fillPoly(canvas, [_fixed(verts)], colour, cv2.LINE_AA, _SHIFT)
            if rng.random() < 0.3:  # a light hole or inner mark makes shapes more distinct
                inner = _polygon(SHAPE_KINDS[int(rng.integers(len(SHAPE_KINDS)))], 0.4 * radius, rng)
                cv2.fillPoly(canvas, [_fixed(inner + centre)], int(round(wall * 255)), cv2.LINE_AA, _SHIFT)
    img = _to_intensity(canvas)
    # faint, smooth shading of the wall (a real wall is never perfectly uniform)
    shading = 1.0 + 0.03 * pink_noise(shape, rng, exponent=2.0, min_period_px=0.3 / texel_m)
    return np.clip(img * shading, MIN_INTENSITY, MAX_INTENSITY).astype(np.float32)


def poster_texture(shape: tuple[int, int], texel_m: float, rng: np.random.Generator, *,
                   num_leaves: int | None = None, contrast: float = 1.0,
                   radius_m: tuple[float, float] = (0.005, 0.15)) -> np.ndarray:
    """Cluttered, natural-image-like texture: dead leaves of radius ``radius_m`` (default 5 mm to
    15 cm) under 1/f shading, with fine detail down to a few millimetres. float32 (rows, cols)
    intensity. ``contrast`` < 1 pulls it towards mid-grey."""
    rows, cols = shape
    area_m2 = rows * cols * texel_m**2
    if num_leaves is None:
        num_leaves = int(4000 * area_m2 * (0.005 / radius_m[0]) ** 2)
    canvas = np.full(shape, 128, dtype=np.uint8)
    canvas = draw_dead_leaves(canvas, rng, num_leaves, (radius_m[0] / texel_m, radius_m[1] / texel_m))
    img = _to_intensity(canvas)
    shading = np.exp(0.25 * pink_noise(shape, rng, exponent=1.0, min_period_px=2.0))
    img = img * shading
    img = 0.5 + contrast * (img - 0.5)
    return np.clip(img, MIN_INTENSITY, MAX_INTENSITY).astype(np.float32)


def face_texture(shape: tuple[int, int], texel_m: float, rng: np.random.Generator) -> np.ndarray:
    """Texture for a box face: a random one of checkerboard, stripes or dead leaves, with a random
    mean brightness. float32 (rows, cols) intensity."""
    rows, cols = shape
    style = int(rng.integers(3))
    base = rng.uniform(0.25, 0.85)
    if style == 0:
        period = rng.uniform(0.03, 0.08) / texel_m
        yy, xx = np.mgrid[0:rows, 0:cols]
        check = ((xx // period + yy // period) % 2).astype(np.uint8)
        canvas = np.where(check > 0, int(base * 255), int(base * 255 * rng.uniform(0.15, 0.4))).astype(np.uint8)
    elif style == 1:
        period = rng.uniform(0.02, 0.06) / texel_m
        angle = rng.uniform(0.0, np.pi)
        yy, xx = np.mgrid[0:rows, 0:cols]
        phase = (xx * np.cos(angle) + yy * np.sin(angle)) / period
        canvas = np.where(np.floor(phase) % 2 > 0, int(base * 255), int(base * 255 * 0.3)).astype(np.uint8)
    else:
        canvas = np.full(shape, int(base * 255), dtype=np.uint8)
        canvas = draw_dead_leaves(canvas, rng, int(3000 * rows * cols * texel_m**2) + 20,
                                  (0.006 / texel_m, 0.08 / texel_m))
    return _to_intensity(canvas, blur_px=0.8)


def illumination_field(shape: tuple[int, int], rng: np.random.Generator, *, ratio: float = 100.0,
                       spot_gain: float = 3.0) -> np.ndarray:
    """A strong illumination gradient: irradiance falls by ``ratio`` across the surface along a
    random direction, plus a bright, soft lamp spot. float32 (rows, cols), max 1."""
    rows, cols = shape
    yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float32)
    angle = rng.uniform(0.0, 2.0 * np.pi)
    ramp = (xx - cols / 2) * np.cos(angle) + (yy - rows / 2) * np.sin(angle)
    ramp = (ramp - ramp.min()) / max(float(ramp.max() - ramp.min()), 1.0)
    field = np.exp(-np.log(ratio) * ramp)
    sx, sy = rng.uniform(0.3, 0.7) * cols, rng.uniform(0.3, 0.7) * rows
    sigma = 0.12 * min(rows, cols)
    field = field + spot_gain * np.exp(-((xx - sx) ** 2 + (yy - sy) ** 2) / (2 * sigma**2))
    return (field / field.max()).astype(np.float32)
