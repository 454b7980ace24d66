"""Synthetic laser-line frames by ray casting (open3d ``RaycastingScene``), with ground truth.

One primary ray per pixel through the *distorted* camera model (the per-pixel directions come from
undistorting the pixel grid once; they are cached per camera model). Geometry is split in two
ray-casting scenes: *static* (platform, background, targets fixed in the camera frame) is cast once
when the renderer is built; *rotating* (the object, targets standing on the turntable) is cast per
table angle, only for the pixels whose rays meet the bounding cylinder of the rotating geometry,
with the rays turned into the object frame (so the scene itself never has to be rebuilt). The
frames of one angle (a scan step's background, each laser, the frames it discards) share that cast,
the ambient layer and each set of lasers' layer: the last angle's are kept.

Shading: ambient light times albedo (with a mild view-dependent term), plus per laser a Gaussian
sheet profile across the laser's centre plane, Lambert's cosine toward the laser source and a shadow
ray toward it; shadow rays are cast only for points within 4 sigma of a sheet. Then exposure, blur,
sensor noise, saturation, BGR ``uint8``. A frame's light is kept as two layers (:class:`Radiance`:
ambient and laser) until it is exposed, so the webcam effects (:mod:`lasersurf.simulators.webcam`,
``SimParams.effects``: speckle, specular glints, scatter, room-light flicker, drift, crosstalk,
blooming, Bayer mosaic, shot noise, MJPEG) can act on the right one.

Sensor noise is read from a bank of seeded Gaussian samples (twice the image size, drawn once per
renderer from ``SimParams.noise_seed``) at an offset and sign drawn from the caller's ``rng`` per
frame: each pixel's noise is standard Gaussian and independent of its neighbours and of the same
pixel in other frames, at a small fraction of the cost of drawing fresh samples.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.scene import Albedo, PlacedSurface, Scene, sample_bilinear
from lasersurf.simulators.simrig import SimulatedRig
from lasersurf.simulators.webcam import bayer_mosaic, bloom, demosaic, jpeg_roundtrip, wide_blur
from lasersurf.triangulation.rig import CameraModel, rotation_about_z

SHEET_REACH = 4.0
"""Pixels farther than this many sheet sigmas from a laser's centre plane get no laser light."""

_MISS = 0xFFFFFFFF

ROOM_LAMP = (0.3, -0.8, -0.5)
"""Direction from the scene toward the room lamp, camera frame (above and in front of the scanner)."""

LAMP_STRENGTH = 3.0
"""Peak of a glossy surface's lamp highlight per unit gloss, in units of the ambient light."""

FULL_SCALE = 255.0
"""Digital numbers at which the sensor saturates."""


class RenderError(SimulatorError, ValueError):
    """A render was asked for something the scene or rig does not have."""


@functools.lru_cache(maxsize=4)
def pixel_rays(camera: CameraModel) -> np.ndarray:
    """Unit ray directions of every pixel centre through the distorted camera (cached).

    Returns
    -------
    (H * W, 3) float64
        Camera frame, row-major (index ``row * W + column``); read-only.
    """
    cols, rows = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    rays = camera.rays(np.column_stack([cols.ravel(), rows.ravel()]))
    rays.setflags(write=False)
    return rays


@dataclass(frozen=True, eq=False)
class LitPoints:
    """Ground truth of one laser in one frame: where the sheet's centre plane meets visible, lit surface.

    One entry per crossing of the centre-plane curve with an image row (a row may have several).

    Attributes
    ----------
    laser : int
    angle_deg : float
    rows : (N,) int
        Image row of each point.
    columns : (N,) float
        Sub-pixel column where the centre plane crosses the row (the pixel ray there hits the point).
    pixels : (N, 2) float
        ``cv2.projectPoints`` of ``points_camera`` (equals ``(columns, rows)`` to ~1e-6 px).
    points_camera, points_table, points_object : (N, 3) float
        The points in the camera frame, the turntable frame at this angle, and the object frame, mm.
    surface : (N,) str
        Name of the surface hit (``object``, ``platform``, ``background``, a target name).
    """

    laser: int
    angle_deg: float
    rows: np.ndarray
    columns: np.ndarray
    pixels: np.ndarray
    points_camera: np.ndarray
    points_table: np.ndarray
    points_object: np.ndarray
    surface: np.ndarray

    def on(self, name: str) -> LitPoints:
        """Only the points on the surface called ``name``."""
        m = self.surface == name
        return LitPoints(self.laser, self.angle_deg, self.rows[m], self.columns[m], self.pixels[m],
                         self.points_camera[m], self.points_table[m], self.points_object[m], self.surface[m])


@dataclass(frozen=True, eq=False)
class _Placed:
    """A surface registered in one of the two ray-casting scenes."""

    name: str
    rotating: bool
    local_to_frame: tuple[np.ndarray, np.ndarray]  # R, t: x_frame = R x_local + t
    frame_vertices: np.ndarray  # (V, 3) in the scene's frame
    triangles: np.ndarray
    local_normals: np.ndarray | None  # (V, 3) vertex normals in the local frame, None: flat
    albedo: Albedo
    gloss: float
    shininess: float


@dataclass(frozen=True, eq=False)
class Radiance:
    """The light of one frame before exposure: (H, W, 3) float32 BGR layers, digital numbers at
    the nominal exposure. ``ambient + laser`` is :meth:`Renderer.render_linear`."""

    ambient: np.ndarray
    laser: np.ndarray

    def __add__(self, other: Radiance) -> Radiance:
        return Radiance(self.ambient + other.ambient, self.laser + other.laser)

    def __truediv__(self, k: float) -> Radiance:
        return Radiance(self.ambient / np.float32(k), self.laser / np.float32(k))


@dataclass(frozen=True, eq=False)
class _Hits:
    """Primary-ray hits for a set of pixels (camera frame)."""

    index: np.ndarray  # (M,) flat pixel index
    t: np.ndarray  # (M,) distance, mm
    point: np.ndarray  # (M, 3)
    normal: np.ndarray  # (M, 3) unit, facing the camera
    albedo: np.ndarray  # (M, 3) BGR
    surface: np.ndarray  # (M,) index into Renderer._placed


@dataclass(frozen=True, eq=False)
class _AngleView:
    """What the frames at one table angle share: the rotating geometry's primary-ray hits (albedo
    anti-aliased), the pixels they cover, the ambient layer, and the radiance of each set of lasers
    rendered there (keyed by the sorted laser indices)."""

    angle_deg: float
    hits: _Hits
    covered: np.ndarray  # (H * W,) bool
    ambient: np.ndarray  # (H, W, 3) float32, read-only
    radiance: dict[tuple[int, ...], Radiance]


class Renderer:
    """Renders frames of a scene seen by a simulated rig.

    Parameters
    ----------
    scene : Scene
    rig : SimulatedRig
        The true rig model and the simulation parameters.
    """

    def __init__(self, scene: Scene, rig: SimulatedRig) -> None:
        self.scene = scene
        self.sim = rig
        self.camera = rig.rig.camera
        self._w, self._h = self.camera.width, self.camera.height
        self._n = self._w * self._h
        plat = rig.rig.platform
        self._R, self._t = plat.R, plat.t
        self._dirs = pixel_rays(self.camera)
        self._dirs32 = self._dirs.astype(np.float32)
        self._placed: list[_Placed] = []
        self._static = o3d.t.geometry.RaycastingScene()
        self._rotating = o3d.t.geometry.RaycastingScene()
        self._gid: dict[bool, list[int]] = {False: [], True: []}
        eye = np.eye(3), np.zeros(3)
        if scene.platform is not None:
            self._add(PlacedSurface(scene.platform, *eye, on_turntable=False), table_frame=True)
        if scene.background is not None:
            self._add(PlacedSurface(scene.background, *eye, on_turntable=False), table_frame=True)
        if scene.object is not None:
            self._add(PlacedSurface(scene.object, *eye, on_turntable=True))
        for extra in scene.extras:
            self._add(extra)
        self._gid_map = {k: np.array(v + [-1], dtype=np.int64) for k, v in self._gid.items()}
        self._has_rotating = bool(self._gid[True])
        self._noise_bank: np.ndarray | None = None
        self._read_noise_bank: np.ndarray | None = None
        self._view: _AngleView | None = None
        self._prepare_static()
        self._prepare_rotating_mask()

    # ------------------------------------------------------------------ scene set-up
    def _add(self, placed: PlacedSurface, table_frame: bool = False) -> None:
        r, t = placed.rotation, placed.translation
        if table_frame:  # local = turntable frame, fixed: express it in the camera frame
            r, t = self._R @ r, self._R @ t + self._t
        s = placed.surface
        verts = s.transformed(r, t)
        scene = self._rotating if placed.on_turntable else self._static
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(verts.astype(np.float32))  # type: ignore[call-overload]  # open3d's stubs miss numpy arrays
        mesh.triangle.indices = o3d.core.Tensor(s.triangles)  # type: ignore[call-overload]  # open3d's stubs miss numpy arrays
        gid = scene.add_triangles(mesh)
        ids = self._gid[placed.on_turntable]
        while len(ids) <= gid:
            ids.append(-1)
        ids[gid] = len(self._placed)
        self._placed.append(
            _Placed(s.name, placed.on_turntable, (r, t), verts, s.triangles, s.vertex_normals.astype(np.float32) if s.smooth else None,
                    s.albedo, float(s.gloss), float(s.shininess))
        )

    def _frame_of(self, angle_deg: float, rotating: bool) -> tuple[np.ndarray, np.ndarray]:
        """(M, c): a scene frame's pose in the camera frame, x_cam = M x_frame + c."""
        if not rotating:
            return np.eye(3), np.zeros(3)
        return self._R @ rotation_about_z(angle_deg), self._t

    def _cast(self, rotating: bool, angle_deg: float, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        """Cast camera-frame rays into one scene; returns t, placed index, prim, uv, frame-normal."""
        m, c = self._frame_of(angle_deg, rotating)
        o = (origins - c) @ m  # camera -> frame: m^T (x - c)
        d = dirs @ m
        rays = np.concatenate([o, d], axis=1).astype(np.float32)
        scene = self._rotating if rotating else self._static
        out = scene.cast_rays(o3d.core.Tensor(rays))  # type: ignore[call-overload]  # open3d's stubs miss numpy arrays
        gid = out["geometry_ids"].numpy().astype(np.int64)
        gid[gid == _MISS] = -1
        return {
            "t": out["t_hit"].numpy(),
            "placed": self._gid_map[rotating][gid],
            "prim": out["primitive_ids"].numpy().astype(np.int64),
            "uv": out["primitive_uvs"].numpy(),
            "fn": out["primitive_normals"].numpy(),
        }

    def _describe(self, rotating: bool, angle_deg: float, dirs: np.ndarray, hit: dict[str, np.ndarray], sel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera-frame points, camera-facing normals and albedo of the selected hits (rays from the origin)."""
        m, c = self._frame_of(angle_deg, rotating)
        t = hit["t"][sel].astype(np.float64)
        d = dirs[sel]
        point = d * t[:, None]
        normal = np.empty_like(point)
        albedo = np.empty((len(t), 3), np.float32)
        placed = hit["placed"][sel]
        prim, uv, fn = hit["prim"][sel], hit["uv"][sel], hit["fn"][sel]
        kinds = np.unique(placed)
        for k in kinds:
            p = self._placed[k]
            s = slice(None) if len(kinds) == 1 else placed == k
            lr, lt = p.local_to_frame
            local = (point[s] - (m @ lt + c)) @ (m @ lr)  # camera -> local
            if p.local_normals is None:
                n_cam = fn[s] @ m.T.astype(np.float32)
            else:
                tri = p.triangles[prim[s]]
                w = uv[s]
                ln = p.local_normals
                nl = ln[tri[:, 0]] * (1 - w[:, :1] - w[:, 1:]) + ln[tri[:, 1]] * w[:, :1] + ln[tri[:, 2]] * w[:, 1:]
                n_cam = nl @ (m @ lr).T.astype(np.float32)
            n_cam = n_cam / np.linalg.norm(n_cam, axis=1, keepdims=True)
            ds = d[s]
            facing = np.sign(-(n_cam[:, 0] * ds[:, 0] + n_cam[:, 1] * ds[:, 1] + n_cam[:, 2] * ds[:, 2]))
            normal[s] = n_cam * np.where(facing == 0, 1.0, facing)[:, None]
            albedo[s] = p.albedo(local)
        return point, normal, albedo

    def _ambient_level(self) -> float:
        """Ambient light on a white surface: the steady part and the room light, DN."""
        return self.sim.params.ambient + self.sim.params.effects.room_light

    def _specular(self, hits: _Hits, sel: np.ndarray | slice, to_light: np.ndarray) -> np.ndarray | None:
        """Phong term ``gloss * max(0, R.V)^shininess`` of light from unit directions ``to_light``
        (M, 3) on the selected hits (None where no surface is glossy)."""
        gloss = np.array([p.gloss for p in self._placed] + [0.0])[hits.surface[sel]]
        if not gloss.any():
            return None
        shininess = np.array([p.shininess for p in self._placed] + [1.0])[hits.surface[sel]]
        n = hits.normal[sel]
        pts = hits.point[sel]
        view = -pts / np.linalg.norm(pts, axis=1, keepdims=True)
        refl = 2.0 * np.einsum("ij,ij->i", n, to_light)[:, None] * n - to_light
        cos = np.clip(np.einsum("ij,ij->i", refl, view), 0.0, 1.0)
        return (gloss * cos**shininess).astype(np.float32)

    def _shade_ambient(self, hits: _Hits, dirs: np.ndarray) -> np.ndarray:
        level = self._ambient_level()
        cosv = np.abs(np.einsum("ij,ij->i", hits.normal, dirs)).astype(np.float32)
        shade = hits.albedo * (level * (0.6 + 0.4 * cosv))[:, None]
        lamp = np.asarray(ROOM_LAMP, dtype=np.float64)
        spec = self._specular(hits, slice(None), np.broadcast_to(lamp / np.linalg.norm(lamp), hits.point.shape))
        if spec is not None:
            shade += (np.float32(LAMP_STRENGTH * level) * spec)[:, None]
        return shade

    def _nearest(self, angle_deg: float, dirs: np.ndarray, *, rotating: bool = True) -> _Hits:
        """Composite hits of camera-origin rays (index = position in ``dirs``).

        Over both scenes, or the static one only if ``rotating`` is False.
        """
        n = len(dirs)
        zeros = np.zeros((n, 3))
        hs = self._cast(False, angle_deg, zeros, dirs)
        t = hs["t"].copy()
        use_rot = np.zeros(n, bool)
        with_rot = rotating and self._has_rotating
        if with_rot:
            hr = self._cast(True, angle_deg, zeros, dirs)
            use_rot = hr["t"] < t
            t[use_rot] = hr["t"][use_rot]
        point = np.full((n, 3), np.nan)
        normal = np.full((n, 3), np.nan)
        albedo = np.zeros((n, 3), np.float32)
        surface = np.full(n, -1, np.int64)
        for rotating, hit, sel in ((False, hs, ~use_rot & np.isfinite(t)), (True, hr if with_rot else hs, use_rot)):
            if sel.any():
                point[sel], normal[sel], albedo[sel] = self._describe(rotating, angle_deg, dirs, hit, sel)
                surface[sel] = hit["placed"][sel]
        return _Hits(np.arange(n), t, point, normal, albedo, surface)

    def _antialias(self, angle_deg: float, hits: _Hits) -> None:
        """Replace, in place, the albedo of hits on textured planes by its box-filtered value.

        The texture plane (local z = 0) is met by every pixel ray of the hits' bounding box; its
        local coordinates at the pixel centres are interpolated (bilinear, ``cv2.remap``) at
        ``samples x samples`` sub-pixel positions per pixel and the texture averaged over them.
        """
        for k, p in enumerate(self._placed):
            samples = getattr(p.albedo, "samples", 1)
            sel = np.flatnonzero(hits.surface == k)
            if samples <= 1 or len(sel) == 0:
                continue
            idx = hits.index[sel]
            cols, rows = idx % self._w, idx // self._w
            c0, c1 = max(int(cols.min()) - 1, 0), min(int(cols.max()) + 2, self._w)
            r0, r1 = max(int(rows.min()) - 1, 0), min(int(rows.max()) + 2, self._h)
            m, c = self._frame_of(angle_deg, p.rotating)
            lr, lt = p.local_to_frame
            ml, cl = m @ lr, m @ lt + c  # local -> camera
            dirs = self._dirs.reshape(self._h, self._w, 3)[r0:r1, c0:c1].reshape(-1, 3)
            nrm = ml[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = (nrm @ cl) / (dirs @ nrm)
            local = ((dirs * tt[:, None] - cl) @ ml)[:, :2].astype(np.float32)
            local = np.nan_to_num(local, nan=0.0, posinf=0.0, neginf=0.0).reshape(r1 - r0, c1 - c0, 2)
            off = ((np.arange(samples) + 0.5) / samples - 0.5).astype(np.float32)
            total = np.zeros((len(sel), 3), np.float32)
            px, py = (cols - c0).astype(np.float32), (rows - r0).astype(np.float32)
            for dy in off:
                for dx in off:
                    uv = sample_bilinear(local, px + dx, py + dy)
                    pts = np.concatenate([uv, np.zeros((len(sel), 1), np.float32)], axis=1)
                    total += p.albedo(pts)
            hits.albedo[sel] = total / np.float32(samples * samples)

    def _prepare_static(self) -> None:
        hits = self._nearest(0.0, self._dirs, rotating=False)
        self._static_t = np.where(np.isfinite(hits.t), hits.t, np.inf).astype(np.float32)
        valid = np.isfinite(hits.t)
        ambient = np.zeros((self._n, 3), np.float32)
        vh = _Hits(hits.index[valid], hits.t[valid], hits.point[valid], hits.normal[valid], hits.albedo[valid], hits.surface[valid])
        self._antialias(0.0, vh)
        ambient[valid] = self._shade_ambient(vh, self._dirs[valid])
        self._static_ambient = ambient
        self._static_hits = vh
        self._static_laser: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for laser in self.sim.rig.lasers:
            idx, contrib, pts = self._laser_light(laser.index, 0.0, vh, shadow_rotating=False)
            self._static_laser[laser.index] = (idx, contrib, pts)

    def _prepare_rotating_mask(self) -> None:
        """Pixels whose rays meet the bounding cylinder of all rotating geometry (any angle)."""
        if not self._has_rotating:
            self._mask_index = np.zeros(0, np.int64)
            return
        verts = np.concatenate([p.frame_vertices for p in self._placed if p.rotating])
        r = float(np.hypot(verts[:, 0], verts[:, 1]).max()) + 0.5
        z0, z1 = float(verts[:, 2].min()) - 0.5, float(verts[:, 2].max()) + 0.5
        o = -self._t @ self._R  # camera centre in the turntable frame
        d = self._dirs @ self._R
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (o[0] * d[:, 0] + o[1] * d[:, 1])
        c = o[0] ** 2 + o[1] ** 2 - r * r
        disc = b * b - 4 * a * c
        hit = np.zeros(self._n, bool)
        ok = (disc >= 0) & (a > 1e-15)
        sq = np.sqrt(np.where(ok, disc, 0.0))
        for sign in (-1.0, 1.0):
            tt = (-b + sign * sq) / np.where(a > 1e-15, 2 * a, 1.0)
            z = o[2] + tt * d[:, 2]
            hit |= ok & (tt > 0) & (z >= z0) & (z <= z1)
        for zc in (z0, z1):
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = (zc - o[2]) / d[:, 2]
            x, y = o[0] + tt * d[:, 0], o[1] + tt * d[:, 1]
            hit |= (tt > 0) & (x * x + y * y <= r * r)
        self._mask_index = np.flatnonzero(hit)

    @property
    def cast_per_frame(self) -> int:
        """Primary rays cast per frame (pixels that can see rotating geometry)."""
        return len(self._mask_index)

    # ------------------------------------------------------------------ per frame
    def _rotating_hits(self, angle_deg: float) -> _Hits:
        """Hits on rotating geometry that are nearer than the static scene, for masked pixels."""
        idx = self._mask_index
        if len(idx) == 0:
            e = np.zeros(0, np.int64)
            return _Hits(e, np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.float32), e)
        dirs = self._dirs[idx]
        hit = self._cast(True, angle_deg, np.zeros((len(idx), 3)), dirs)
        sel = hit["t"] < self._static_t[idx]
        point, normal, albedo = self._describe(True, angle_deg, dirs, hit, sel)
        return _Hits(idx[sel], hit["t"][sel], point, normal, albedo, hit["placed"][sel])

    def _occluded(self, rotating: bool, angle_deg: float, points: np.ndarray, source: np.ndarray) -> np.ndarray:
        """Whether the segment from each point (M, 3) to the laser source is blocked in one scene."""
        if len(points) == 0 or (rotating and not self._has_rotating):
            return np.zeros(len(points), bool)
        m, c = self._frame_of(angle_deg, rotating)
        o = (points - c) @ m
        d = (source - points) @ m
        rays = np.concatenate([o, d], axis=1).astype(np.float32)
        scene = self._rotating if rotating else self._static
        occluded = scene.test_occlusions(o3d.core.Tensor(rays), tnear=1e-4, tfar=1.0 - 1e-4)  # type: ignore[call-overload]  # open3d's stubs miss numpy arrays
        return occluded.numpy().astype(bool)

    def _laser_light(self, index: int, angle_deg: float, hits: _Hits, *, shadow_rotating: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Laser ``index`` light on the given hits: (pixel index, BGR contribution, points) of lit ones.

        Shadows from the static scene are always tested; from the rotating one if ``shadow_rotating``.
        """
        laser = self.sim.rig.laser(index)
        src = self.sim.params.source(index)
        sigma = self.sim.params.sheet_sigma
        n = np.array(laser.normal)
        s = hits.point @ n - laser.d
        near = np.flatnonzero(np.abs(s) < SHEET_REACH * sigma)
        pts = hits.point[near]
        to_src = np.array(src.position) - pts
        lam = np.einsum("ij,ij->i", hits.normal[near], to_src) / np.linalg.norm(to_src, axis=1)
        keep = lam > 0
        near, pts, lam = near[keep], pts[keep], lam[keep]
        blocked = self._occluded(False, angle_deg, pts, np.array(src.position))
        if shadow_rotating:
            blocked |= self._occluded(True, angle_deg, pts, np.array(src.position))
        near, pts, lam = near[~blocked], pts[~blocked], lam[~blocked]
        fx = self.sim.params.effects
        g = np.exp(-0.5 * (s[near] / sigma) ** 2)
        weight = (src.power * fx.laser_power * g * lam).astype(np.float32)
        colour = np.asarray(src.color, dtype=np.float32)
        contrib = hits.albedo[near] * weight[:, None] * colour
        to_src = np.array(src.position) - pts
        spec = self._specular(hits, near, to_src / np.linalg.norm(to_src, axis=1, keepdims=True))
        if spec is not None:  # the glint keeps the laser's colour
            contrib += ((src.power * fx.laser_power * g).astype(np.float32) * spec)[:, None] * colour
        if fx.speckle > 0 and len(near):
            # a fixed pattern per capture geometry: seeded by the laser and the table angle
            key = int(round(angle_deg * 1e4)) % (1 << 32)
            gen = np.random.default_rng([self.sim.params.noise_seed, index, key, int(shadow_rotating)])
            shape = 1.0 / fx.speckle**2
            contrib *= gen.gamma(shape, 1.0 / shape, len(near)).astype(np.float32)[:, None]
        return hits.index[near], contrib, pts

    def render_radiance(self, angle_deg: float, lasers_on: Iterable[int] = ()) -> Radiance:
        """Noise-free light of one frame as its ambient and laser layers (see :class:`Radiance`).

        The laser layer holds the lasers' diffuse light, their specular glints and speckle, and
        the scattered halo (``SimParams.effects``). Both layers are read-only: the frames of one
        table angle share them (:class:`_AngleView`).
        """
        lasers = tuple(sorted(set(lasers_on)))
        for index in lasers:
            self.sim.rig.laser(index)  # raises for an unknown laser
        view = self._angle_view(angle_deg)
        radiance = view.radiance.get(lasers)
        if radiance is None:
            radiance = Radiance(view.ambient, self._laser_layer(view, lasers))
            view.radiance[lasers] = radiance
        return radiance

    def _angle_view(self, angle_deg: float) -> _AngleView:
        """The rotating geometry's hits and the ambient layer at ``angle_deg`` (the last angle's
        are kept: a scan step's frames, background and each laser, and their discarded frames,
        share them)."""
        view = self._view
        if view is not None and type(view.angle_deg) is type(angle_deg) and view.angle_deg == angle_deg:
            return view
        img = self._static_ambient.copy()
        rot = self._rotating_hits(angle_deg)
        if len(rot.index):
            self._antialias(angle_deg, rot)
            img[rot.index] = self._shade_ambient(rot, self._dirs[rot.index])
        covered = np.zeros(self._n, bool)
        covered[rot.index] = True
        ambient = img.reshape(self._h, self._w, 3)
        ambient.setflags(write=False)
        view = _AngleView(angle_deg, rot, covered, ambient, {})
        self._view = view
        return view

    def _laser_layer(self, view: _AngleView, lasers: tuple[int, ...]) -> np.ndarray:
        """The laser layer (H, W, 3) float32 (read-only) of ``lasers`` at the view's angle."""
        angle_deg, rot, covered = view.angle_deg, view.hits, view.covered
        laser = np.zeros((self._n, 3), np.float32)
        for index in lasers:
            sidx, scontrib, spts = self._static_laser[index]
            keep = ~covered[sidx]
            if self._has_rotating:
                keep &= ~self._occluded(True, angle_deg, spts, np.array(self.sim.params.source(index).position))
            laser[sidx[keep]] += scontrib[keep]
            ridx, rcontrib, _ = self._laser_light(index, angle_deg, rot, shadow_rotating=True)
            laser[ridx] += rcontrib
        layer: np.ndarray = laser.reshape(self._h, self._w, 3)
        fx = self.sim.params.effects
        if fx.scatter > 0 and lasers:
            layer = layer * np.float32(1.0 - fx.scatter) + wide_blur(layer, fx.scatter_sigma) * np.float32(fx.scatter)
        layer.setflags(write=False)
        return layer

    def render_linear(self, angle_deg: float, lasers_on: Iterable[int] = ()) -> np.ndarray:
        """Noise-free linear radiance of one frame, in digital numbers at the nominal exposure.

        Parameters
        ----------
        angle_deg : float
            Table angle.
        lasers_on : iterable of int
            Firmware indices of the lasers that are on.

        Returns
        -------
        (H, W, 3) float32
            BGR, not clipped: the sum of :meth:`render_radiance`'s layers.
        """
        r = self.render_radiance(angle_deg, lasers_on)
        return r.ambient + r.laser

    def expose(self, linear: np.ndarray | Radiance, rng: int | np.random.Generator | None = None, *,
               exposure: float | None = None) -> np.ndarray:
        """Turn linear radiance into a camera frame: exposure scale, blur, noise, saturation.

        With webcam effects (``SimParams.effects``) also, in this order: drift of the brightness,
        room-light flicker on the ambient layer (rolling shutter), crosstalk, blooming above full
        scale, the Bayer mosaic, shot noise, demosaicing and MJPEG.

        Parameters
        ----------
        linear : (H, W, 3) float32 or Radiance
            From :meth:`render_linear` (modified in place) or :meth:`render_radiance`; an array is
            all ambient light (for flicker: a frame with the lasers off).
        rng : int or Generator, optional
            Seed or generator of the sensor noise (and of the drift and flicker phase); required
            when the rig has any of them (a simulated frame is always reproducible).
        exposure : float, optional
            Exposure time, s; brightness scales with it relative to ``SimParams.exposure``.

        Returns
        -------
        (H, W, 3) uint8
            BGR.
        """
        p = self.sim.params
        if p.effects.active:
            return self._expose_webcam(linear, rng, exposure)
        img = linear.ambient + linear.laser if isinstance(linear, Radiance) else linear
        if exposure is not None and exposure != p.exposure:
            img *= np.float32(exposure / p.exposure)
        if p.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), p.blur_sigma)
        if p.noise_sigma > 0:
            if rng is None:
                raise RenderError("rng: the rig has sensor noise, so expose() needs a seed or a numpy Generator")
            rng = np.random.default_rng(rng)
            flat = img.reshape(-1)
            bank = self._read_noise()
            start = int(rng.integers(0, len(bank) - flat.size + 1))
            chunk = bank[start : start + flat.size]
            if rng.integers(0, 2):
                flat += chunk
            else:
                flat -= chunk
        np.clip(img, 0.0, 255.0, out=img)
        img += np.float32(0.5)
        return img.astype(np.uint8)

    def _expose_webcam(self, linear: np.ndarray | Radiance, rng: int | np.random.Generator | None,
                       exposure: float | None) -> np.ndarray:
        p = self.sim.params
        fx = p.effects
        if (p.noise_sigma > 0 or fx.shot_noise > 0 or fx.drift > 0 or fx.flickers) and rng is None:
            raise RenderError("rng: the rig has sensor noise, drift or flicker, so expose() needs a seed or a numpy Generator")
        gen = np.random.default_rng(rng)
        ambient, laser = (linear.ambient, linear.laser) if isinstance(linear, Radiance) else (linear, None)
        time = p.exposure if exposure is None else exposure
        scale = time / p.exposure
        if fx.drift > 0:
            scale *= 1.0 + fx.drift * float(np.clip(gen.standard_normal(), -3.0, 3.0))
        if fx.flickers:
            lines = self._w if fx.shutter_lines == "columns" else self._h
            factor = fx.flicker_factor(lines, time, float(gen.uniform(0.0, 2.0 * np.pi)))
            room = fx.room_light / self._ambient_level()
            k = np.float32(1.0 - room) + np.float32(room) * factor
            ambient = ambient * (k[None, :, None] if fx.shutter_lines == "columns" else k[:, None, None])
        img = ambient + laser if laser is not None else ambient.copy()
        img *= np.float32(scale)
        if fx.crosstalk > 0:
            red = img[..., 2].copy()
            img[..., 1] += np.float32(fx.crosstalk) * red
            img[..., 0] += np.float32(0.5 * fx.crosstalk) * red
        blur = float(np.hypot(p.blur_sigma, fx.blur_sigma))
        if blur > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur)
        if fx.bloom > 0:
            bloom(img, level=FULL_SCALE, fraction=fx.bloom, sigma=fx.bloom_sigma)
        sensor = bayer_mosaic(img) if fx.bayer else img
        if p.noise_sigma > 0 or fx.shot_noise > 0:
            flat = sensor.reshape(-1)
            bank = self._bank()
            start = int(gen.integers(0, len(bank) - flat.size + 1))
            std = np.sqrt(np.float32(p.noise_sigma**2) + np.float32(fx.shot_noise) * np.maximum(flat, np.float32(0.0)))
            flat += bank[start : start + flat.size] * std
        np.clip(sensor, 0.0, FULL_SCALE, out=sensor)
        sensor += np.float32(0.5)
        out = sensor.astype(np.uint8)
        if fx.bayer:
            out = demosaic(out)
        if fx.jpeg_quality is not None:
            out = jpeg_roundtrip(out, fx.jpeg_quality)
        return out

    def _bank(self) -> np.ndarray:
        """Seeded standard-normal samples, twice as many as a frame has values (drawn once)."""
        if self._noise_bank is None:
            gen = np.random.default_rng(self.sim.params.noise_seed)
            self._noise_bank = gen.standard_normal(2 * self._n * 3, dtype=np.float32)
        return self._noise_bank

    def _read_noise(self) -> np.ndarray:
        """:meth:`_bank` times the read noise sigma, float32 (multiplied once, not per frame: the
        same products)."""
        if self._read_noise_bank is None:
            self._read_noise_bank = self._bank() * np.float32(self.sim.params.noise_sigma)
        return self._read_noise_bank

    def render(self, angle_deg: float, lasers_on: Iterable[int] = (),
               rng: int | np.random.Generator | None = None) -> np.ndarray:
        """One camera frame: (H, W, 3) uint8 BGR (see :meth:`render_radiance` and :meth:`expose`)."""
        return self.expose(self.render_radiance(angle_deg, lasers_on), rng)

    # ------------------------------------------------------------------ ground truth
    def object_mesh(self, angle_deg: float = 0.0) -> o3d.geometry.TriangleMesh:
        """The object as placed, in the turntable frame at ``angle_deg`` (mm)."""
        return self.scene.object_mesh(angle_deg)

    def rig_toml(self) -> str:
        """The true rig model as TOML text."""
        return self.sim.rig.to_toml_string()

    def _exact(self, angle_deg: float, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest hits of camera-origin rays in float64: (points (N, 3), placed index (N,))."""
        n = len(dirs)
        zeros = np.zeros((n, 3))
        best_t = np.full(n, np.inf)
        placed = np.full(n, -1, np.int64)
        prim = np.zeros(n, np.int64)
        for rotating in (False, True):
            if rotating and not self._has_rotating:
                continue
            h = self._cast(rotating, angle_deg, zeros, dirs)
            take = h["t"] < best_t
            best_t[take], placed[take], prim[take] = h["t"][take], h["placed"][take], h["prim"][take]
        points = np.full((n, 3), np.nan)
        for k in np.unique(placed[placed >= 0]):
            p = self._placed[k]
            s = placed == k
            m, c = self._frame_of(angle_deg, p.rotating)
            tri = p.frame_vertices[p.triangles[prim[s]]] @ m.T + c  # (M, 3, 3) camera frame
            nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            tt = np.einsum("ij,ij->i", nrm, tri[:, 0]) / np.einsum("ij,ij->i", nrm, dirs[s])
            points[s] = dirs[s] * tt[:, None]
        return points, placed

    def lit_points(self, angle_deg: float, laser: int, *, iterations: int = 40) -> LitPoints:
        """Ground truth: the laser sheet's centre line on visible, lit surfaces, per image row.

        For each image row, every sign change of the signed distance to the centre plane between
        neighbouring pixels on the same surface is refined (Illinois regula falsi along the row,
        with exact float64 ray-triangle points) to the sub-pixel column whose ray meets the surface
        on the plane; points in the laser's shadow or facing away from it are dropped.
        """
        plane = self.sim.rig.laser(laser)
        src = np.array(self.sim.params.source(laser).position)
        n = np.array(plane.normal)
        static = self._static_hits
        point = np.full((self._n, 3), np.nan)
        surface = np.full(self._n, -1, np.int64)
        point[static.index], surface[static.index] = static.point, static.surface
        rot = self._rotating_hits(angle_deg)
        point[rot.index], surface[rot.index] = rot.point, rot.surface
        s = (point @ n - plane.d).reshape(self._h, self._w)
        surf = surface.reshape(self._h, self._w)
        cross = (np.sign(s[:, :-1]) != np.sign(s[:, 1:])) & (surf[:, :-1] == surf[:, 1:]) & (surf[:, :-1] >= 0)
        cross &= np.isfinite(s[:, :-1]) & np.isfinite(s[:, 1:])
        rows, c0 = np.nonzero(cross)
        lo, hi = c0.astype(np.float64), c0 + 1.0
        slo, shi = s[rows, c0].copy(), s[rows, c0 + 1].copy()
        target = surf[rows, c0]
        u = lo.copy()
        side = np.zeros(len(rows), np.int8)
        for _ in range(iterations):
            with np.errstate(divide="ignore", invalid="ignore"):
                u = np.where(shi != slo, (lo * shi - hi * slo) / (shi - slo), lo)
            u = np.clip(u, lo, hi)
            pts, _ = self._exact(angle_deg, self.camera.rays(np.column_stack([u, rows])))
            su = pts @ n - plane.d
            if np.all(np.abs(su) < 1e-9):
                break
            left = np.sign(su) == np.sign(slo)
            # Illinois: halve the stale end's value when the same end is kept twice
            lo, slo = np.where(left, u, lo), np.where(left, su, slo)
            hi, shi = np.where(left, hi, u), np.where(left, shi, su)
            shi = np.where(left & (side == 1), shi / 2, shi)
            slo = np.where(~left & (side == -1), slo / 2, slo)
            side = np.where(left, 1, -1).astype(np.int8)
        dirs = self.camera.rays(np.column_stack([u, rows]))
        pts, placed = self._exact(angle_deg, dirs)
        resid = pts @ n - plane.d
        ok = (placed == target) & (np.abs(resid) < 1e-6)
        # light reaches the point: facing the laser (same side as the camera) and not shadowed
        hits = self._nearest(angle_deg, dirs)
        to_src = src - pts
        facing = np.einsum("ij,ij->i", np.nan_to_num(hits.normal), to_src) > 0
        ok &= facing
        blocked = self._occluded(False, angle_deg, np.nan_to_num(pts), src) | self._occluded(True, angle_deg, np.nan_to_num(pts), src)
        ok &= ~blocked
        pts, rows, u, placed = pts[ok], rows[ok], u[ok], placed[ok]
        order = np.lexsort((u, rows))
        pts, rows, u, placed = pts[order], rows[order], u[order], placed[order]
        platform = self.sim.rig.platform
        names = np.array([self._placed[k].name for k in placed], dtype=object).astype(str) if len(placed) else np.zeros(0, str)
        return LitPoints(
            laser=laser,
            angle_deg=float(angle_deg),
            rows=rows.astype(np.int64),
            columns=u,
            pixels=self.camera.project(pts),
            points_camera=pts,
            points_table=platform.to_table(pts),
            points_object=platform.to_table(pts, angle_deg),
            surface=names,
        )
