"""Scoring a detected line against true lit points: distances across the line, found and off-line counts."""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf.simulators.line_score import score_line
from lasersurf.simulators.renderer import LitPoints


def truth(rows: np.ndarray, columns: np.ndarray, surface: str = "object") -> LitPoints:
    n = len(rows)
    z = np.zeros((n, 3))
    return LitPoints(1, 0.0, rows, columns, np.column_stack([columns, rows]), z, z, z, np.full(n, surface))


def test_distance_is_measured_across_a_slanted_line() -> None:
    rows = np.arange(100, 200)
    t = truth(rows, 10.0 + 2.0 * rows)  # two columns per row: across the line is a factor sqrt(5) less
    s = score_line(rows, 10.0 + 2.0 * rows + 4.0, t)  # 4 px along the row = 1.79 px across
    assert s.found == s.lit_rows == 100 and s.off_line == 0
    np.testing.assert_allclose(s.errors, 4.0 / np.sqrt(5.0), rtol=1e-9)
    s = score_line(rows, 10.0 + 2.0 * rows + 5.0, t)  # 2.24 px across: off the line
    assert s.found == 0 and s.off_line == 100 and s.off_fraction == 1.0


def test_rows_without_light_and_rows_with_two_crossings() -> None:
    rows = np.arange(50)
    t = truth(np.r_[rows, rows[:10]], np.r_[np.full(50, 30.0), np.full(10, 70.0)])
    det_rows = np.r_[rows[:40], 60, 61]  # rows 40..49 missed; two peaks where nothing is lit
    det_cols = np.r_[np.full(30, 30.4), np.full(10, 69.0), 30.0, 30.0]  # rows 30..39 on neither crossing
    s = score_line(det_rows, det_cols, t)
    assert s.lit_rows == 50 and s.found == 30 and s.peaks == 42 and s.off_line == 12
    assert s.found_fraction == pytest.approx(0.6) and s.off_fraction == pytest.approx(12 / 42)
    s = score_line(np.r_[0, 1], np.r_[70.5, 69.8], t)  # the second crossing counts
    assert s.found == 2 and s.off_line == 0
    assert score_line(np.zeros(0, int), np.zeros(0), t).found_fraction == 0.0
