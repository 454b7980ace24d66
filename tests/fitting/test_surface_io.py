"""Surface writers: JSON round trip, OBJ free-form order (parsed back and evaluated), meshes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lasersurf.fitting import fit
from lasersurf.fitting.surface import BezierSurface
from lasersurf.fitting.surface_io import (
    SurfaceIOError,
    read_surface_json,
    vertex_normals,
    write_mesh,
    write_surface_json,
    write_surface_obj,
)
from lasersurf.fitting.synthetic import sphere

# 9 x 9 open grid: three level-0 patches of 4 x 4 cells and four level-1 patches of 2 x 2
CELLS = np.array(
    [[0, 4, 0, 4], [0, 4, 4, 8], [4, 8, 0, 4], [4, 6, 4, 6], [4, 6, 6, 8], [6, 8, 4, 6], [6, 8, 6, 8]], dtype=np.int64
)
LEVELS = np.array([0, 0, 0, 1, 1, 1, 1])


def cubic(r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """An asymmetric bicubic polynomial surface over grid indices: (c, r, f(r, c))."""
    f = 0.01 * (r**3 - 2 * r**2 * c + 0.5 * c**3 + r * c) + 0.3 * r
    return np.stack([c * 1.0, r * 1.0, f], axis=-1)


def exact_nets(cells: np.ndarray) -> np.ndarray:
    """Bezier control nets reproducing :func:`cubic` exactly on each cell (interpolation at 0, 1/3, 2/3, 1)."""
    t = np.linspace(0.0, 1.0, 4)
    s = 1 - t
    basis = np.stack([s**3, 3 * t * s**2, 3 * t**2 * s, t**3], axis=1)  # basis[i, k] = B_k(t_i)
    inv = np.linalg.inv(basis)
    nets = []
    for r0, r1, c0, c1 in cells:
        rr, cc = np.meshgrid(r0 + t * (r1 - r0), c0 + t * (c1 - c0), indexing="ij")
        samples = cubic(rr, cc)  # (4, 4, 3): [u sample, v sample]
        nets.append(np.einsum("ai,ijk,bj->abk", inv, samples, inv))
    return np.array(nets)


@pytest.fixture(scope="module")
def cubic_surface() -> BezierSurface:
    return BezierSurface(exact_nets(CELLS), CELLS, LEVELS, grid_shape=(9, 9), periodic=False, units="mm")


@pytest.fixture(scope="module")
def sphere_fit():
    grid = sphere(rows=13, cols=24, radius=20.0, holes=0.1, rng=2)
    return grid, fit(grid, threshold=0.02)


def test_cubic_fixture_is_exact(cubic_surface: BezierSurface) -> None:
    rng = np.random.default_rng(0)
    r, c = rng.uniform(0, 8, 200), rng.uniform(0, 8, 200)
    np.testing.assert_allclose(cubic_surface(r, c), cubic(r, c), atol=1e-12)


# -- JSON --------------------------------------------------------------------------------------


def test_json_round_trip_is_exact(tmp_path: Path, sphere_fit) -> None:
    _, result = sphere_fit
    surface = result.surface
    path = tmp_path / "surface.json"
    write_surface_json(surface, path, extra={"threshold": np.float64(0.02), "levels": np.arange(3), "name": "s"})
    doc = read_surface_json(path)
    assert doc["format"] == "lasersurf.bezier_surface" and doc["version"] == 2
    np.testing.assert_array_equal(doc["control_nets"], surface.control_nets)
    np.testing.assert_array_equal(doc["cells"], surface.cells)
    np.testing.assert_array_equal(doc["levels"], surface.levels)
    np.testing.assert_array_equal(doc["regions"], surface.regions)
    np.testing.assert_array_equal(doc["orientation"], surface.orientation)
    assert doc["grid_shape"] == surface.grid_shape and doc["periodic"] is True and doc["units"] == "mm"
    assert doc["extra"] == {"threshold": 0.02, "levels": [0, 1, 2], "name": "s"}
    fields = ("control_nets", "cells", "levels", "grid_shape", "periodic", "units", "regions", "orientation")
    rebuilt = BezierSurface(**{k: doc[k] for k in fields})
    rr, cc = np.meshgrid(np.linspace(0, 12, 25), np.linspace(0, 24, 49), indexing="ij")
    np.testing.assert_array_equal(rebuilt(rr.ravel(), cc.ravel()), surface(rr.ravel(), cc.ravel()))
    # the layout is the documented one: control_net[a][b], a along rows
    raw = json.loads(path.read_text())
    assert raw["patches"][5]["control_net"][1][2] == surface.control_nets[5, 1, 2].tolist()
    assert raw["patches"][5]["cell"] == surface.cells[5].tolist()
    assert [p.name for p in tmp_path.iterdir()] == ["surface.json"]


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda d: d.update(format="other"), "expected format 'lasersurf.bezier_surface', got 'other'"),
        (lambda d: d.update(version=1), "expected version 2, got 1"),
        (lambda d: d["patches"][0].update(orientation=0), "orientation must be 1 or -1"),
        (lambda d: d["patches"][0].pop("region"), "malformed patches"),
        (lambda d: d.pop("grid_shape"), "missing field"),
        (lambda d: d.update(degree=[2, 3]), "expected degree"),
        (lambda d: d["patches"][0].pop("cell"), "malformed patches"),
        (lambda d: d["patches"][0].update(control_net=[[1, 2, 3]]), "malformed patches"),
        (lambda d: d.update(periodic="yes"), "'periodic' must be true/false"),
    ],
)
def test_json_malformed(tmp_path: Path, cubic_surface: BezierSurface, edit, match: str) -> None:
    path = tmp_path / "s.json"
    write_surface_json(cubic_surface, path)
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(SurfaceIOError, match=match):
        read_surface_json(path)


def test_json_unreadable(tmp_path: Path) -> None:
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(SurfaceIOError, match="not a readable JSON"):
        read_surface_json(tmp_path / "bad.json")
    with pytest.raises(SurfaceIOError, match="not a readable JSON"):
        read_surface_json(tmp_path / "absent.json")


class BrokenSurface:
    """A surface-like object with a NaN control point (the real class would accept it too)."""

    def __init__(self, surface: BezierSurface) -> None:
        nets = surface.control_nets.copy()
        nets[2, 1, 1, 0] = np.nan
        self.control_nets, self.cells, self.levels = nets, surface.cells, surface.levels
        self.grid_shape, self.periodic, self.units = surface.grid_shape, surface.periodic, surface.units
        self.regions, self.orientation = surface.regions, surface.orientation


def test_non_finite_surface_is_refused_and_old_file_kept(tmp_path: Path, cubic_surface: BezierSurface) -> None:
    for name, write in (("s.json", write_surface_json), ("s.obj", write_surface_obj)):
        path = tmp_path / name
        write(cubic_surface, path)
        before = path.read_bytes()
        with pytest.raises(SurfaceIOError, match="non-finite control points"):
            write(BrokenSurface(cubic_surface), path)
        assert path.read_bytes() == before
    with pytest.raises(SurfaceIOError, match="not JSON serialisable"):
        write_surface_json(cubic_surface, tmp_path / "x.json", extra={"f": object()})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json", "s.obj"]


# -- OBJ free-form -----------------------------------------------------------------------------


def parse_obj_surfaces(path: Path) -> tuple[np.ndarray, list[list[int]]]:
    """A small reader of the OBJ spec's free-form subset: vertices and each Bezier surf's refs."""
    vertices, surfaces = [], []
    state: dict = {}
    lines = path.read_text().splitlines()
    for line in lines:
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        key, args = words[0], words[1:]
        if key == "v":
            vertices.append([float(a) for a in args])
        elif key == "cstype":
            state["cstype"] = args
        elif key == "deg":
            state["deg"] = args
        elif key == "surf":
            assert state == {"cstype": ["bezier"], "deg": ["3", "3"]}
            assert [float(a) for a in args[:4]] == [0.0, 1.0, 0.0, 1.0]
            surfaces.append([int(a) - 1 for a in args[4:]])
            state["parm"] = []
        elif key == "parm":
            state["parm"].append(args)
        elif key == "end":
            assert state.pop("parm") == [["u", "0.0", "1.0"], ["v", "0.0", "1.0"]]
            state = {}
        else:
            assert key in ("o", "g"), key
    return np.array(vertices), surfaces


def bernstein(t: np.ndarray) -> np.ndarray:
    s = 1 - t
    return np.stack([s**3, 3 * t * s**2, 3 * t**2 * s, t**3], axis=-1)


def obj_evaluate(points: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """OBJ spec: S(s, t) = sum_i sum_j B_i(s) B_j(t) P[i + 4 j], u (s) varying fastest."""
    grid = points.reshape(4, 4, 3)  # grid[j, i] = P[i + 4 j]
    return np.einsum("ni,nj,jik->nk", bernstein(s), bernstein(t), grid)


def flipped(surface: BezierSurface) -> BezierSurface:
    """The same patches with the other side out (every other patch: per-patch orientation)."""
    return BezierSurface(
        surface.control_nets, surface.cells, surface.levels, surface.grid_shape, surface.periodic, surface.units,
        regions=surface.regions, orientation=np.where(np.arange(surface.patch_count) % 2 == 0, -1, 1) * surface.orientation,
    )


@pytest.mark.parametrize("which", ["cubic", "cubic flipped", "sphere"])
def test_obj_parsed_back_evaluates_to_the_surface(tmp_path: Path, cubic_surface, sphere_fit, which: str) -> None:
    surface = {"cubic": cubic_surface, "cubic flipped": flipped(cubic_surface), "sphere": sphere_fit[1].surface}[which]
    path = tmp_path / "surface.obj"
    write_surface_obj(surface, path)
    vertices, surfaces = parse_obj_surfaces(path)
    assert len(surfaces) == surface.patch_count and all(len(refs) == 16 for refs in surfaces)
    assert len(vertices) < 16 * surface.patch_count, "shared control points are written once"
    rng = np.random.default_rng(1)
    s, t = rng.uniform(0, 1, 50), rng.uniform(0, 1, 50)
    # orientation 1: OBJ u runs along grid columns (our v), OBJ v along grid rows (our u); -1: swapped
    for k, refs in enumerate(surfaces):
        ours = (t, s) if surface.orientation[k] == 1 else (s, t)
        got = obj_evaluate(vertices[refs], s, t)
        want = surface.evaluate(np.full(50, k), *ours)[0]
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # the check is sensitive to the order: reading the refs transposed gives another surface
    ours = (t, s) if surface.orientation[0] == 1 else (s, t)
    transposed = vertices[surfaces[0]].reshape(4, 4, 3).transpose(1, 0, 2).reshape(16, 3)
    assert np.abs(obj_evaluate(transposed, s, t) - surface.evaluate(np.zeros(50, int), *ours)[0]).max() > 1e-3


@pytest.mark.parametrize("flip", [False, True])
def test_obj_front_is_the_surface_orientation(tmp_path: Path, cubic_surface: BezierSurface, flip: bool) -> None:
    surface = flipped(cubic_surface) if flip else cubic_surface
    write_surface_obj(surface, tmp_path / "s.obj")
    vertices, surfaces = parse_obj_surfaces(tmp_path / "s.obj")
    h, half = 1e-6, np.array([0.5])
    for k, refs in enumerate(surfaces):
        p = vertices[refs]
        du = (obj_evaluate(p, half + h, half) - obj_evaluate(p, half - h, half))[0]
        dv = (obj_evaluate(p, half, half + h) - obj_evaluate(p, half, half - h))[0]
        _, qu, qv = surface.evaluate(np.array([k]), half, half, order=1)
        outward = surface.orientation[k] * np.cross(qv[0], qu[0])
        assert np.dot(np.cross(du, dv), outward) > 0


def test_obj_front_faces_out_of_a_turntable_object(tmp_path: Path, sphere_fit) -> None:
    surface = sphere_fit[1].surface
    path = tmp_path / "surface.obj"
    write_surface_obj(surface, path)
    vertices, surfaces = parse_obj_surfaces(path)
    h = 1e-6
    half = np.array([0.5])
    for refs in surfaces:
        p = vertices[refs]
        centre = obj_evaluate(p, half, half)[0]
        du = (obj_evaluate(p, half + h, half) - obj_evaluate(p, half - h, half))[0]
        dv = (obj_evaluate(p, half, half + h) - obj_evaluate(p, half, half - h))[0]
        assert np.dot(np.cross(du, dv), centre) > 0, "OBJ front (u right, v up) must face outwards"


# -- meshes ------------------------------------------------------------------------------------


def test_vertex_normals_follow_the_winding() -> None:
    v = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]])
    t = np.array([[0, 1, 2], [0, 2, 3]])
    n = vertex_normals(v, t)
    np.testing.assert_allclose(n[:4], [[0, 0, 1]] * 4)
    np.testing.assert_array_equal(n[4], [0, 0, 0])
    np.testing.assert_allclose(vertex_normals(v, t[:, ::-1])[:4], [[0, 0, -1]] * 4)


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".obj"])
def test_open3d_reads_meshes_back(tmp_path: Path, sphere_fit, suffix: str) -> None:
    import open3d as o3d

    grid, result = sphere_fit
    vertices, triangles = result.surface.tessellate(step=1.0)
    path = tmp_path / f"mesh{suffix}"
    write_mesh(vertices, triangles, path)
    mesh = o3d.io.read_triangle_mesh(str(path))
    got_v, got_t = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    assert len(got_t) == len(triangles)
    # same triangles with the same corners, in the same order
    np.testing.assert_allclose(got_v[got_t], vertices[triangles], atol=1e-5)
    if suffix == ".stl":  # STL stores each triangle's corners, no shared vertices
        assert len(got_v) <= 3 * len(triangles)
        return
    assert len(got_v) == len(vertices)
    assert mesh.has_vertex_normals()
    normals = np.asarray(mesh.vertex_normals)[got_t]
    np.testing.assert_allclose(normals, vertex_normals(vertices, triangles)[triangles], atol=1e-6)
    if suffix == ".ply":
        np.testing.assert_array_equal(got_t, triangles)


def test_binary_ply_mesh_header(tmp_path: Path, cubic_surface: BezierSurface) -> None:
    vertices, triangles = cubic_surface.tessellate(step=2.0)
    write_mesh(vertices, triangles, tmp_path / "m.ply")
    data = (tmp_path / "m.ply").read_bytes()
    head, body = data.split(b"end_header\n", 1)
    assert b"format binary_little_endian 1.0" in head and b"property float nx" in head
    assert len(body) == len(vertices) * 24 + len(triangles) * 13


@pytest.mark.parametrize(
    "vertices,triangles,name,match",
    [
        (np.zeros((3, 3)), np.array([[0, 1, 2]]), "m.vrml", "unsupported mesh suffix '.vrml'"),
        (np.zeros((3, 2)), np.array([[0, 1, 2]]), "m.ply", r"vertices must have shape \(V, 3\)"),
        (np.zeros((3, 3)), np.array([[0.0, 1, 2]]), "m.ply", "triangles must be integers"),
        (np.zeros((3, 3)), np.array([[0, 1, 3]]), "m.stl", r"indices must be in 0\.\.2"),
        (np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]), "m.obj", "non-finite"),
    ],
)
def test_mesh_bad_input(tmp_path: Path, vertices, triangles, name: str, match: str) -> None:
    with pytest.raises(SurfaceIOError, match=match):
        write_mesh(vertices, triangles, tmp_path / name)
    assert list(tmp_path.iterdir()) == []
