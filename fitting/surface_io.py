"""Writers for a fitted surface: JSON control nets, OBJ free-form Bezier, triangle meshes.

All writes are atomic: a temporary file in the target's folder, renamed over it when complete.

OBJ orientation: the OBJ spec puts a surface's front on the side where its ``u`` increases to the
right and ``v`` upwards (the normal ``S_s x S_t``), and lists the ``surf`` control points with
``u`` varying fastest. The front is the outside (the surface's ``orientation``): when that is
``X_col x X_row`` the OBJ ``u`` runs along grid columns and ``v`` along grid rows
(``S(s, t) = evaluate(patch, u=t, v=s)``), otherwise the other way round
(``S(s, t) = evaluate(patch, u=s, v=t)``). The surface itself is the same either way.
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
SURFACE_VERSION = 2
MESH_SUFFIXES = (".ply", ".stl", ".obj")
MESH_FORMATS = tuple(suffix[1:] for suffix in MESH_SUFFIXES)  # the names of lasersurf fit --mesh-format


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
    def regions(self) -> np.ndarray: ...

    @property
    def grid_shape(self) -> tuple[int, int]: ...

    @property
    def periodic(self) -> bool: ...

    @property
    def units(self) -> str: ...

    @property
    def orientation(self) -> np.ndarray: ...


# -- JSON --------------------------------------------------------------------------------------


def write_surface_json(surface: SurfaceLike, path: PathLike, *, extra: dict[str, Any] | None = None) -> None:
    """Write the patches' control nets and cells as JSON.

    The document: ``{"format": "lasersurf.bezier_surface", "version": 2, "units", "periodic",
    "grid_shape": [R, C], "degree": [3, 3], "orientation": 1 | -1, "patches": [{"cell": [r0, r1,
    c0, c1], "level", "region", "control_net": 4 x 4 x [x, y, z]}, ...], "extra": {...}}``;
    ``control_net[a][b]`` has ``a`` along grid rows (u) and ``b`` along grid columns (v); the
    outward normal is ``orientation * (Q_v x Q_u)``. Only the patches over the data are stored (a
    trimmed surface need not cover its grid); patches of different regions are separate sheets.
    Floats are written exactly (shortest round-tripping repr).

    Parameters
    ----------
    surface : BezierSurface
    path : path-like
    extra : dict, optional
        JSON-serialisable additions (numpy scalars and arrays are converted), stored under "extra".
    """
    nets, cells, levels = _surface_arrays(surface)
    regions = np.asarray(surface.regions, dtype=np.int64)
    doc: dict[str, Any] = {
        "format": SURFACE_FORMAT,
        "version": SURFACE_VERSION,
        "units": str(surface.units),
        "periodic": bool(surface.periodic),
        "grid_shape": [int(n) for n in surface.grid_shape],
        "degree": [3, 3],
        "patches": [
            {"cell": cell, "level": level, "region": region, "orientation": side, "control_net": net}
            for cell, level, region, side, net in zip(
                cells.tolist(), levels.tolist(), regions.tolist(), np.asarray(surface.orientation).tolist(), nets.tolist()
            )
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
        ``orientation (P,) int64``, ``control_nets (P, 4, 4, 3) float``, ``cells (P, 4) int64``,
        ``levels (P,) int64``, ``regions (P,) int64`` and ``extra`` (dict, empty when absent): the
        BezierSurface fields plus the document's own.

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
        regions = np.array([p["region"] for p in patches], dtype=np.int64).reshape(-1)
        sides = [p["orientation"] for p in patches]
        if not all(side in (1, -1) and not isinstance(side, bool) for side in sides):
            raise ValueError("each patch's orientation must be 1 or -1")
        orientation = np.array(sides, dtype=np.int64).reshape(-1)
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
        "regions": regions,
        "orientation": orientation,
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

    with the front outside (see the module docstring).
    """
    nets, cells, levels = _surface_arrays(surface)
    along_columns = np.asarray(surface.orientation) == 1
    # OBJ u (fastest) along grid columns = the net's second index b: net[a, b] in C order is OBJ
    # order; along rows: the transposed net
    obj_nets = np.where(along_columns[:, None, None, None], nets, np.swapaxes(nets, 1, 2))
    flat = obj_nets.reshape(-1, 3)
    unique, inverse = np.unique(flat, axis=0, return_inverse=True)
    refs = inverse.reshape(len(nets), 16) + 1
    rows, cols = surface.grid_shape
    head = [
        "# lasersurf bicubic Bezier surface (fitting.surface_io)",
        f"# units {surface.units}; grid {rows} x {cols}, periodic {str(bool(surface.periodic)).lower()}; "
        f"{len(nets)} patches",
        "# OBJ u runs along grid columns and v along grid rows, or the other way round (see each "
        "patch): the front faces out",
        "o lasersurf_surface",
    ]
    body = []
    ref_text = _join_columns(refs.astype(str))
    for k, line in enumerate(ref_text):
        r0, r1, c0, c1 = cells[k]
        body.append(
            f"# patch {k}: rows {r0}-{r1}, columns {c0}-{c1}, level {levels[k]}, region {surface.regions[k]}, "
            f"OBJ u along grid {'columns' if along_columns[k] else 'rows'}\n"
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
