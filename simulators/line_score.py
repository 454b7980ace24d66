"""How well a detected laser line matches the renderer's exact lit points (ground truth).

A detector reports at most one column per image row. Against :meth:`Renderer.lit_points
<lasersurf.simulators.renderer.Renderer.lit_points>`:

- a **truly lit row** is a row the centre plane crosses on a visible, lit surface;
- a peak is **on the line** when its distance to the true centre line, measured across the line
  (the column error divided by ``sqrt(1 + slope^2)``, the slope in columns per row taken from the
  true points of the neighbouring rows on the same surface), is at most ``tolerance`` px; a peak
  in a row the laser does not light, or farther, is **off the line**;
- **found** is the fraction of truly lit rows with a peak on the line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lasersurf.simulators.renderer import LitPoints


@dataclass(frozen=True)
class LineScore:
    """Agreement of one detection with the ground truth.

    Attributes
    ----------
    lit_rows : int
        Truly lit rows.
    found : int
        Of those, rows with a peak on the line.
    peaks : int
        Peaks reported.
    off_line : int
        Peaks off the line.
    errors : (M,) float
        Across-the-line distance of each on-line peak to the true line, px (signed: detected
        column minus true column, scaled).
    """

    lit_rows: int
    found: int
    peaks: int
    off_line: int
    errors: np.ndarray

    @property
    def found_fraction(self) -> float:
        return self.found / self.lit_rows if self.lit_rows else 1.0

    @property
    def off_fraction(self) -> float:
        return self.off_line / self.peaks if self.peaks else 0.0


def _slopes(truth: LitPoints) -> np.ndarray:
    """Columns per row of the true line at each point (0 where it has no neighbour row), (N,)."""
    n = len(truth.rows)
    slope = np.zeros(n)
    if n < 2:
        return slope
    _, surf = np.unique(truth.surface, return_inverse=True)
    order = np.lexsort((truth.columns, truth.rows, surf))
    r, c, s = truth.rows[order], truth.columns[order], surf[order]
    # the nearest point of the next row on the same surface (a row may hold several crossings)
    key = s.astype(np.int64) * (1 << 32) + r
    lo = np.searchsorted(key, key + 1, side="left")
    hi = np.searchsorted(key, key + 1, side="right")
    k = int((hi - lo).max()) if n else 0
    if k == 0:
        return slope
    idx = lo[:, None] + np.arange(k)[None, :]
    valid = idx < hi[:, None]
    dc = np.where(valid, c[np.minimum(idx, n - 1)] - c[:, None], np.inf)
    pick = np.argmin(np.abs(dc), axis=1)
    step = dc[np.arange(n), pick]
    has_next = np.isfinite(step) & (np.abs(step) < 30.0)
    fwd = np.where(has_next, step, np.nan)
    # the point of the previous row uses the same segment
    back = np.full(n, np.nan)
    target = lo[has_next] + pick[has_next]
    back[target] = fwd[has_next]
    local = np.where(np.isfinite(fwd) & np.isfinite(back), 0.5 * (fwd + back), np.where(np.isfinite(fwd), fwd, back))
    slope[order] = np.nan_to_num(local, nan=0.0)
    return slope


def score_line(rows: np.ndarray, columns: np.ndarray, truth: LitPoints, *, tolerance: float = 2.0) -> LineScore:
    """Score detected peaks ``(rows, columns)`` (N,) against the true lit points of the same frame and laser.

    Parameters
    ----------
    rows : (N,) int
        Image rows of the peaks.
    columns : (N,) float
        Their sub-pixel columns.
    truth : LitPoints
        :meth:`Renderer.lit_points` of the frame's angle and laser (all surfaces, or ``.on(name)``).
    tolerance : float
        Largest distance across the line of a peak on it, px.
    """
    rows = np.asarray(rows, dtype=np.int64)
    columns = np.asarray(columns, dtype=np.float64)
    lit = np.unique(truth.rows)
    if len(rows) == 0:
        return LineScore(len(lit), 0, 0, 0, np.zeros(0))
    order = np.argsort(truth.rows, kind="stable")
    tr, tc = truth.rows[order], truth.columns[order]
    scale = 1.0 / np.sqrt(1.0 + _slopes(truth)[order] ** 2)
    lo = np.searchsorted(tr, rows, side="left")
    hi = np.searchsorted(tr, rows, side="right")
    k = max(int((hi - lo).max()), 1)
    idx = lo[:, None] + np.arange(k)[None, :]
    valid = idx < hi[:, None]
    safe = np.minimum(idx, max(len(tr) - 1, 0))
    signed = np.where(valid, (columns[:, None] - tc[safe]) * scale[safe], np.inf) if len(tr) else np.full((len(rows), 1), np.inf)
    best = np.argmin(np.abs(signed), axis=1)
    err = signed[np.arange(len(rows)), best]
    on = np.abs(err) <= tolerance
    found = int(np.isin(lit, rows[on]).sum())
    return LineScore(len(lit), found, len(rows), int((~on).sum()), err[on])
