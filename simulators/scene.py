"""Scene content for the renderer: surfaces with albedo, built-in objects, platform, background.

Frames: an object is built in the *object frame* (the turntable frame at table angle 0: origin at the
platform centre on the axis, z up, mm), centred on the axis with its bottom on the platform (z = 0).
The platform disk and the background are fixed in the turntable frame. Targets (calibration
patterns, :mod:`lasersurf.simulators.targets`) are placed either in the camera frame or on the turntable.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import open3d as o3d

from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.webcam import WebcamEffects
from lasersurf.triangulation.rig import rotation_about_z


class SceneError(SimulatorError, ValueError):
    """A scene cannot be built as asked (unknown shape, unreadable mesh, bad size)."""


class Albedo(Protocol):
    """Surface reflectance per BGR channel at points given in the surface's own frame."""

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) float local points, mm -> (N, 3) float reflectance in [0, 1], BGR."""
        ...


@dataclass(frozen=True)
class UniformAlbedo:
    """The same reflectance everywhere."""

    color: tuple[float, float, float] = (0.8, 0.8, 0.8)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.color, dtype=np.float32), (len(points), 3))


@dataclass(frozen=True)
class CheckerAlbedo:
    """A smooth 3-D checker pattern (gives background frames texture for point colours).

    ``color * (1 - amplitude * (0.5 + 0.5 sin(2 pi x / p) sin(2 pi y / p) sin(2 pi z / p)))``.
    """

    color: tuple[float, float, float] = (0.75, 0.8, 0.85)
    amplitude: float = 0.3
    period: float = 12.0

    def __call__(self, points: np.ndarray) -> np.ndarray:
        k = 2.0 * math.pi / self.period
        p = np.asarray(points, dtype=np.float32) * np.float32(k)
        wave = np.sin(p[:, 0]) * np.sin(p[:, 1]) * np.sin(p[:, 2])
        shade = 1.0 - self.amplitude * (0.5 + 0.5 * wave)
        return shade[:, None] * np.asarray(self.color, dtype=np.float32)


@dataclass(frozen=True)
class PatchAlbedo:
    """Piecewise-constant colour patches: a printed or painted object (the ``texture`` effect).

    Space is cut into cubes of ``cell`` mm (object frame); each cube takes one colour of
    ``palette``, picked by a hash of its integer coordinates and ``seed``, so patch borders are
    sharp and cross the laser line at every angle.
    """

    cell: float = 14.0
    palette: tuple[tuple[float, float, float], ...] = (
        (0.82, 0.82, 0.82),  # white
        (0.06, 0.06, 0.07),  # black
        (0.12, 0.14, 0.72),  # red
        (0.14, 0.55, 0.12),  # green
        (0.66, 0.34, 0.10),  # blue
        (0.10, 0.72, 0.82),  # yellow
        (0.34, 0.35, 0.36),  # grey
        (0.60, 0.74, 0.80),  # cream
    )
    seed: int = 7

    def __call__(self, points: np.ndarray) -> np.ndarray:
        cells = np.floor(np.asarray(points, dtype=np.float64) / self.cell).astype(np.int64)
        h = (cells[:, 0] * 73856093) ^ (cells[:, 1] * 19349663) ^ (cells[:, 2] * 83492791) ^ (self.seed * 2654435761)
        h = (h ^ (h >> 13)) * 1274126177
        index = np.mod(h ^ (h >> 16), len(self.palette))
        return np.asarray(self.palette, dtype=np.float32)[index]


@dataclass(frozen=True, eq=False)
class ImageAlbedo:
    """A texture image on the local plane z = 0: local (x, y) mm -> texel (column, row).

    Parameters
    ----------
    image : (H, W, 3) float32
        Reflectance in [0, 1], BGR; texel (0, 0) covers local [x0, x0 + 1/density) x [y0, y0 + 1/density).
    density : float
        Texels per mm.
    samples : int
        Supersampling per pixel side wanted by the renderer for this surface (anti-aliasing).
    origin : (float, float)
        Local (x0, y0) of the image's top-left corner, mm.
    """

    image: np.ndarray
    density: float
    samples: int = 4
    origin: tuple[float, float] = (0.0, 0.0)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=np.float32)
        x = (pts[:, 0] - self.origin[0]) * self.density - 0.5
        y = (pts[:, 1] - self.origin[1]) * self.density - 0.5
        return sample_bilinear(self.image, x, y)


def sample_bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of an image at pixel positions (``cv2.remap``, border replicated).

    Parameters
    ----------
    image : (H, W, C) float32
    x, y : (N,) float
        Column and row positions.

    Returns
    -------
    (N, C) float32
    """
    n = len(x)
    if n == 0:
        return np.zeros((0, image.shape[2]), np.float32)
    width = 1024
    rows = -(-n // width)
    mx = np.zeros(rows * width, np.float32)
    my = np.zeros(rows * width, np.float32)
    mx[:n], my[:n] = x, y
    out = cv2.remap(image, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, image.shape[2])[:n]


@dataclass(frozen=True, eq=False)
class Surface:
    """A triangle mesh in its own frame with a reflectance.

    Parameters
    ----------
    name : str
        Label used in ground truth (``"object"``, ``"platform"``, ``"background"``, a target name).
    vertices : (V, 3) float
        Local frame, mm.
    triangles : (T, 3) int
        Counter-clockwise seen from outside.
    albedo : Albedo
    smooth : bool
        Interpolate vertex normals (curved surfaces) instead of flat face normals.
    gloss : float
        Specular reflectance (Phong), 0 for a matte surface.
    shininess : float
        Phong exponent of the highlight.
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    albedo: Albedo = field(default_factory=UniformAlbedo)
    smooth: bool = True
    gloss: float = 0.0
    shininess: float = 20.0

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        t = np.ascontiguousarray(self.triangles, dtype=np.int32)
        if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
            raise SceneError(f"{self.name}: expected (V, 3) vertices and (T>0, 3) triangles, got {v.shape}, {t.shape}")
        if t.min() < 0 or t.max() >= len(v):
            raise SceneError(f"{self.name}: triangle indices outside 0..{len(v) - 1}")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", t)

    @property
    def vertex_normals(self) -> np.ndarray:
        """(V, 3) float unit vertex normals (area-weighted face normals)."""
        v, t = self.vertices, self.triangles
        fn = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        vn = np.zeros_like(v)
        for k in range(3):
            np.add.at(vn, t[:, k], fn)
        norm = np.linalg.norm(vn, axis=1, keepdims=True)
        return vn / np.where(norm > 0, norm, 1.0)

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
        """(V, 3) float vertices mapped by ``x -> rotation @ x + translation``."""
        return self.vertices @ np.asarray(rotation).T + np.asarray(translation)

    def to_legacy_mesh(self, rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> o3d.geometry.TriangleMesh:
        """An open3d legacy mesh of the surface, optionally moved by a rigid transform."""
        v = self.vertices if rotation is None else self.transformed(rotation, np.zeros(3) if translation is None else translation)
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(self.triangles))
        mesh.compute_vertex_normals()
        return mesh


def _from_legacy(mesh: o3d.geometry.TriangleMesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int32)


def _placed(vertices: np.ndarray, size: float | None) -> np.ndarray:
    """Centre on the axis, bottom on z = 0, largest extent scaled to ``size`` mm (if given)."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    v = vertices - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    if size is not None:
        if not size > 0:
            raise SceneError(f"size: expected a positive length in mm, got {size}")
        v = v * (size / float((hi - lo).max()))
    return v


def sphere(diameter: float = 60.0, *, resolution: int = 96, albedo: Albedo | None = None) -> Surface:
    """A sphere resting on the platform (centre at z = diameter / 2)."""
    v, t = _from_legacy(o3d.geometry.TriangleMesh.create_sphere(radius=diameter / 2, resolution=resolution))
    return Surface("object", v + [0.0, 0.0, diameter / 2], t, albedo or UniformAlbedo())


def _revolve(z: np.ndarray, radius: np.ndarray, segments: int, bumps: tuple[int, float] = (0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A closed surface of revolution: profile (z_i, r_i), capped at both ends.

    ``bumps = (k, a)`` modulates the radius by ``1 + a sin(k phi) sin(pi (z - z0) / (z1 - z0))``.
    """
    phi = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    k, a = bumps
    zz = (z - z[0]) / (z[-1] - z[0])
    r = radius[:, None] * (1.0 + a * np.sin(k * phi)[None, :] * np.sin(math.pi * zz)[:, None])
    ring = np.stack([r * np.cos(phi)[None, :], r * np.sin(phi)[None, :], np.broadcast_to(z[:, None], r.shape)], axis=-1)
    n = len(z)
    verts = np.concatenate([ring.reshape(-1, 3), [[0.0, 0.0, z[0]], [0.0, 0.0, z[-1]]]])
    i = np.arange(n - 1)[:, None] * segments
    j = np.arange(segments)[None, :]
    jn = (j + 1) % segments
    a0, a1, b0, b1 = i + j, i + jn, i + segments + j, i + segments + jn
    side = np.concatenate([np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)])
    bottom_c, top_c = n * segments, n * segments + 1
    jj = np.arange(segments)
    bottom = np.stack([np.full(segments, bottom_c), (jj + 1) % segments, jj], -1)
    top = np.stack([np.full(segments, top_c), (n - 1) * segments + jj, (n - 1) * segments + (jj + 1) % segments], -1)
    return verts, np.concatenate([side, bottom, top]).astype(np.int32)


def cylinder(diameter: float = 50.0, height: float = 80.0, *, segments: int = 128, albedo: Albedo | None = None) -> Surface:
    """An upright cylinder standing on the platform (flat caps)."""
    v, t = _revolve(np.array([0.0, height]), np.array([diameter / 2, diameter / 2]), segments)
    return Surface("object", v, t, albedo or UniformAlbedo(), smooth=False)


def vase(height: float = 100.0, diameter: float = 60.0, *, bumps: int = 6, bump_depth: float = 0.08,
         segments: int = 160, rings: int = 120, albedo: Albedo | None = None) -> Surface:
    """A bumpy vase: a surface of revolution with ``bumps`` lobes around it (largest diameter ~ ``diameter``)."""
    z = np.linspace(0.0, height, rings)
    s = z / height
    profile = 0.62 + 0.3 * np.sin(math.pi * (0.15 + 0.95 * s)) ** 2 - 0.18 * s
    profile = profile / profile.max() * diameter / 2 / (1 + bump_depth)
    v, t = _revolve(z, profile, segments, (bumps, bump_depth))
    return Surface("object", v, t, albedo or CheckerAlbedo())


def torus(outer_diameter: float = 70.0, tube_diameter: float = 20.0, *, albedo: Albedo | None = None) -> Surface:
    """A torus lying flat on the platform."""
    r_tube = tube_diameter / 2
    mesh = o3d.geometry.TriangleMesh.create_torus(
        torus_radius=outer_diameter / 2 - r_tube, tube_radius=r_tube, radial_resolution=96, tubular_resolution=48
    )
    v, t = _from_legacy(mesh)
    return Surface("object", v + [0.0, 0.0, r_tube], t, albedo or UniformAlbedo())


def box(width: float = 50.0, depth: float = 40.0, height: float = 60.0, *, albedo: Albedo | None = None) -> Surface:
    """A box centred on the axis, bottom on the platform (flat shading)."""
    v, t = _from_legacy(o3d.geometry.TriangleMesh.create_box(width, depth, height))
    return Surface("object", v - [width / 2, depth / 2, 0.0], t, albedo or UniformAlbedo(), smooth=False)


def _ellipsoid(p: np.ndarray, centre: tuple[float, ...], radii: tuple[float, ...]) -> np.ndarray:
    """Approximate signed distance to an ellipsoid (scaled sphere distance, exact on its surface)."""
    q = (p - np.asarray(centre)) / np.asarray(radii)
    return (np.linalg.norm(q, axis=-1) - 1.0) * min(radii)


def _capsule(p: np.ndarray, a: tuple[float, ...], b: tuple[float, ...], radius: float) -> np.ndarray:
    """Signed distance to a capsule (a segment thickened by ``radius``)."""
    a_, b_ = np.asarray(a), np.asarray(b)
    ab = b_ - a_
    t = np.clip(((p - a_) @ ab) / float(ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a_ + t[..., None] * ab), axis=-1) - radius


def _smooth_union(d1: np.ndarray, d2: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two distances (blends within ``k`` mm: no creases)."""
    h = np.clip(0.5 + 0.5 * (d2 - d1) / k, 0.0, 1.0)
    return d2 + (d1 - d2) * h - k * h * (1.0 - h)


def animal(*, voxel: float = 0.6, albedo: Albedo | None = None) -> Surface:
    """A four-legged animal figure (body, head, two tall ears, legs, a raised tail), ~80 mm long.

    Not star-shaped from the turntable axis: the ears stand apart from each other and the head,
    the legs hide each other and leave gaps under the body, the tail curls over free space. Built
    as the zero level set of a smooth union of ellipsoids and capsules, sampled every ``voxel`` mm
    and contoured by open3d (Flying Edges): one closed, crease-free surface (built once per
    process).
    """
    v, t = _animal_mesh(float(voxel))
    return Surface("object", v.copy(), t.copy(), albedo or UniformAlbedo())


@functools.lru_cache(maxsize=2)
def _animal_mesh(voxel: float) -> tuple[np.ndarray, np.ndarray]:
    parts_e = [((0.0, 0.0, 24.0), (28.0, 15.0, 13.0)), ((27.0, 0.0, 40.0), (11.0, 10.0, 10.5)),
               ((36.0, 0.0, 37.0), (5.0, 5.0, 4.5))]  # body, head, snout
    ears = [((24.0, y, 58.0), (3.0, 4.5, 10.0)) for y in (-5.5, 5.5)]
    legs = [((x, y, 2.5), (x, y, 20.0)) for x in (-17.0, 15.0) for y in (-8.0, 8.0)]
    tail = [((-26.0, 0.0, 30.0), (-36.0, 0.0, 38.0)), ((-36.0, 0.0, 38.0), (-38.0, 0.0, 52.0))]
    lo, hi = np.array([-44.0, -20.0, -2.0]), np.array([44.0, 20.0, 72.0])
    axes = [np.arange(lo[k], hi[k] + voxel, voxel) for k in range(3)]
    zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")  # the volume is indexed [z, y, x]
    p = np.stack([xx, yy, zz], axis=-1).astype(np.float32)
    d = _ellipsoid(p, *parts_e[0])
    for centre, radii in parts_e[1:] + ears:
        d = _smooth_union(d, _ellipsoid(p, centre, radii), 3.0)
    for a, b in legs:
        d = _smooth_union(d, _capsule(p, a, b, 4.0), 3.0)
    for a, b in tail:
        d = _smooth_union(d, _capsule(p, a, b, 2.6), 2.0)
    volume = o3d.core.Tensor(np.ascontiguousarray(-d, dtype=np.float32))  # type: ignore[call-overload]  # stubs miss numpy
    mesh = o3d.t.geometry.TriangleMesh.create_isosurfaces(volume)
    v = mesh.vertex.positions.numpy().astype(np.float64) * voxel + lo
    t = mesh.triangle.indices.numpy().astype(np.int32)
    legacy = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t))
    legacy.remove_duplicated_vertices()
    legacy.remove_degenerate_triangles()
    legacy.orient_triangles()
    v, t = _from_legacy(legacy)
    # outward winding: the enclosed volume is positive
    if np.einsum("nk,nk->n", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum() < 0:
        t = t[:, ::-1].copy()
    return v, t


SHAPES: dict[str, Callable[..., Surface]] = {
    "sphere": sphere, "cylinder": cylinder, "torus": torus, "box": box, "vase": vase, "animal": animal,
}


def make_object(shape: str | Path, size: float = 80.0, *, albedo: Albedo | None = None, gloss: float = 0.0,
                shininess: float = 20.0) -> Surface:
    """A built-in shape or a mesh file open3d reads, placed on the platform and scaled.

    Parameters
    ----------
    shape : str or Path
        One of ``sphere``, ``cylinder``, ``torus``, ``box``, ``vase``, ``animal``, or a mesh file
        path.
    size : float
        Largest extent of the placed object, mm.
    albedo : Albedo, optional
        Instead of the shape's own.
    gloss, shininess : float
        Specular reflectance and Phong exponent (see :class:`Surface`).
    """
    if isinstance(shape, str) and shape in SHAPES:
        base = SHAPES[shape](albedo=albedo) if albedo is not None else SHAPES[shape]()
        return Surface("object", _placed(base.vertices, size), base.triangles, base.albedo, base.smooth, gloss, shininess)
    path = Path(shape)
    if not path.is_file():
        raise SceneError(f"shape: expected one of {sorted(SHAPES)} or a mesh file, got {str(shape)!r}")
    mesh = o3d.io.read_triangle_mesh(str(path))  # type: ignore[arg-type]  # open3d's stubs miss str paths
    if len(mesh.triangles) == 0:
        raise SceneError(f"{path}: open3d read no triangles from this file")
    v, t = _from_legacy(mesh)
    return Surface("object", _placed(v, size), t, albedo or UniformAlbedo(), gloss=gloss, shininess=shininess)


def webcam_object(shape: str | Path, size: float, effects: WebcamEffects) -> Surface:
    """:func:`make_object` with the effects' surface properties: colour patches (``texture``,
    :class:`PatchAlbedo`) and gloss (``specular``)."""
    albedo = PatchAlbedo() if effects.texture else None
    return make_object(shape, size, albedo=albedo, gloss=effects.gloss, shininess=effects.shininess)


def platform_disk(diameter: float = 200.0, thickness: float = 6.0, *, color: tuple[float, float, float] = (0.55, 0.55, 0.58)) -> Surface:
    """The turntable platform: a disk with its top at z = 0 (uniform, so it looks the same at any angle)."""
    v, t = _revolve(np.array([-thickness, 0.0]), np.array([diameter / 2, diameter / 2]), 180)
    return Surface("platform", v, t, UniformAlbedo(color), smooth=False)


def background_wall(distance: float = 220.0, *, color: tuple[float, float, float] = (0.3, 0.3, 0.3)) -> Surface:
    """A large dark wall behind the platform, ``distance`` mm beyond the axis (turntable frame y)."""
    x0, x1, z0, z1 = -1500.0, 1500.0, -1500.0, 1500.0
    v = np.array([[x0, distance, z0], [x1, distance, z0], [x1, distance, z1], [x0, distance, z1]])
    t = np.array([[0, 2, 1], [0, 3, 2]])
    return Surface("background", v, t, UniformAlbedo(color), smooth=False)


@dataclass(frozen=True, eq=False)
class PlacedSurface:
    """A surface and its pose: ``x_frame = rotation @ x_local + translation``.

    ``on_turntable`` True: the frame is the object frame (it turns with the table);
    False: the frame is the camera frame (fixed).
    """

    surface: Surface
    rotation: np.ndarray
    translation: np.ndarray
    on_turntable: bool

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "translation", np.asarray(self.translation, dtype=np.float64).reshape(3))


@dataclass(frozen=True, eq=False)
class Scene:
    """What the camera sees.

    Parameters
    ----------
    object : Surface or None
        The scanned object, in the object frame.
    platform : Surface or None
        Fixed in the turntable frame; must be rotationally symmetric (it is rendered as static).
    background : Surface or None
        Fixed in the turntable frame.
    extras : tuple of PlacedSurface
        More surfaces (calibration targets), on the turntable or fixed in the camera frame.
    """

    object: Surface | None = None
    platform: Surface | None = field(default_factory=platform_disk)
    background: Surface | None = field(default_factory=background_wall)
    extras: tuple[PlacedSurface, ...] = ()

    def object_mesh(self, angle_deg: float = 0.0) -> o3d.geometry.TriangleMesh:
        """Ground truth: the object in the turntable frame with the table at ``angle_deg`` (mm)."""
        if self.object is None:
            raise SceneError("object: this scene has no object")
        return self.object.to_legacy_mesh(rotation_about_z(angle_deg))
