"""preview.png: drawn with OpenCV, four informative panels, deterministic."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from lasersurf.fitting import Grid, fit
from lasersurf.fitting import preview
from lasersurf.fitting.preview import CLOUD_POINTS, HEADER, MAGENTA, PANEL, RED, cloud_subsample, write_preview
from lasersurf.fitting.synthetic import sphere, vase


@pytest.fixture(scope="module")
def spiky():
    """A vase with a few spikes no square can reach: squares flagged, samples over the threshold."""
    grid = vase(rows=40, cols=72, noise=0.005, rng=1)
    points = grid.points.copy()
    points[[10, 20, 30], [5, 40, 60]] *= 1.02  # ~0.6 mm off, alone in their squares at minimum size
    return fit(Grid(points, periodic=True), threshold=0.05, jump=1e6, max_depth=3)


def read(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, "a PNG OpenCV reads"
    return image


def panel(image: np.ndarray, k: int) -> np.ndarray:
    return image[HEADER:, k * PANEL:(k + 1) * PANEL]


def test_four_panels_with_the_cloud_three_without(tmp_path: Path, spiky) -> None:
    write_preview(spiky, tmp_path / "a.png")
    cloud = spiky.grid.points[spiky.grid.valid]
    write_preview(spiky, tmp_path / "b.png", cloud=cloud, title="vase")
    a, b = read(tmp_path / "a.png"), read(tmp_path / "b.png")
    assert a.shape == (HEADER + PANEL, 3 * PANEL, 3) and b.shape == (HEADER + PANEL, 4 * PANEL, 3)
    for k in range(4):
        p = panel(b, k)
        assert (p < 200).any(axis=2).sum() > 1500, f"panel {k} has something drawn"
    assert np.array_equal(panel(a, 2), panel(b, 2))


def test_deviation_marks_the_samples_over_the_threshold_and_the_flagged_squares(tmp_path: Path, spiky) -> None:
    assert spiky.report()["final"]["over_threshold"] > 0 and (spiky.status == 2).any()
    write_preview(spiky, tmp_path / "p.png")
    image = read(tmp_path / "p.png")
    assert (panel(image, 1) == MAGENTA).all(axis=2).sum() >= 4 * spiky.report()["final"]["over_threshold"]
    assert (panel(image, 0) == RED).all(axis=2).sum() > 0
    clean = fit(sphere(), threshold=0.05)
    write_preview(clean, tmp_path / "clean.png")
    assert not (panel(read(tmp_path / "clean.png"), 1) == MAGENTA).all(axis=2).any()


def test_cloud_subsample_keeps_every_column_of_a_column_major_cloud():
    # a cloud stored column after column: a stride of 2 through it would keep half the columns
    columns, per = 400, CLOUD_POINTS * 2 // 400
    column_of = np.repeat(np.arange(columns), per)
    take = cloud_subsample(len(column_of), np.random.default_rng(0))
    assert len(take) == CLOUD_POINTS and len(np.unique(take)) == CLOUD_POINTS
    kept = np.bincount(column_of[take], minlength=columns)
    assert kept.min() > 0.3 * per and kept.max() < 0.7 * per  # every column, about half its points
    assert np.array_equal(cloud_subsample(100, np.random.default_rng(0)), np.arange(100))


def test_same_preview_every_time(tmp_path: Path, spiky) -> None:
    cloud = np.random.default_rng(0).normal(size=(100_000, 3))
    write_preview(spiky, tmp_path / "1.png", cloud=cloud, rng=5)
    write_preview(spiky, tmp_path / "2.png", cloud=cloud, rng=5)
    assert (tmp_path / "1.png").read_bytes() == (tmp_path / "2.png").read_bytes()


def reference_mosaic(boxes: np.ndarray, levels: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """The mosaic as OpenCV draws it: one filled rectangle per box over a white panel, blended,
    then one outline each."""
    img = np.full((PANEL, PANEL, 3), 255, np.uint8)
    overlay = img.copy()
    for (x0, y0, x1, y1), level in zip(boxes, levels):
        cv2.rectangle(overlay, (int(x0), int(y0)), (int(x1), int(y1)), tuple(int(c) for c in colours[level]), -1)
    img[:] = cv2.addWeighted(overlay, 0.55, img, 0.45, 0)
    for x0, y0, x1, y1 in boxes:
        cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), (60, 60, 60), 1)
    return img


@pytest.mark.parametrize("shape, periodic", [((40, 72), True), ((300, 700), False), ((9, 5), False)])
def test_the_mosaic_is_what_opencv_rectangles_draw(shape, periodic) -> None:
    """Fills and outlines drawn for all cells at once equal a cv2.rectangle per cell, on a random
    quadtree tiling (cells from one sample wide, thinner than a pixel on the 700-column grid)."""
    rng = np.random.default_rng(3)
    rows, cols = shape
    cells, levels = [], []
    stack = [(0, rows - 1, 0, cols - 1 + periodic, 0)]  # a periodic grid's cells wrap to column 0
    while stack:
        r0, r1, c0, c1, level = stack.pop()
        if r1 - r0 >= 2 and c1 - c0 >= 2 and rng.random() < 0.8:
            rm, cm = (r0 + r1) // 2, (c0 + c1) // 2
            stack += [(r0, rm, c0, cm, level + 1), (rm, r1, c0, cm, level + 1),
                      (r0, rm, cm, c1, level + 1), (rm, r1, cm, c1, level + 1)]
        else:
            cells.append((r0, r1, c0, c1))
            levels.append(level)
    cells = np.array(cells)
    if periodic:
        cells[:, 2:] = (cells[:, 2:] + cols // 3)  # some cells now pass the last column: drawn in two parts
        cells[cells[:, 2] >= cols, 2:] -= cols
    boxes, source = preview._cell_boxes(cells, shape, periodic)
    colours = cv2.applyColorMap(np.linspace(0, 230, max(levels) + 1).astype(np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[:, 0]
    want = reference_mosaic(boxes, np.array(levels)[source], colours)
    fill = preview._box_fill(boxes, np.array(levels)[source])
    img = np.full((PANEL, PANEL, 3), 255, np.uint8)
    overlay = img.copy()
    overlay[fill >= 0] = colours[fill[fill >= 0]]
    img[:] = cv2.addWeighted(overlay, 0.55, img, 0.45, 0)
    img[preview._box_outlines(boxes)] = (60, 60, 60)
    assert len(cells) > 8 and np.array_equal(img, want)


def test_rasterised_triangles_cover_what_opencv_fills() -> None:
    """Each random triangle's pixels are OpenCV's fillConvexPoly's up to its edges (different
    edge rules): a pixel drawn by one only is within a pixel of the outline."""
    rng = np.random.default_rng(7)
    for _ in range(40):
        corners = rng.uniform(-20, 140, size=(3, 2))  # some poke out of the 120 x 100 target
        target = np.zeros((100, 120, 3), np.uint8)
        preview._rasterise(target, corners[:, 0], corners[:, 1], np.zeros(3), np.array([[0, 1, 2]]),
                           np.ones(3), np.array([[200.0, 100.0, 50.0]]))
        ours = target.any(axis=2)
        theirs = np.zeros((100, 120), np.uint8)
        cv2.fillConvexPoly(theirs, np.round(corners * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        outline = np.zeros((100, 120), np.uint8)
        cv2.polylines(outline, [np.round(corners * 16).astype(np.int32)], True, 1, 3, cv2.LINE_8, 4)
        assert not (ours != theirs.astype(bool))[outline == 0].any()
        assert (target[ours] == (200, 100, 50)).all()


def test_the_nearest_triangle_wins_each_pixel() -> None:
    """Two triangles covering the whole target through each other: depth x on one, 100 - x on
    the other, so the first is in front right of x = 50 and the second left of it, in either
    drawing order."""
    x = np.tile([-10.0, 250.0, -10.0], 2)
    y = np.tile([-10.0, -10.0, 250.0], 2)
    depth = np.where(np.arange(6) < 3, x, 100 - x)
    first, second = np.array([[255.0, 0, 0]]), np.array([[0, 0, 255.0]])
    for triangles, colour in (([[0, 1, 2], [3, 4, 5]], [first, second]), ([[3, 4, 5], [0, 1, 2]], [second, first])):
        target = np.zeros((100, 100, 3), np.uint8)
        preview._rasterise(target, x, y, depth, np.array(triangles), np.ones(6), np.concatenate(colour))
        assert (target[:, 51:] == (255, 0, 0)).all() and (target[:, :50] == (0, 0, 255)).all()


def test_the_deviation_map_draws_the_reports_distances_without_every_exact_one(tmp_path: Path) -> None:
    result = fit(vase(rows=40, cols=72, noise=0.02, rng=2), threshold=0.05, max_depth=2)
    write_preview(result, tmp_path / "p.png")
    assert "errors" not in vars(result), "FitResult.errors (every sample projected) is not computed"
    bounds, exact = result.error_bounds[result.fitted], result.errors[result.fitted]
    assert (bounds * (1 + 1e-12) >= exact).all() and np.array_equal(bounds > 0.05, exact > 0.05)
    assert result.report()["final"]["over_threshold"] == int((exact > 0.05).sum()) > 0
