"""Planar, procedurally textured scenes in the world frame of the simulator.

World frame: z points up, the wall is the plane y = 0 and faces -y; the camera's home pose
(:data:`eventpose.simulate.trajectory.HOME_POSITION`) stands 1.05 m in front of it at a height of
1.3 m, looking along +y. Everything a scene holds is a :class:`TexturedPlane` (a rectangle with a
mip-mapped texture); boxes are groups of planes, and a group may move on its own
(:class:`LissajousMotion`), which is how the ``dynamic`` scene gets its independently moving object.

Scenes, echoing the Event Camera Dataset's:

- ``shapes``: dark, distinct flat shapes on a light wall, about 0.5 m apart;
- ``poster``: a cluttered, natural-image-like texture with fine detail;
- ``boxes``: textured boxes standing out of a textured wall at different depths (parallax, occlusion);
- ``dynamic``: a static wall plus a textured panel moving on its own in front of it;
- ``hdr``: a (softer) poster under a strong illumination gradient (about 100:1) and a lamp spot.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from eventpose.errors import InputError
from eventpose.simulate import textures
from eventpose.simulate.trajectory import HOME_POSITION

SCENES = ("shapes", "poster", "boxes", "dynamic", "hdr")

#: wall size (width, height) in metres, centred in front of the home pose; views beyond it see
#: the wall's edge texels repeated
WALL_SIZE_M = (6.0, 4.5)
#: wall texture width in texels (the height follows from WALL_SIZE_M)
WALL_TEXTURE_COLS = 2048
#: texel size of box faces and moving panels, metres
FACE_TEXEL_M = 0.0015
#: mip levels at most per texture
MAX_MIP_LEVELS = 8


@dataclass(frozen=True, eq=False)
class TexturedPlane:
    """A textured rectangle in 3-D.

    ``origin`` (3,) m is the centre of texel (row 0, col 0); ``axis_u`` / ``axis_v`` (3,) are unit
    vectors along increasing column / row, as seen by a viewer in front of the plane, so
    ``normal = axis_u x axis_v`` points away from its visible side. ``texel_m`` is the level-0 texel
    size. ``intensity`` holds the mip levels (each float32 (rows_l, cols_l), linear intensity,
    premultiplied by alpha; level l has texel size ``texel_m * 2**l``); ``alpha`` the matching
    coverage, or None for an opaque plane whose edge texels extend without bound (the wall).
    """

    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    texel_m: float
    intensity: tuple[np.ndarray, ...]
    alpha: tuple[np.ndarray, ...] | None
    name: str = ""

    #: (3,) unit normal pointing away from the visible side (derived)
    normal: np.ndarray = field(init=False, repr=False)
    #: (4, 2) metres along (u, v) from the origin to the outer corners (derived)
    corner_offsets: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "normal", np.cross(self.axis_u, self.axis_v))
        object.__setattr__(self, "corner_offsets", self.texel_corners() * self.texel_m)

    @property
    def num_levels(self) -> int:
        return len(self.intensity)

    def texel_corners(self) -> np.ndarray:
        """(4, 2) level-0 texel coordinates (col, row) of the rectangle's outer corners."""
        rows, cols = self.intensity[0].shape
        return np.array([[-0.5, -0.5], [cols - 0.5, -0.5], [cols - 0.5, rows - 0.5], [-0.5, rows - 0.5]])

    def world_points(self, texel_xy: np.ndarray) -> np.ndarray:
        """World points (N, 3) m of level-0 texel coordinates (N, 2) (col, row)."""
        texel_xy = np.asarray(texel_xy, dtype=np.float64)
        return (self.origin + self.texel_m * (texel_xy[:, :1] * self.axis_u + texel_xy[:, 1:] * self.axis_v))

    def centre(self) -> np.ndarray:
        """(3,) world position of the rectangle's centre."""
        return self.world_points(self.texel_corners()).mean(axis=0)


@dataclass(frozen=True)
class LissajousMotion:
    """Rigid motion of a group of planes: the group's local origin moves to
    ``centre + amplitude_m * sin(2 pi frequency_hz t + phase)`` (each (3,)), and the group spins
    about ``spin_axis`` by ``spin_amplitude_rad * sin(2 pi spin_frequency_hz t + spin_phase)``."""

    centre: tuple[float, float, float]
    amplitude_m: tuple[float, float, float]
    frequency_hz: tuple[float, float, float]
    phase: tuple[float, float, float]
    spin_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    spin_amplitude_rad: float = 0.0
    spin_frequency_hz: float = 0.0
    spin_phase: float = 0.0

    def placement(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), T (3,)) at time ``t`` s: local point X maps to world ``R X + T``."""
        offset = np.asarray(self.amplitude_m) * np.sin(
            2 * np.pi * np.asarray(self.frequency_hz) * t + np.asarray(self.phase))
        angle = self.spin_amplitude_rad * np.sin(2 * np.pi * self.spin_frequency_hz * t + self.spin_phase)
        axis = np.asarray(self.spin_axis, dtype=np.float64)
        rotation, _ = cv2.Rodrigues(axis / np.linalg.norm(axis) * angle)
        return rotation, np.asarray(self.centre, dtype=np.float64) + offset


@dataclass(frozen=True, eq=False)
class PlaneGroup:
    """Planes drawn together (a box's faces, a moving panel), in the group's local frame.

    Groups are drawn far to near by the distance from the camera to ``centre`` (3,) (local frame);
    within a group only the faces seen from the front are drawn, so a convex group needs no
    z-buffer. ``motion`` None means the local frame is the world frame.
    """

    planes: tuple[TexturedPlane, ...]
    centre: np.ndarray
    motion: LissajousMotion | None = None
    name: str = ""

    def placement(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), T (3,)) of the group at ``t`` s (identity for a static group)."""
        if self.motion is None:
            return np.eye(3), np.zeros(3)
        return self.motion.placement(t)


@dataclass(frozen=True, eq=False)
class Scene:
    """A wall (opaque, unbounded ``background``) and groups of planes in front of it."""

    name: str
    background: TexturedPlane
    groups: tuple[PlaneGroup, ...] = ()


# --------------------------------------------------------------------------------- construction
def build_mip_levels(texture: np.ndarray, alpha: np.ndarray | None = None,
                     max_levels: int = MAX_MIP_LEVELS) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...] | None]:
    """Mip pyramids (cv2.pyrDown: Gaussian 5-tap, then every second texel, so texel i of level l+1
    sits on texel 2i of level l) of a float32 ``texture`` (rows, cols) and its ``alpha``.
    The intensity levels are premultiplied by alpha. Stops before a side drops under 8 texels."""
    tex = np.ascontiguousarray(texture, dtype=np.float32)
    if alpha is not None:
        alpha = np.ascontiguousarray(alpha, dtype=np.float32)
        tex = tex * alpha
    intensity = [tex]
    alphas = None if alpha is None else [alpha]
    # a bounded texture is padded with transparent texels, so its border mode hardly matters
    border = cv2.BORDER_REPLICATE if alpha is None else cv2.BORDER_REFLECT_101
    while len(intensity) < max_levels and min(intensity[-1].shape) >= 16:
        intensity.append(cv2.pyrDown(intensity[-1], borderType=border))
        if alphas is not None:
            alphas.append(cv2.pyrDown(alphas[-1], borderType=border))
    return tuple(intensity), None if alphas is None else tuple(alphas)


def make_plane(texture: np.ndarray, centre, axis_u, axis_v, texel_m: float, *, bounded: bool = True,
               name: str = "") -> TexturedPlane:
    """A :class:`TexturedPlane` showing float32 ``texture`` (rows, cols) centred at ``centre`` (3,) m.

    A bounded plane is padded with transparent texels (enough for every mip level), so its edge
    stays anti-aliased at any distance; an unbounded one repeats its edge texels.
    """
    axis_u = np.asarray(axis_u, dtype=np.float64)
    axis_v = np.asarray(axis_v, dtype=np.float64)
    axis_u = axis_u / np.linalg.norm(axis_u)
    axis_v = axis_v / np.linalg.norm(axis_v)
    rows, cols = texture.shape
    pad = 0
    alpha = None
    if bounded:
        pad = 2 ** min(MAX_MIP_LEVELS, 6)
        alpha = np.pad(np.ones((rows, cols), np.float32), pad)
        texture = np.pad(texture.astype(np.float32), pad)
    # texel (pad, pad) is the first real texel; (rows-1)/2 etc. the centre
    origin = (np.asarray(centre, dtype=np.float64)
              - texel_m * ((cols - 1) / 2 + pad) * axis_u - texel_m * ((rows - 1) / 2 + pad) * axis_v)
    intensity, alphas = build_mip_levels(texture, alpha)
    return TexturedPlane(origin, axis_u, axis_v, float(texel_m), intensity, alphas, name)


def _wall_frame() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre (3,), u and v axes of the wall as seen from the home pose."""
    centre = np.array([HOME_POSITION[0], 0.0, HOME_POSITION[2]])
    return centre, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])


def _wall_shape() -> tuple[tuple[int, int], float]:
    texel = WALL_SIZE_M[0] / WALL_TEXTURE_COLS
    return (int(round(WALL_SIZE_M[1] / texel)), WALL_TEXTURE_COLS), texel


def make_wall(texture: np.ndarray, texel_m: float) -> TexturedPlane:
    """The wall y = 0, unbounded, centred in front of the home pose."""
    centre, u, v = _wall_frame()
    return make_plane(texture, centre, u, v, texel_m, bounded=False, name="wall")


def make_box(centre, size_m, rng: np.random.Generator, name: str = "box") -> PlaneGroup:
    """A box standing out of the wall: ``centre`` (3,) m, ``size_m`` = (width x, depth y, height z).
    Five faces (the back one touches the wall), each with its own random texture."""
    centre = np.asarray(centre, dtype=np.float64)
    w, d, h = size_m
    faces = (  # (outward normal, u axis, size along u, size along v)
        ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), w, h),
        ((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), d, h),
        ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), d, h),
        ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), w, d),
        ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0), w, d),
    )
    planes = []
    for i, (n_out, u, su, sv) in enumerate(faces):
        n_out = np.asarray(n_out)
        u = np.asarray(u)
        v = np.cross(u, n_out)  # so that u x v = -n_out points into the box
        rows, cols = max(int(round(sv / FACE_TEXEL_M)), 4), max(int(round(su / FACE_TEXEL_M)), 4)
        tex = textures.face_texture((rows, cols), FACE_TEXEL_M, rng)
        face_centre = centre + n_out * np.array([w, d, h]) / 2
        planes.append(make_plane(tex, face_centre, u, v, FACE_TEXEL_M, name=f"{name}/face{i}"))
    return PlaneGroup(tuple(planes), centre, None, name)


def build_scene(name: str, rng: np.random.Generator) -> Scene:
    """The scene ``name`` (one of :data:`SCENES`), its textures drawn from ``rng``.

    Raises :class:`~eventpose.errors.InputError` for an unknown name.
    """
    if name not in SCENES:
        raise InputError(f"unknown scene; choose one of {', '.join(SCENES)}", value=name)
    shape, texel = _wall_shape()
    if name == "shapes":
        return Scene(name, make_wall(textures.shapes_texture(shape, texel, rng), texel))
    if name == "poster":
        return Scene(name, make_wall(textures.poster_texture(shape, texel, rng), texel))
    if name == "hdr":
        # a softer, coarser poster than ``poster``: under hand-held 6-DoF motion the full-detail one
        # gives ~15 M events/s at the peak, three times the real sequences' rates
        poster = textures.poster_texture(shape, texel, rng, contrast=0.5, radius_m=(0.012, 0.15))
        wall = poster * textures.illumination_field(shape, rng)
        return Scene(name, make_wall(np.clip(wall, 1e-4, 1.0).astype(np.float32), texel))
    if name == "boxes":
        wall = make_wall(textures.poster_texture(shape, texel, rng, contrast=0.5), texel)
        return Scene(name, wall, _random_boxes(rng))
    # dynamic: a cluttered desk-like wall and a panel moving on its own in front of it
    wall_tex = textures.shapes_texture(shape, texel, rng, spacing_m=0.7, radius_m=(0.08, 0.2))
    wall_tex = np.clip(wall_tex * (0.85 + 0.15 * textures.poster_texture(shape, texel, rng)), 0.02, 1.0)
    panel_size = (0.45, 0.32)
    panel_tex = textures.poster_texture((int(panel_size[1] / FACE_TEXEL_M), int(panel_size[0] / FACE_TEXEL_M)),
                                        FACE_TEXEL_M, rng, num_leaves=400)
    panel = make_plane(panel_tex, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), FACE_TEXEL_M, name="panel")
    motion = LissajousMotion(
        centre=(HOME_POSITION[0], -0.3, HOME_POSITION[2]),
        amplitude_m=(0.6, 0.05, 0.35),
        frequency_hz=tuple(rng.uniform([0.25, 0.1, 0.3], [0.4, 0.2, 0.5])),
        phase=tuple(rng.uniform(0.0, 2 * np.pi, 3)),
        spin_axis=(0.0, 1.0, 0.0),
        spin_amplitude_rad=0.6,
        spin_frequency_hz=float(rng.uniform(0.2, 0.4)),
        spin_phase=float(rng.uniform(0.0, 2 * np.pi)),
    )
    group = PlaneGroup((panel,), np.zeros(3), motion, "panel")
    return Scene(name, make_wall(wall_tex.astype(np.float32), texel), (group,))


def _random_boxes(rng: np.random.Generator, num_boxes: int = 9) -> tuple[PlaneGroup, ...]:
    """Boxes 0.25-0.5 m wide and high, 0.1-0.4 m deep, on a jittered 4 x 3 grid of 0.75 m cells
    around the home view."""
    cells = [(i, j) for i in range(4) for j in range(3)]
    chosen = rng.choice(len(cells), size=num_boxes, replace=False)
    groups = []
    for n, index in enumerate(sorted(chosen)):
        i, j = cells[index]
        w, h = rng.uniform(0.25, 0.5, 2)
        d = rng.uniform(0.1, 0.4)
        x = HOME_POSITION[0] + (i - 1.5) * 0.75 + rng.uniform(-1, 1) * (0.75 - w) / 2
        z = HOME_POSITION[2] + (j - 1.0) * 0.75 + rng.uniform(-1, 1) * (0.75 - h) / 2
        groups.append(make_box((x, -d / 2, z), (w, d, h), rng, name=f"box{n}"))
    return tuple(groups)
