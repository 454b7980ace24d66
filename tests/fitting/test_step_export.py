"""STEP export: files written by fitting.step_export and read back with OCCT's own STEP reader.

The nets come from real fits (the built-in sphere, with and without poles, and a crop of the real
Cyberware bunny range grid); the read-back faces are evaluated by OCCT and compared with our own
Bezier evaluation (fitting.surface.evaluate_nets), an independent implementation of eq 1.
"""

from __future__ import annotations

import builtins
import importlib.util
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from lasersurf.fitting import Grid, fit, synthetic
from lasersurf.fitting.grid_io import read_grid
from lasersurf.fitting.step_export import (
    MISSING_OCP,
    StepExportError,
    default_tolerance,
    evaluate_face,
    face_parameter_bounds,
    read_step,
    write_step,
)
from lasersurf.fitting.surface import evaluate_nets

BUNNY = Path(__file__).resolve().parents[1] / "data" / "stanford-bunny-range" / "bun000.ply"
STAMP = datetime(2024, 1, 2, 3, 4, 5, tzinfo=timezone.utc)
#: Parameters sampled on every face: a 5 x 5 lattice including the boundary.
U, V = (a.ravel() for a in np.meshgrid(np.linspace(0.0, 1.0, 5), np.linspace(0.0, 1.0, 5), indexing="ij"))

requires_ocp = pytest.mark.skipif(
    importlib.util.find_spec("OCP") is None, reason="needs the optional extra 'cad' (make test installs it)"
)


def outward(nets: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Nets of a surface around ``centre`` with ``Q_u x Q_v`` pointing away from it (u reversed if needed)."""
    n = len(nets)
    q, qu, qv = evaluate_nets(nets, np.full(n, 0.5), np.full(n, 0.5), order=1)
    side = np.einsum("nk,nk->n", np.cross(qu, qv), q - centre)
    assert (np.abs(side) > 0).all()
    assert (side > 0).all() or (side < 0).all(), "the fit's patches are not consistently oriented"
    return nets if side[0] > 0 else np.ascontiguousarray(nets[:, ::-1])


def open_boundary_edges(cells: np.ndarray, grid_shape: tuple[int, int], periodic: bool) -> int:
    """Patch sides on the grid's outer border: the surface's boundary when the patches tile the grid."""
    rows, cols = grid_shape
    r0, r1, c0, c1 = cells.T
    count = int((r0 == 0).sum() + (r1 == rows - 1).sum())
    if not periodic:
        count += int((c0 == 0).sum() + (c1 == cols - 1).sum())
    return count


def region_borders(cells: np.ndarray, owner: np.ndarray, regions: np.ndarray) -> tuple[int, int]:
    """Free patch sides and connected pieces of an open surface whose regions are separate sheets.

    Each patch side is cut at the corners of its region's patches lying on its line (as OCCT's
    sewing cuts a coarse edge against the finer neighbours it sews with); a piece is free when no
    patch of the same region owns the grid cells across it. Pieces: 4-connected components of each
    region's cells.
    """
    from scipy.ndimage import label

    rows, cols = owner.shape
    region_of = np.where(owner >= 0, regions[np.maximum(owner, 0)], -1)
    lines: dict[tuple[int, str, int], set[int]] = {}  # the corners on each grid line, per region
    for (r0, r1, c0, c1), k in zip(cells.tolist(), regions.tolist()):
        for r in (r0, r1):
            lines.setdefault((k, "row", r), set()).update((c0, c1))
        for c in (c0, c1):
            lines.setdefault((k, "col", c), set()).update((r0, r1))
    free = 0
    for (r0, r1, c0, c1), k in zip(cells.tolist(), regions.tolist()):
        for kind, at, across, lo, hi in (("row", r0, r0 - 1, c0, c1), ("row", r1, r1, c0, c1),
                                         ("col", c0, c0 - 1, r0, r1), ("col", c1, c1, r0, r1)):
            cuts = sorted({lo, hi} | {x for x in lines[(k, kind, at)] if lo < x < hi})
            for a, b in zip(cuts[:-1], cuts[1:]):
                if kind == "row":
                    mine = 0 <= across < rows and (region_of[across, a:b] == k).any()
                else:
                    mine = 0 <= across < cols and (region_of[a:b, across] == k).any()
                free += not mine
    pieces = sum(label(region_of == k)[1] for k in np.unique(regions))
    return free, pieces


def t_junctions(cells: np.ndarray) -> int:
    """Patch corners lying inside another patch's side (a coarse side against finer neighbours)."""
    corners = {(int(r), int(c)) for r0, r1, c0, c1 in cells for r in (r0, r1) for c in (c0, c1)}
    count = 0
    for r0, r1, c0, c1 in cells:
        count += sum((r, c) in corners for r in (r0, r1) for c in range(c0 + 1, c1))
        count += sum((r, c) in corners for c in (c0, c1) for r in range(r0 + 1, r1))
    return count


def match_faces(faces: list, nets: np.ndarray) -> np.ndarray:
    """The patch each read-back face is, by the centre points (OCCT's and ours); one-to-one."""
    n = len(nets)
    ours = evaluate_nets(nets, np.full(n, 0.5), np.full(n, 0.5))[0]
    theirs = np.array([evaluate_face(face, [0.5], [0.5])[0][0] for face in faces])
    dist, patch = cKDTree(ours).query(theirs)
    assert len(set(patch.tolist())) == n, "two read-back faces match the same patch"
    return patch


def check_read_back(path: Path, nets: np.ndarray) -> dict:
    """Read ``path`` with OCCT and compare every face with its patch; return measured figures."""
    contents = read_step(path)
    assert len(contents.faces) == len(nets)
    patch = match_faces(contents.faces, nets)
    scale = np.linalg.norm(np.ptp(nets.reshape(-1, 3), axis=0))
    worst = 0.0
    agree = disagree = 0
    for face, p in zip(contents.faces, patch):
        assert face_parameter_bounds(face) == pytest.approx((0.0, 1.0, 0.0, 1.0), abs=1e-12)
        points, normals = evaluate_face(face, U, V)
        q, qu, qv = evaluate_nets(np.repeat(nets[p][None], len(U), axis=0), U, V, order=1)
        worst = max(worst, float(np.linalg.norm(points - q, axis=1).max()))
        cross = np.cross(qu, qv)
        size = np.linalg.norm(cross, axis=1)
        ok = size > 1e-9 * size.max()  # skip collapsed corners (poles), where the normal is undefined
        dots = np.einsum("nk,nk->n", normals[ok], cross[ok] / size[ok, None])
        agree += int((dots > 0.99).sum())
        disagree += int((dots <= 0.99).sum())
    return {"contents": contents, "relative_error": worst / scale, "agree": agree, "disagree": disagree}


@pytest.fixture(scope="module")
def sphere():
    # a fit with T-junctions (levels side by side) that tiles its whole (periodic) grid
    surface = fit(synthetic.vase(rows=69, cols=120), threshold=0.01).surface
    return surface, outward(surface.control_nets, np.array([0.0, 0.0, 50.0]))


@pytest.fixture(scope="module")
def sphere_file(sphere, tmp_path_factory):
    surface, nets = sphere
    path = tmp_path_factory.mktemp("step") / "sphere.step"
    return write_step(nets, path, timestamp=STAMP), nets, surface


@pytest.fixture(scope="module")
def bunny_crop():
    """A 96 x 128 window of the real bunny range grid (metres), fitted at 0.5 mm."""
    grid = read_grid(BUNNY)
    window = Grid(np.ascontiguousarray(grid.points[120:216, 160:288]), units=grid.units)
    return fit(window, threshold=0.0005, cuts=False, bridge=10**6).surface


@requires_ocp
def test_sphere_faces_match_the_patches(sphere_file):
    summary, nets, surface = sphere_file
    assert summary.faces == len(nets) == surface.patch_count and summary.dropped_faces == 0
    measured = check_read_back(summary.path, nets)
    # Measured: ~2e-13 of the size (OCCT writes 13 significant digits); the target is 1e-6.
    assert measured["relative_error"] <= 1e-6
    assert measured["disagree"] == 0 and measured["agree"] == len(nets) * len(U)


@requires_ocp
def test_sphere_normals_point_outward_in_the_file(sphere_file):
    summary, nets, _ = sphere_file
    contents = read_step(summary.path)
    for face in contents.faces:
        points, normals = evaluate_face(face, U, V)
        assert (np.einsum("nk,nk->n", points, normals) > 0).all()  # the sphere is centred on the origin


@requires_ocp
def test_sphere_sews_across_t_junctions_into_one_shell(sphere_file):
    summary, nets, surface = sphere_file
    assert t_junctions(surface.cells) > 0  # the fit has T-junctions: levels 1..3 side by side
    # Every seam closes, across the periodic wrap and the T-junctions: the free edges are exactly the
    # patch sides on the bottom and top rows of the grid (27 here); no edge is shared by three faces.
    assert summary.free_edges == open_boundary_edges(surface.cells, surface.grid_shape, surface.periodic)
    assert summary.shells == 1 and summary.closed_shells == 0 and summary.multiple_edges == 0
    assert read_step(summary.path).shells == 1
    assert "OPEN_SHELL" in summary.path.read_text()


@requires_ocp
def test_closed_sphere_with_poles_is_a_closed_valid_shell(tmp_path):
    from OCP.BRepCheck import BRepCheck_Analyzer

    surface = fit(synthetic.builtin("sphere", poles=True), threshold=0.05, stencil="paper").surface
    nets = outward(surface.control_nets, np.zeros(3))
    summary = write_step(nets, tmp_path / "closed.step")
    assert summary.free_edges == 0 and summary.shells == 1 and summary.closed_shells == 1
    text = summary.path.read_text()
    assert "CLOSED_SHELL" in text and "OPEN_SHELL" not in text
    measured = check_read_back(summary.path, nets)
    assert measured["relative_error"] <= 1e-6 and measured["disagree"] == 0
    assert BRepCheck_Analyzer(measured["contents"].shape).IsValid()


@requires_ocp
def test_bunny_range_grid_in_metres(bunny_crop, tmp_path):
    surface = bunny_crop
    assert surface.units == "m" and t_junctions(surface.cells) > 0
    nets = surface.control_nets  # a range grid faces the scanner: consistently oriented, whatever the side
    summary = write_step(nets, tmp_path / "bunny.step", units="m")
    assert summary.units == "m" and summary.faces == surface.patch_count
    assert "SI_UNIT($,.METRE.)" in summary.path.read_text()
    measured = check_read_back(summary.path, nets)
    assert measured["contents"].units == "m"
    assert measured["relative_error"] <= 1e-6 and measured["disagree"] == 0
    # trimmed to the data: one shell per connected piece of the covered cells, no edge shared thrice
    from scipy.ndimage import label

    assert summary.shells == label(surface.owner >= 0)[1] and summary.multiple_edges == 0


@requires_ocp
def test_metres_read_as_millimetres_by_occt(sphere, tmp_path):
    """OCCT's reader converts by the unit the file declares: coordinates x1000 in mm."""
    _, nets = sphere
    metres = nets / 1000.0
    summary = write_step(metres, tmp_path / "m.step", units="m")
    face = read_step(summary.path, units="mm").faces[0]
    face_m = read_step(summary.path).faces[0]
    points_mm, _ = evaluate_face(face, U, V)
    points_m, _ = evaluate_face(face_m, U, V)
    assert np.allclose(points_mm, 1000.0 * points_m, rtol=1e-12, atol=1e-12 * np.abs(points_mm).max())
    assert "SI_UNIT(.MILLI.,.METRE.)" in write_step(nets, tmp_path / "mm.step").path.read_text()


@requires_ocp
def test_disconnected_pieces_are_separate_shells_of_one_part(sphere, tmp_path):
    _, nets = sphere
    both = np.concatenate([nets, nets + np.array([300.0, 0.0, 0.0])])
    summary = write_step(both, tmp_path / "two.step", name="two spheres")
    surface = sphere[0]
    assert summary.shells == 2
    assert summary.free_edges == 2 * open_boundary_edges(surface.cells, surface.grid_shape, surface.periodic)
    text = summary.path.read_text()
    assert text.count("PRODUCT('two spheres'") == 1 and text.count("SHELL_BASED_SURFACE_MODEL") == 2
    contents = read_step(summary.path)
    assert contents.shells == 2 and len(contents.faces) == 2 * len(nets)


@requires_ocp
def test_a_collapsed_patch_is_dropped_and_counted(sphere, tmp_path):
    _, nets = sphere
    nets = nets.copy()
    nets[3] = nets[3, 0, 0]  # all 16 control points on one point: a zero-area face
    summary = write_step(nets, tmp_path / "x.step")
    assert summary.faces == len(nets) - 1 and summary.dropped_faces == 1
    assert len(read_step(summary.path).faces) == summary.faces


@requires_ocp
def test_same_input_same_bytes(sphere, tmp_path):
    _, nets = sphere
    a = write_step(nets, tmp_path / "a.step", timestamp=STAMP).path.read_bytes()
    b = write_step(nets, tmp_path / "b.step", timestamp=STAMP).path.read_bytes()
    assert a.replace(b"a.step", b"b.step") == b
    assert b"2024-01-02T03:04:05" in a and b"'lasersurf'" in a


def test_default_tolerance_is_relative_to_the_size(sphere):
    _, nets = sphere
    diagonal = np.sqrt(sum(np.ptp(nets[..., k]) ** 2 for k in range(3)))
    assert default_tolerance(nets) == pytest.approx(1e-6 * diagonal, rel=1e-12)
    assert default_tolerance(nets / 1000.0) == pytest.approx(default_tolerance(nets) / 1000.0, rel=1e-12)


@pytest.mark.parametrize("units", ["inch", "cm", "MM", ""])
def test_other_units_are_refused(sphere, tmp_path, units):
    _, nets = sphere
    with pytest.raises(StepExportError, match=r"STEP export supports units 'mm' or 'm', got"):
        write_step(nets, tmp_path / "x.step", units=units)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("nets", "message"),
    [
        (np.zeros((0, 4, 4, 3)), r"shape \(P, 4, 4, 3\) with P >= 1, got \(0, 4, 4, 3\)"),
        (np.zeros((2, 4, 3, 3)), r"shape \(P, 4, 4, 3\)"),
        (np.full((1, 4, 4, 3), np.nan), r"1 of 1 control nets have NaN"),
        (np.zeros((1, 4, 4, 3)), r"every control point is the same point"),
    ],
)
def test_bad_nets_are_refused_and_the_old_file_is_kept(tmp_path, nets, message):
    path = tmp_path / "surface.step"
    path.write_text("previous")
    with pytest.raises(StepExportError, match=message):
        write_step(nets, path)
    assert path.read_text() == "previous" and list(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize("tolerance", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_tolerance_is_refused(sphere, tmp_path, tolerance):
    _, nets = sphere
    with pytest.raises(StepExportError, match="tolerance must be a positive length in mm"):
        write_step(nets, tmp_path / "x.step", tolerance=tolerance)


def test_missing_folder_is_one_line(sphere, tmp_path):
    _, nets = sphere
    with pytest.raises(StepExportError, match="does not exist") as info:
        write_step(nets, tmp_path / "nowhere" / "x.step")
    assert "\n" not in str(info.value)


@requires_ocp
def test_no_temporary_file_is_left(sphere_file):
    summary, _, _ = sphere_file
    assert [p.name for p in summary.path.parent.iterdir()] == ["sphere.step"]
    assert summary.size == summary.path.stat().st_size


def test_missing_ocp_gives_the_one_line_message(sphere, tmp_path, monkeypatch):
    _, nets = sphere
    real_import = builtins.__import__

    def no_ocp(name, *args, **kwargs):
        if name == "OCP" or name.startswith("OCP."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ocp)
    for call in (lambda: write_step(nets, tmp_path / "x.step"), lambda: read_step(tmp_path / "x.step")):
        with pytest.raises(StepExportError) as info:
            call()
        assert str(info.value) == MISSING_OCP
        assert str(info.value) == "STEP export needs the optional extra 'cad': pip install 'lasersurf[cad]'"
    assert list(tmp_path.iterdir()) == []


def test_importing_fitting_does_not_import_ocp():
    code = "import sys, lasersurf.fitting, lasersurf.fitting.step_export; print('OCP' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@requires_ocp
def test_occt_prints_nothing(sphere, tmp_path, capfd):
    _, nets = sphere
    write_step(nets, tmp_path / "x.step")
    read_step(tmp_path / "x.step")
    out, err = capfd.readouterr()
    assert out == "" and err == ""


@pytest.mark.slow
@requires_ocp
def test_whole_bunny_range_grid(tmp_path):
    """The whole fit of bun000.ply at 0.5 mm (2427 patches in 4 regions, about 5 s to write and 5 s to read on 2 cores)."""
    surface = fit(read_grid(BUNNY), threshold=0.0005).surface
    assert len(np.unique(surface.regions)) > 1 and t_junctions(surface.cells) > 0
    summary = write_step(surface.control_nets, tmp_path / "bunny.step", units="m")
    assert summary.faces == surface.patch_count > 2000
    measured = check_read_back(summary.path, surface.control_nets)
    assert measured["relative_error"] <= 1e-6 and measured["disagree"] == 0
    # the fit's regions are separate sheets (fitted apart, across its cuts): each connected piece of a region's
    # patches is one shell, and the free edges are the region's border sides (measured: 1721 in 4 shells)
    free, pieces = region_borders(surface.cells, surface.owner, surface.regions)
    assert summary.shells == pieces and summary.multiple_edges == 0
    assert summary.free_edges == free
