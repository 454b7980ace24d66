"""preview.png: drawn with OpenCV, four informative panels, deterministic."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from lasersurf.fitting import Grid, fit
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
