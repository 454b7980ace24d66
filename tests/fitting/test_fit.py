"""The seed paper's adaptive G1 Bezier fitting: counts, accuracy, continuity, stencils, bad input.

Distances are checked against the independent measure of ``conftest.py`` (eq 1 in the power
basis, a dense lattice over every patch, scipy's least squares), not against the numbers the fit
accepted its squares with.
"""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf.fitting import BezierSurface, FitParameterError, GridError, adaptive, fit, measure_continuity
from lasersurf.fitting.adaptive import ACCEPTED, FLAGGED
from lasersurf.fitting.grid import Grid
from lasersurf.fitting.grid_io import read_grid
from lasersurf.fitting.synthetic import sphere, sphere_distance, vase

BUNNY = ("stanford-bunny-range", "bun000.ply")


def leaf_samples(result, leaf: int) -> tuple[np.ndarray, np.ndarray]:
    """Grid indices of the valid samples owned by a fitted square (half-open cells)."""
    rows, cols = result.grid.shape
    r0, r1, c0, c1 = result.leaf_cells[leaf]
    rr = np.arange(r0, r1 + (r1 == rows - 1))
    cc = np.arange(c0, c1 + ((c1 == cols - 1) and not result.grid.periodic)) % cols
    r, c = np.meshgrid(rr, cc, indexing="ij")
    keep = result.fitted[r, c]
    return r[keep], c[keep]


def test_sphere_initialisation_is_24_vertices_and_18_squares():
    result = fit(sphere(), threshold=1e-9, max_depth=0)
    level0 = result.levels[0]
    assert (level0.new_points, level0.accumulated_points, level0.squares) == (24, 24, 18)
    assert result.surface.patch_count == 18


def test_one_full_subdivision_gives_84_vertices():
    result = fit(sphere(), threshold=1e-9, max_depth=1)
    assert [lv.accumulated_points for lv in result.levels] == [24, 84]
    assert [lv.new_points for lv in result.levels] == [24, 60]
    assert result.levels[1].squares == 72
    assert not result.vertices.derived.any()  # everything split: no T-junction


@pytest.mark.parametrize("threshold", [0.2, 0.05, 0.01])
def test_every_accepted_square_is_within_threshold_by_an_independent_measure(threshold, independent):
    grid = sphere(noise=0.004, rng=2)
    result = fit(grid, threshold=threshold)
    accepted = np.flatnonzero(result.status == ACCEPTED)
    assert len(accepted)
    picked = [leaf_samples(result, k) for k in accepted[:: max(1, len(accepted) // 12)]]
    rr = np.concatenate([p[0] for p in picked])
    cc = np.concatenate([p[1] for p in picked])
    measured = independent(result.control_nets, grid.points[rr, cc])
    assert measured.max() <= threshold * (1 + 1e-9)
    assert result.report()["final"]["unaccepted"] == int((result.status == FLAGGED).sum())


def test_surface_follows_the_true_sphere_between_samples():
    radius, threshold = 50.0, 0.05
    result = fit(sphere(radius=radius), threshold=threshold)
    rows, cols = result.grid.shape
    s, t = np.meshgrid(np.linspace(0, rows - 1, 240), np.linspace(0, cols, 480, endpoint=False), indexing="ij")
    dense = result.evaluate(s.ravel(), t.ravel())
    # between samples the surface may leave the sphere a little more than at the samples
    assert sphere_distance(dense, radius).max() < 2 * threshold
    assert result.report()["final"]["max_error"] <= threshold


def test_adaptive_fit_is_g1_and_crack_free_across_t_junctions():
    grid = sphere(holes=0.2, rng=3)
    result = fit(grid, threshold=0.01)
    assert result.vertices.derived.sum() > 10, "the case must contain T-junctions"
    cont = result.continuity
    assert cont.samples >= 16 * cont.edges
    assert cont.max_gap <= 1e-9 * grid.extent()
    assert cont.max_angle_deg <= 0.05


def test_continuity_measure_detects_a_crack_and_a_kink():
    result = fit(sphere(), threshold=0.05)
    surface = result.surface
    nets = surface.control_nets.copy()
    interior = np.flatnonzero((surface.cells[:, 0] > 0) & (surface.cells[:, 1] < surface.grid_shape[0] - 1))[0]
    cracked = nets.copy()
    cracked[interior, 0, :] += 0.01  # move the first-row boundary curve: a gap
    gap = measure_continuity(BezierSurface(cracked, surface.cells, surface.levels, surface.grid_shape, True))
    assert gap.max_gap > 0.009
    kinked = nets.copy()
    kinked[interior, 1, 1:3] += 0.5 * np.cross(nets[interior, 1, 1] - nets[interior, 0, 1], nets[interior, 0, 2] - nets[interior, 0, 1])
    kink = measure_continuity(BezierSurface(kinked, surface.cells, surface.levels, surface.grid_shape, True))
    assert kink.max_gap < 1e-9
    assert kink.max_angle_deg > 1.0


def corner_blocks(result):
    """Per vertex: the 2 x 2 corner blocks of its patches, as (patch, su, sv, block)."""
    nets, cells = result.control_nets, result.cells
    rows, cols = result.grid.shape
    key = {}
    for p, (r0, r1, c0, c1) in enumerate(cells):
        for (a, b, su, sv, r, c) in ((0, 0, 1, 1, r0, c0), (0, 3, 1, -1, r0, c1), (3, 0, -1, 1, r1, c0), (3, 3, -1, -1, r1, c1)):
            block = (nets[p, a, b], nets[p, a + su, b], nets[p, a, b + sv], nets[p, a + su, b + sv])
            key.setdefault((r, c % cols), []).append((p, su, sv, block))
    return key


def test_eq9_stencil_holds_at_every_vertex():
    result = fit(vase(), threshold=0.02)
    verts = result.vertices
    index = {(r, c): i for i, (r, c) in enumerate(zip(verts.rows, verts.cols))}
    cells = result.cells
    checked_eq9 = 0
    scale = result.grid.extent()
    for (r, c), blocks in corner_blocks(result).items():
        i = index[(r, c)]
        if verts.derived[i]:
            continue
        o, n = verts.position[i], verts.normal[i]
        for p, su, sv, (b_o, b_u, b_v, b_d) in blocks:
            assert np.allclose(b_o, o, atol=1e-12 * scale)
            for point in (b_u, b_v):  # N, S, E, W on the vertex's tangent plane (the paper)
                assert abs(np.dot(point - o, n)) <= 1e-9 * scale
        if len(blocks) != 4:
            continue
        by_quadrant = {(su, sv): (p, blk) for p, su, sv, blk in blocks}
        hu = {q: cells[p, 1] - cells[p, 0] for q, (p, _) in by_quadrant.items()}
        hv = {q: cells[p, 3] - cells[p, 2] for q, (p, _) in by_quadrant.items()}
        if hu[(1, 1)] != hu[(1, -1)] or hu[(-1, 1)] != hu[(-1, -1)] or hv[(1, 1)] != hv[(-1, 1)] or hv[(1, -1)] != hv[(-1, -1)]:
            continue  # patches of different sizes meet here: the arms differ per side (checked above)
        # the paper's stencil: N=(+u), S=(-u), E=(+v), W=(-v), diagonals from the four blocks
        N, NE = by_quadrant[(1, 1)][1][1], by_quadrant[(1, 1)][1][3]
        E = by_quadrant[(1, 1)][1][2]
        NW, W = by_quadrant[(1, -1)][1][3], by_quadrant[(1, -1)][1][2]
        S, SE = by_quadrant[(-1, 1)][1][1], by_quadrant[(-1, 1)][1][3]
        SW = by_quadrant[(-1, -1)][1][3]
        beta_v = hv[(1, 1)] / hv[(1, -1)]
        beta_u = hu[(1, 1)] / hu[(-1, 1)]
        tol = 1e-9 * scale
        assert np.allclose(NE - N, beta_v * (N - NW), atol=tol)  # eq 9-1
        assert np.allclose(E - o, beta_v * (o - W), atol=tol)  # eq 9-2
        assert np.allclose(SE - S, beta_v * (S - SW), atol=tol)  # eq 9-3
        assert np.allclose(NW - W, beta_u * (W - SW), atol=tol)  # eq 9-4
        assert np.allclose(N - o, beta_u * (o - S), atol=tol)  # eq 9-5
        assert np.allclose(NE - E, beta_u * (E - SE), atol=tol)  # eq 9-6
        checked_eq9 += 1
    assert checked_eq9 > 50


def test_betas_are_constant_along_each_initial_grid_line():
    result = fit(sphere(), threshold=1e-9, max_depth=0)
    cells = result.cells
    for c in np.unique(cells[:, 2]):
        left = cells[cells[:, 3] % 63 == c % 63]
        right = cells[cells[:, 2] == c]
        betas = {(r[3] - r[2]) / (l[3] - l[2]) for r in right for l in left}
        assert len(betas) == 1


def test_tls_plane_handles_vertical_tangent_planes_better_than_eq8():
    # the sphere's equator has vertical tangent planes, where z = ax + by + c (eq 8) is ill-posed
    threshold = 0.05
    tls = fit(sphere(), threshold=threshold, stencil="paper", plane="tls")
    paper = fit(sphere(), threshold=threshold, stencil="paper", plane="paper")
    assert tls.report()["final"]["max_error"] <= threshold
    assert tls.report()["final"]["unaccepted"] == 0
    # eq 8 tilts the planes near the equator: squares that cannot meet the threshold at minimum size
    assert paper.report()["final"]["max_error"] > 2 * threshold
    assert paper.report()["final"]["unaccepted"] > 0
    assert paper.surface.patch_count > 3 * tls.surface.patch_count


def test_holes_do_not_break_the_fit():
    grid = sphere(holes=0.3, rng=1)
    result = fit(grid, threshold=0.05)
    assert np.isfinite(result.control_nets).all()
    errors = result.errors[result.fitted]
    assert np.isfinite(errors).all() and np.isnan(result.errors[~grid.valid]).all()
    for k in range(len(result.leaf_cells)):
        if len(leaf_samples(result, k)[0]) == 0:
            assert result.status[k] == ACCEPTED
    assert result.continuity.max_angle_deg <= 0.05


def test_grid_with_an_empty_square_accepts_it_and_emits_no_surface_there():
    grid = sphere()
    points = grid.points.copy()
    points[:11, :11] = np.nan  # the whole first initial square, and its corner vertex
    result = fit(Grid(points, periodic=True), threshold=0.01, max_depth=3)
    first = np.flatnonzero((result.leaf_cells[:, 0] == 0) & (result.leaf_cells[:, 2] == 0))
    assert len(first) == 1 and result.status[first[0]] == ACCEPTED
    assert np.isfinite(result.control_nets).all()
    # trimmed: no emitted patch covers the empty block (a cell of it may touch the data's border)
    r0, r1, c0, c1 = result.cells.T
    assert not ((r1 <= 9) & (c0 < 9) & (c1 <= 9)).any()
    assert np.isnan(result.evaluate(np.full(5, 4.5), np.linspace(1, 8, 5))).all()


def test_collapsed_pole_rows_do_not_divide_by_zero():
    with np.errstate(divide="raise", invalid="raise"):
        result = fit(sphere(poles=True), threshold=0.05)
    assert np.isfinite(result.control_nets).all()
    assert result.report()["final"]["max_error"] <= 0.05 or result.report()["final"]["unaccepted"] > 0
    assert result.continuity.max_gap <= 1e-9 * result.grid.extent()
    cols = result.grid.shape[1]
    pole = result.evaluate(np.zeros(4 * cols), np.linspace(0, cols, 4 * cols, endpoint=False))
    assert np.abs(pole - [0.0, 0.0, -50.0]).max() < 1e-3  # the surface closes on the pole


def test_noise_with_robust_quantile_needs_fewer_patches():
    grid = sphere(noise=0.02, rng=3)
    points = grid.points.copy()
    rng = np.random.default_rng(4)
    outliers = rng.choice(points.shape[0] * points.shape[1], 8, replace=False)
    points.reshape(-1, 3)[outliers] *= 1.05  # reflections: 2.5 mm off
    noisy = Grid(points, periodic=True)
    # the quantile criterion alone: the paper's stencil, no cuts to reject the outliers first
    strict = fit(noisy, threshold=0.1, cuts=False, stencil="paper")
    robust = fit(noisy, threshold=0.1, quantile=0.95, cuts=False, stencil="paper")
    assert robust.surface.patch_count < strict.surface.patch_count
    assert strict.report()["final"]["unaccepted"] > 0  # outliers no patch passes near are flagged


@pytest.fixture(scope="module")
def bunny(data_dir):
    grid = read_grid(data_dir.joinpath(*BUNNY))
    assert grid.shape == (400, 512) and grid.valid_count == 40256 and grid.units == "m"
    return grid, fit(grid, threshold=0.0005)


def test_bunny_at_half_a_millimetre_with_default_options(bunny, independent):
    grid, result = bunny
    threshold = 0.0005
    final = result.report()["final"]
    fitted = result.fitted
    assert result.segmentation.rejected.sum() < 0.01 * grid.valid_count  # mixed pixels, specks
    # the targets: >= 99 % of the samples within the threshold, <= 5 % of them as vertices
    assert np.mean(result.errors[fitted] <= threshold) >= 0.99
    assert final["vertex_fraction"] <= 0.05
    assert final["max_gap"] <= 1e-9 * grid.extent() and final["g1_max_angle_deg"] <= 0.05
    assert result.surface.levels.max() <= 8
    # the report's maximum is the independent measure's at the worst samples
    worst = np.argsort(np.nan_to_num(np.where(fitted, result.errors, np.nan), nan=-1.0).ravel())[-20:]
    rr, cc = np.unravel_index(worst, grid.shape)
    measured = independent(result.control_nets, grid.points[rr, cc])
    np.testing.assert_allclose(result.errors[rr, cc], measured, rtol=1e-6, atol=1e-9 * grid.extent())
    assert final["max_error"] == pytest.approx(measured.max(), rel=1e-6)


def test_bunny_surface_stays_over_the_data(bunny):
    import open3d as o3d

    grid, result = bunny
    # the scanner's own mesh of the samples: a cell's two triangles where their corners are samples
    rows, cols = grid.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    v = grid.valid
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    one = v[:-1, :-1] & v[:-1, 1:] & v[1:, :-1]
    two = v[1:, 1:] & v[:-1, 1:] & v[1:, :-1]
    tri = np.concatenate([np.stack([a[one], b[one], c[one]], 1), np.stack([b[two], d[two], c[two]], 1)])
    centre = grid.points[v].mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((np.nan_to_num(grid.points.reshape(-1, 3)) - centre).astype(np.float32)),
                        o3d.core.Tensor(tri.astype(np.uint32)))
    # every emitted patch, densely sampled, is within 2 mm of that mesh (trimmed to the data)
    t = np.linspace(0, 1, 7)
    uu, vv = (x.ravel() for x in np.meshgrid(t, t, indexing="ij"))
    p = np.repeat(np.arange(result.surface.patch_count), len(uu))
    points = result.surface.evaluate(p, np.tile(uu, result.surface.patch_count), np.tile(vv, result.surface.patch_count))[0]
    gap = scene.compute_distance(o3d.core.Tensor((points - centre).astype(np.float32))).numpy()
    assert gap.max() <= 0.002
    # and the paper's one sheet would have spread over the empty background
    assert len(result.leaf_cells) < result.surface.patch_count


@pytest.mark.parametrize(
    "points, message",
    [
        (np.full((10, 10, 3), np.nan), "no valid sample"),
        (np.zeros((3, 10, 3)), "at least 4 x 4"),
        (np.zeros((10, 10)), "shape"),
        (np.where(np.eye(10, dtype=bool)[..., None], np.inf, 0.0) + np.zeros((10, 10, 3)), "infinite"),
    ],
)
def test_bad_grids_give_clear_errors(points, message):
    with pytest.raises(GridError, match=message):
        Grid(points)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"threshold": -1.0}, "threshold"),
        ({"threshold": float("nan")}, "threshold"),
        ({"threshold": 0.0}, "threshold"),
        ({"threshold": 0.1, "initial": (40, 6)}, "do not fit"),
        ({"threshold": 0.1, "initial": (0, 6)}, "initial"),
        ({"threshold": 0.1, "stencil": "magic"}, "stencil"),
        ({"threshold": 0.1, "jump": 0.5}, "jump"),
        ({"threshold": 0.1, "colour": "red"}, "unknown fit option colour"),
        ({"threshold": 0.1, "plane": "ransac"}, "plane"),
        ({"threshold": 0.1, "max_depth": -1}, "max_depth"),
        ({"threshold": 0.1, "quantile": 0.0}, "quantile"),
    ],
)
def test_bad_options_give_clear_errors(options, message):
    with pytest.raises(FitParameterError, match=message):
        fit(sphere(), **options)


def test_fit_is_deterministic_and_independent_of_the_threads(monkeypatch):
    # small pieces: this grid's distances are shared out over the threads, several pieces each
    monkeypatch.setattr(adaptive, "PARALLEL_SAMPLES", 100)
    monkeypatch.setattr(adaptive, "PARALLEL_BOUNDS", 100)
    monkeypatch.setattr(adaptive, "PIECE_SAMPLES", 500)
    a = fit(vase(noise=0.01, rng=7), threshold=0.03, workers=1)
    b = fit(vase(noise=0.01, rng=7), threshold=0.03, workers=3)
    assert np.array_equal(a.control_nets, b.control_nets)
    assert np.array_equal(a.cells, b.cells)
    assert np.array_equal(a.errors, b.errors, equal_nan=True)
    assert np.array_equal(a.error_bounds, b.error_bounds, equal_nan=True)
    assert np.array_equal(a.parametric_errors, b.parametric_errors, equal_nan=True)
    with pytest.raises(FitParameterError, match="workers"):
        fit(vase(), threshold=0.03, workers=0)


@pytest.mark.parametrize("clockwise", [False, True])
@pytest.mark.parametrize("viewpoints", [False, True])
def test_mesh_normals_point_out_of_a_turntable_object(clockwise, viewpoints):
    grid = vase()
    points = grid.points[:, ::-1] if clockwise else grid.points  # the columns the other way round
    angles = np.linspace(0, 2 * np.pi, grid.shape[1], endpoint=False)[::-1 if clockwise else 1]
    view = np.stack([300 * np.cos(angles), 300 * np.sin(angles), np.full_like(angles, 50.0)], axis=1)
    result = fit(Grid(points, periodic=True, viewpoints=view if viewpoints else None), threshold=0.05)
    vertices, triangles = result.tessellate()
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    centre = (a + b + c) / 3
    radial = centre.copy()
    radial[:, 2] = 0.0
    assert np.mean(np.einsum("nk,nk->n", normals, radial) > 0) > 0.99


def test_a_range_image_faces_its_scanner(bunny):
    from scipy.ndimage import binary_erosion

    grid, result = bunny
    # the sheet a range scanner saw bulges towards it: its silhouette falls away from the viewer
    valid = grid.valid
    inner, border = binary_erosion(valid, iterations=8), valid & ~binary_erosion(valid, iterations=2)
    z = grid.points[..., 2]
    towards = np.sign(z[inner].mean() - z[border].mean())
    s = result.surface
    half = np.full(s.patch_count, 0.5)
    _, qu, qv = s.evaluate(np.arange(s.patch_count), half, half, order=1)
    outward = np.cross(qv, qu) * s.orientation[:, None]
    assert np.mean(np.sign(outward[:, 2]) == towards) > 0.9


def test_quantile_criterion_tolerates_that_many_outliers_per_square():
    i, j = np.meshgrid(np.arange(21.0), np.arange(21.0), indexing="ij")
    points = np.stack([i, j, np.zeros_like(i)], axis=-1)
    points[10, 10, 2] = 5.0  # one reflection in a square of 441 samples
    grid = Grid(points)
    # without cuts: the cuts would isolate and reject the spike, this checks the criterion itself
    robust = fit(grid, threshold=0.01, initial=(1, 1), quantile=0.99, cuts=False, stencil="paper")
    assert robust.surface.patch_count == 1 and robust.status[0] == ACCEPTED  # floor(0.01 * 441) = 4 allowed
    strict = fit(grid, threshold=0.01, initial=(1, 1), cuts=False, stencil="paper")
    assert strict.surface.patch_count > 1
    points[[3, 5, 7, 13, 15], [12, 14, 16, 4, 6], 2] = 5.0  # six outliers: more than the 4 allowed
    assert fit(Grid(points), threshold=0.01, initial=(1, 1), quantile=0.99, cuts=False, stencil="paper").surface.patch_count > 1


@pytest.mark.parametrize("periodic", [False, True])
def test_the_owner_map_is_each_cells_patch(periodic):
    from lasersurf.fitting.surface import owner_map

    rows, cols = 40, 30
    ncells = cols if periodic else cols - 1
    rng = np.random.default_rng(5)
    boxes = [(0, rows - 1, 0, ncells)]
    for _ in range(60):  # a random quadtree of the cells
        k = int(rng.integers(len(boxes)))
        r0, r1, c0, c1 = boxes[k]
        if r1 - r0 < 2 or c1 - c0 < 2:
            continue
        rm, cm = int(rng.integers(r0 + 1, r1)), int(rng.integers(c0 + 1, c1))
        boxes[k:k + 1] = [(r0, rm, c0, cm), (r0, rm, cm, c1), (rm, r1, c0, cm), (rm, r1, cm, c1)]
    cells = np.array(boxes[1:])  # one cell left without a patch
    shift = 7 if periodic else 0  # the columns turned round the seam: patches wrap
    cells[:, 2:] += shift
    expected = np.full((rows - 1, ncells), -1)
    for p, (r0, r1, c0, c1) in enumerate(cells):
        for c in range(c0, c1):
            expected[r0:r1, c % ncells] = p
    assert np.array_equal(owner_map(cells, (rows, cols), periodic), expected)
    overlapping = np.concatenate([cells, cells[:1] + [0, 0, 0, 0]])
    overlapping[-1, 3] += 1 if cells[0, 3] < ncells else 0
    with pytest.raises(FitParameterError, match="overlap"):
        owner_map(overlapping, (rows, cols), periodic)
    with pytest.raises(FitParameterError, match="overlap"):
        owner_map(np.array([[0, 2, 0, 3], [1, 3, 2, 4]]), (rows, cols), periodic)


def test_a_fit_runs_on_one_blas_thread_and_restores_the_count(monkeypatch):
    from lasersurf.fitting import blas

    api = blas._openblas()
    if api is None:
        pytest.skip("numpy has no OpenBLAS of its own here")
    set_threads, get_threads = api
    before = get_threads()
    seen = []
    measure = adaptive.final_errors

    def spy(*args, **kwargs):
        seen.append(get_threads())
        return measure(*args, **kwargs)

    monkeypatch.setattr(adaptive, "final_errors", spy)
    with blas.one_blas_thread():  # nested: still one thread inside, restored by the outermost
        fit(vase(rows=20, cols=36), threshold=0.05)
        assert get_threads() == 1
    assert seen == [1] and get_threads() == before


def test_collapsed_rows_are_the_rows_whose_valid_samples_coincide():
    from lasersurf.fitting.stencil import collapsed_rows

    rng = np.random.default_rng(4)
    points = rng.random((12, 9, 3))
    points[[2, 7]] = points[[2, 7], :1]  # two poles
    points[5] = np.nan  # a row without samples, one with a single sample, one pole with holes
    points[8, 1:] = np.nan
    points[10] = points[10, :1]
    points[10, ::2] = np.nan
    valid = ~np.isnan(points[..., 0])
    extent = np.linalg.norm(np.nanmax(points, axis=(0, 1)) - np.nanmin(points, axis=(0, 1)))
    spread = [np.ptp(points[r][valid[r]], axis=0).max() if valid[r].sum() >= 2 else np.inf for r in range(12)]
    expected = np.array(spread) <= 1e-9 * extent
    assert expected.sum() == 3 and np.array_equal(collapsed_rows(points, valid), expected)
