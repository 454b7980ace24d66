"""Writers for a fitted surface: JSON control nets, OBJ free-form Bezier, triangle meshes, a preview.

All writes are atomic: a temporary file in the target's folder, renamed over it when complete.

OBJ orientation: the OBJ spec puts a surface's front on the side where its ``u`` increases to the
right and ``v`` upwards, and lists the ``surf`` control points with ``u`` varying fastest. Here the
OBJ ``u`` runs along grid columns (turntable angle) and the OBJ ``v`` along grid rows (height), so
on a turntable grid (rows going up, angles counter-clockwise seen from above) the front faces out
of the object. The surface itself is the same: OBJ ``S(s, t)`` is ``evaluate(patch, u=t, v=s)``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.fitting.errors import FittingError

PathLike = str | os.PathLike[str]

SURFACE_FORMAT = "lasersurf.bezier_surface"
SURFACE_VERSION = 1
MESH_SUFFIXES = (".ply", ".stl", ".obj")
#: Largest tessellation lattice side drawn in the preview (keeps matplotlib 3-D fast).
PREVIEW_LATTICE = 64
PREVIEW_CLOUD_POINTS = 20_000


class SurfaceIOError(FittingError, ValueError):
    """A surface or mesh cannot be written, or a surface file is malformed."""


class SurfaceLike(Protocol):
    """What the writers need of :class:`lasersurf.fitting.surface.BezierSurface` (read-only)."""

    @property
    def control_nets(self) -> np.ndarray: ...

    @property
    def cells(self) -> np.ndarray: ...

    @property
    def levels(self) -> np.ndarray: ...

    @property
    def grid_shape(self) -> tuple[int, int]: ...

    @property
    def periodic(self) -> bool: ...

    @property
    def units(self) -> str: ...

    def tessellate(self, *, step: float = 1.0, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]: ...


# -- JSON --------------------------------------------------------------------------------------


def write_surface_json(surface: SurfaceLike, path: PathLike, *, extra: dict[str, Any] | None = None) -> None:
    """Write the patches' control nets and cells as JSON.

    The document: ``{"format": "lasersurf.bezier_surface", "version": 1, "units", "periodic",
    "grid_shape": [R, C], "degree": [3, 3], "patches": [{"cell": [r0, r1, c0, c1], "level",
    "control_net": 4 x 4 x [x, y, z]}, ...], "extra": {...}}``; ``control_net[a][b]`` has ``a``
    along grid rows (u) and ``b`` along grid columns (v). Floats are written exactly (shortest
    round-tripping repr).

    Parameters
    ----------
    surface : BezierSurface
    path : path-like
    extra : dict, optional
        JSON-serialisable additions (numpy scalars and arrays are converted), stored under "extra".
    """
    nets, cells, levels = _surface_arrays(surface)
    doc: dict[str, Any] = {
        "format": SURFACE_FORMAT,
        "version": SURFACE_VERSION,
        "units": str(surface.units),
        "periodic": bool(surface.periodic),
        "grid_shape": [int(n) for n in surface.grid_shape],
        "degree": [3, 3],
        "patches": [
            {"cell": cell, "level": level, "control_net": net}
            for cell, level, net in zip(cells.tolist(), levels.tolist(), nets.tolist())
        ],
    }
    if extra is not None:
        doc["extra"] = extra
    try:
        text = json.dumps(doc, allow_nan=False, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise SurfaceIOError(f"{path}: cannot encode the surface as JSON: {exc}") from exc
    with atomic_write(path, text=True) as fh:
        fh.write(text)
        fh.write("\n")


def read_surface_json(path: PathLike) -> dict[str, Any]:
    """Read a file written by :func:`write_surface_json`.

    Returns
    -------
    dict
        ``format``, ``version``, ``units`` (str), ``periodic`` (bool), ``grid_shape`` (tuple),
        ``control_nets (P, 4, 4, 3) float``, ``cells (P, 4) int64``, ``levels (P,) int64`` and
        ``extra`` (dict, empty when absent): the BezierSurface fields plus the document's own.

    Raises
    ------
    SurfaceIOError
        Unreadable file, wrong format name or version, missing fields, wrong shapes.
    """
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SurfaceIOError(f"{path}: not a readable JSON file: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != SURFACE_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise SurfaceIOError(f"{path}: expected format {SURFACE_FORMAT!r}, got {got!r}")
    if doc.get("version") != SURFACE_VERSION:
        raise SurfaceIOError(f"{path}: expected version {SURFACE_VERSION}, got {doc.get('version')!r}")
    missing = [k for k in ("units", "periodic", "grid_shape", "patches") if k not in doc]
    if missing:
        raise SurfaceIOError(f"{path}: missing field(s) {', '.join(missing)}")
    if doc.get("degree", [3, 3]) != [3, 3]:
        raise SurfaceIOError(f"{path}: expected degree [3, 3], got {doc['degree']!r}")
    patches = doc["patches"]
    try:
        if not isinstance(patches, list) or not all(isinstance(p, dict) for p in patches):
            raise ValueError("patches must be a list of objects")
        nets = np.array([p["control_net"] for p in patches], dtype=np.float64).reshape(-1, 4, 4, 3)
        cells = np.array([p["cell"] for p in patches], dtype=np.int64).reshape(-1, 4)
        levels = np.array([p["level"] for p in patches], dtype=np.int64).reshape(-1)
        grid_shape = tuple(int(n) for n in doc["grid_shape"])
        if len(grid_shape) != 2 or len(nets) != len(patches) or len(cells) != len(patches):
            raise ValueError("grid_shape must be [R, C]; each patch needs a 4 x 4 x 3 control_net and a 4-int cell")
    except (KeyError, TypeError, ValueError) as exc:
        raise SurfaceIOError(f"{path}: malformed patches: {exc}") from exc
    if not isinstance(doc["periodic"], bool) or not isinstance(doc["units"], str):
        raise SurfaceIOError(f"{path}: 'periodic' must be true/false and 'units' a string")
    return {
        "format": doc["format"],
        "version": doc["version"],
        "units": doc["units"],
        "periodic": doc["periodic"],
        "grid_shape": grid_shape,
        "control_nets": nets,
        "cells": cells,
        "levels": levels,
        "extra": doc.get("extra", {}),
    }


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


# -- OBJ free-form ------------------------------------------------------------------------------


def write_surface_obj(surface: SurfaceLike, path: PathLike) -> None:
    """Write the surface as OBJ free-form bicubic Bezier patches (``cstype bezier``), as Rhino reads.

    Control points shared by patches are written once. Each patch is::

        cstype bezier
        deg 3 3
        surf 0.0 1.0 0.0 1.0 <16 vertex references, OBJ u fastest>
        parm u 0.0 1.0
        parm v 0.0 1.0
        end

    with OBJ ``u`` along grid columns and ``v`` along grid rows (see the module docstring).
    """
    nets, cells, levels = _surface_arrays(surface)
    # OBJ u (fastest) = grid columns = net's second index b, so net[a, b] in C order is OBJ order
    flat = nets.reshape(-1, 3)
    unique, inverse = np.unique(flat, axis=0, return_inverse=True)
    refs = inverse.reshape(len(nets), 16) + 1
    rows, cols = surface.grid_shape
    head = [
        "# lasersurf bicubic Bezier surface (fitting.surface_io)",
        f"# units {surface.units}; grid {rows} x {cols}, periodic {str(bool(surface.periodic)).lower()}; "
        f"{len(nets)} patches",
        "# OBJ u runs along grid columns, v along grid rows",
        "o lasersurf_surface",
    ]
    body = []
    ref_text = _join_columns(refs.astype(str))
    for k, line in enumerate(ref_text):
        r0, r1, c0, c1 = cells[k]
        body.append(
            f"# patch {k}: rows {r0}-{r1}, columns {c0}-{c1}, level {levels[k]}\n"
            "cstype bezier\ndeg 3 3\n"
            f"surf 0.0 1.0 0.0 1.0 {line}\n"
            "parm u 0.0 1.0\nparm v 0.0 1.0\nend"
        )
    with atomic_write(path, text=True) as fh:
        fh.write("\n".join(head) + "\n")
        fh.write(_lines("v", unique))
        fh.write("\n".join(body) + ("\n" if body else ""))


# -- triangle meshes ---------------------------------------------------------------------------


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, following the triangles' winding (right-hand rule).

    Parameters
    ----------
    vertices : (V, 3) float
    triangles : (T, 3) int

    Returns
    -------
    (V, 3) float
        Zero for vertices in no (or only degenerate) triangles.
    """
    faces = _face_normals(vertices, triangles)
    normals = np.zeros((len(vertices), 3))
    for k in range(3):
        for corner in range(3):
            normals[:, k] += np.bincount(triangles[:, corner], weights=faces[:, k], minlength=len(vertices))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def write_mesh(vertices: np.ndarray, triangles: np.ndarray, path: PathLike) -> None:
    """Write a triangle mesh: ``.ply`` (binary little endian, with vertex normals), ``.stl`` (binary)
    or ``.obj`` (with vertex normals), chosen by suffix.

    Parameters
    ----------
    vertices : (V, 3) float
        Finite coordinates.
    triangles : (T, 3) int
        Vertex indices, counter-clockwise seen from the front.
    path : path-like

    Raises
    ------
    SurfaceIOError
        Unknown suffix, wrong shapes, non-finite vertices or indices out of range.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise SurfaceIOError(f"{path}: unsupported mesh suffix {suffix!r}, expected one of {', '.join(MESH_SUFFIXES)}")
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3:
        raise SurfaceIOError(f"{path}: vertices must have shape (V, 3), got {v.shape}")
    if t.ndim != 2 or t.shape[1] != 3 or (t.size and t.dtype.kind not in "iu"):
        raise SurfaceIOError(f"{path}: triangles must be integers of shape (T, 3), got {t.shape} {t.dtype}")
    t = t.astype(np.int64)
    if not np.isfinite(v).all():
        raise SurfaceIOError(f"{path}: {int((~np.isfinite(v)).any(axis=1).sum())} vertices have non-finite coordinates")
    if t.size and (t.min() < 0 or t.max() >= len(v)):
        raise SurfaceIOError(f"{path}: triangle indices must be in 0..{len(v) - 1}, got {t.min()}..{t.max()}")
    if suffix == ".stl":
        _write_stl(v, t, path)
        return
    normals = vertex_normals(v, t)
    if suffix == ".ply":
        _write_mesh_ply(v, normals, t, path)
    else:
        _write_mesh_obj(v, normals, t, path)


def _face_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    return np.cross(b - a, c - a)  # length = twice the area


def _write_mesh_ply(v: np.ndarray, n: np.ndarray, t: np.ndarray, path: Path) -> None:
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by lasersurf (fitting.surface_io)\n"
        f"element vertex {len(v)}\n"
        + "".join(f"property float {name}\n" for name in ("x", "y", "z", "nx", "ny", "nz"))
        + f"element face {len(t)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    vdata = np.concatenate([v, n], axis=1).astype("<f4")
    fdata = np.zeros(len(t), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    fdata["n"] = 3
    fdata["i"] = t
    with atomic_write(path) as fh:
        fh.write(header.encode("ascii"))
        fh.write(vdata.tobytes())
        fh.write(fdata.tobytes())


def _write_stl(v: np.ndarray, t: np.ndarray, path: Path) -> None:
    faces = _face_normals(v, t)
    length = np.linalg.norm(faces, axis=1, keepdims=True)
    unit = np.divide(faces, length, out=np.zeros_like(faces), where=length > 0)
    records = np.zeros(len(t), dtype=[("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    records["normal"] = unit
    records["v"] = v[t]
    with atomic_write(path) as fh:
        fh.write(b"binary STL written by lasersurf (fitting.surface_io)".ljust(80, b" "))
        fh.write(np.uint32(len(t)).astype("<u4").tobytes())
        fh.write(records.tobytes())


def _write_mesh_obj(v: np.ndarray, n: np.ndarray, t: np.ndarray, path: Path) -> None:
    one = (t + 1).astype(str)
    pairs = [np.char.add(np.char.add(one[:, k], "//"), one[:, k]) for k in range(3)]
    faces = _join_columns(np.stack(pairs, axis=1))
    with atomic_write(path, text=True) as fh:
        fh.write("# lasersurf triangle mesh (fitting.surface_io)\n")
        fh.write(_lines("v", v))
        fh.write(_lines("vn", n))
        fh.write("".join(f"f {line}\n" for line in faces))


def _join_columns(text: np.ndarray) -> list[str]:
    """Rows of a ``(N, K)`` string array joined by single spaces."""
    if text.shape[0] == 0:
        return []
    out = text[:, 0]
    for k in range(1, text.shape[1]):
        out = np.char.add(np.char.add(out, " "), text[:, k])
    return out.tolist()


def _lines(keyword: str, values: np.ndarray) -> str:
    """``keyword x y z`` lines with round-tripping floats."""
    if len(values) == 0:
        return ""
    text = np.asarray(values, dtype=np.float64).astype(str)  # shortest round-tripping repr
    return "".join(f"{keyword} {line}\n" for line in _join_columns(text))


# -- preview -----------------------------------------------------------------------------------


def write_preview(
    surface: SurfaceLike, path: PathLike, *, grid=None, title: str | None = None, cloud: np.ndarray | None = None
) -> None:
    """A PNG like the seed paper's Fig. 6/7: the control mosaic beside the shaded surface.

    Left: every patch's cell drawn as a rectangle in (column, row) grid-index space, coloured by its
    subdivision level (row 0 at the bottom), over the grid's sample footprint when ``grid`` is
    given. Right: the surface tessellated on a lattice of at most ~64 x 64 vertices (only over the
    data footprint when ``grid`` is given), shaded with a light source, turned so that the grid's
    rows (height) go up and seen from the front (see :func:`_preview_view`). Rendered with the Agg
    backend, no screen needed.

    Parameters
    ----------
    surface : BezierSurface
    path : path-like
        ``.png`` file.
    grid : Grid, optional
        The fitted grid, for the footprint.
    title : str, optional
    cloud : (N, 3) float, optional
        A scanned point cloud, shown in a third panel (at most 20 000 points, evenly picked).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import LightSource
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    nets, cells, levels = _surface_arrays(surface)
    rows, cols = surface.grid_shape
    valid = None
    if grid is not None:
        valid = np.asarray(grid.valid)
        if valid.shape != (rows, cols):
            raise SurfaceIOError(f"{path}: grid shape {valid.shape} does not match the surface's {(rows, cols)}")

    panels = 2 if cloud is None else 3
    fig = Figure(figsize=(6.5 * panels, 6), dpi=100)
    FigureCanvasAgg(fig)
    mosaic = fig.add_subplot(1, panels, 1)
    if valid is not None:
        mosaic.imshow(
            valid, origin="lower", cmap="Greys", vmin=0, vmax=3, extent=(-0.5, cols - 0.5, -0.5, rows - 0.5),
            interpolation="nearest", aspect="auto",
        )  # fmt: skip
    top = int(levels.max()) if len(levels) else 0
    cmap = _level_colours(top)
    r0, r1, c0, c1 = cells.T.astype(np.float64)
    quads = np.stack([np.stack(corner, axis=1) for corner in ((c0, r0), (c1, r0), (c1, r1), (c0, r1))], axis=1)
    mosaic.add_collection(
        PolyCollection(
            quads,  # type: ignore[arg-type]  # matplotlib's stubs miss an (N, 4, 2) array of polygons
            facecolors=cmap[levels], edgecolors="black", alpha=0.55,
            linewidths=float(np.clip(20.0 / np.sqrt(len(cells)), 0.1, 0.6)),
        )  # fmt: skip
    )
    mosaic.set_xlim(-0.5, (cols if surface.periodic else cols - 1) + 0.5)
    mosaic.set_ylim(-0.5, rows - 0.5)
    mosaic.set_xlabel("grid column (turntable angle, v)")
    mosaic.set_ylabel("grid row (height, u)")
    counts = np.bincount(levels, minlength=top + 1)
    mosaic.legend(
        handles=[Patch(facecolor=cmap[k], edgecolor="black", label=f"level {k}: {counts[k]}") for k in range(top + 1)],
        loc="upper right", fontsize=8, framealpha=0.85,
    )  # fmt: skip
    mosaic.set_title(f"control mosaic: {len(cells)} patches")

    shaded = fig.add_subplot(1, panels, 2, projection="3d")
    step = max(1.0, max(rows, cols) / PREVIEW_LATTICE)
    vertices, triangles = surface.tessellate(step=step, valid=valid)
    if len(triangles):
        rotation, elev, azim = _preview_view(nets)
        x, y, z = ((vertices - vertices.mean(axis=0)) @ rotation.T).T
        shaded.plot_trisurf(
            x, y, z, triangles=triangles, color="#b0c4de", shade=True, lightsource=LightSource(azdeg=315, altdeg=35),
            linewidth=0, antialiased=False,
        )  # fmt: skip
        span = np.ptp(np.stack([x, y, z]), axis=1)
        shaded.set_box_aspect(np.maximum(span, 1e-3 * span.max()))
        shaded.view_init(elev=elev, azim=azim)
    else:
        shaded.text2D(0.5, 0.5, "no triangles over the data", ha="center", transform=shaded.transAxes)
    for axis in "xyz":
        getattr(shaded, f"set_{axis}label")(surface.units)
    shaded.set_title("shaded surface (grid rows upwards)")
    if cloud is not None:
        points = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
        points = points[:: max(1, len(points) // PREVIEW_CLOUD_POINTS)]
        view = fig.add_subplot(1, panels, 3, projection="3d")
        if len(points):
            rotation, elev, azim = _preview_view(nets)
            x, y, z = ((points - points.mean(axis=0)) @ rotation.T).T
            view.scatter(x, y, z, s=0.3, c=z, cmap="viridis", depthshade=False)
            span = np.ptp(np.stack([x, y, z]), axis=1)
            view.set_box_aspect(np.maximum(span, 1e-3 * span.max()))
            view.view_init(elev=elev, azim=azim)
        view.set_title(f"scanned cloud: {len(np.asarray(cloud).reshape(-1, 3))} points")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_write(path) as fh:
        fig.savefig(fh, format="png")


def _preview_view(nets: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Rotation putting the grid's row direction (height) up, and a camera facing the front.

    Returns
    -------
    rotation : (3, 3) float
        Maps the mean row direction (``u``, from the control nets) onto ``+z``.
    elev, azim : float
        matplotlib view angles (degrees): looking at the mean front normal ``S_v x S_u`` (the OBJ
        front) when the surface is open enough to have one, else a default three-quarter view.
    """
    su = (nets[:, 3] - nets[:, 0]).mean(axis=1)  # (P, 3): along rows
    sv = (nets[:, :, 3] - nets[:, :, 0]).mean(axis=1)  # along columns
    up = su.sum(axis=0)
    norm = np.linalg.norm(up)
    rotation = np.eye(3) if norm == 0 else _rotation_onto(up / norm, np.array([0.0, 0.0, 1.0]))
    front = np.cross(sv, su)
    total = front.sum(axis=0)
    if np.linalg.norm(total) < 0.3 * np.linalg.norm(front, axis=1).sum():
        return rotation, 20.0, -60.0
    d = rotation @ (total / np.linalg.norm(total))
    elev = float(np.clip(np.degrees(np.arcsin(np.clip(d[2], -1, 1))) + 20.0, -60.0, 60.0))
    return rotation, elev, float(np.degrees(np.arctan2(d[1], d[0])))


def _rotation_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation taking unit vector ``a`` onto unit vector ``b`` (Rodrigues)."""
    v, c = np.cross(a, b), float(np.dot(a, b))
    if c < -1 + 1e-12:  # opposite: half a turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def _level_colours(top: int) -> np.ndarray:
    """``(top + 1, 4)`` RGBA: one distinct colour per subdivision level."""
    from matplotlib import colormaps

    return colormaps["viridis"](np.linspace(0.0, 0.9, top + 1))


def _surface_arrays(surface: SurfaceLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nets = np.asarray(surface.control_nets, dtype=np.float64)
    cells = np.asarray(surface.cells, dtype=np.int64)
    levels = np.asarray(surface.levels, dtype=np.int64)
    if nets.ndim != 4 or nets.shape[1:] != (4, 4, 3) or cells.shape != (len(nets), 4) or levels.shape != (len(nets),):
        raise SurfaceIOError(
            "expected control nets (P, 4, 4, 3), cells (P, 4), levels (P,); "
            f"got {nets.shape}, {cells.shape}, {levels.shape}"
        )
    if not np.isfinite(nets).all():
        raise SurfaceIOError("the surface has non-finite control points")
    return nets, cells, levels
