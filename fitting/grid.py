"""The grid contract between triangulation and fitting.

A grid is a rectangular-topology set of samples: rows run along the height (the seed paper's
``u``), columns along the turntable angle (``v``); NaN marks a missing sample. ``periodic`` says
column ``C-1`` is adjacent to column 0 (a full turn).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lasersurf.fitting.errors import GridError

MIN_SAMPLES = 4


@dataclass(frozen=True, eq=False)
class Grid:
    """A rectangular-topology grid of 3-D samples.

    Parameters
    ----------
    points : (R, C, 3) float
        Sample positions; all three coordinates NaN where there is no sample.
    periodic : bool
        True when column ``C-1`` is adjacent to column 0.
    units : str
        Length unit of ``points`` (default ``"mm"``).
    angles : (C,) float, optional
        Turntable angle of each column, degrees.
    heights : (R,) float, optional
        Nominal height of each row.
    viewpoints : (C, 3) float, optional
        Where the sensor was when it saw each column (a turntable scan's camera centre in the
        object frame at that column's angle): the side the surface was seen from is its outside.
    """

    points: np.ndarray
    periodic: bool = False
    units: str = "mm"
    angles: np.ndarray | None = field(default=None)
    heights: np.ndarray | None = field(default=None)
    viewpoints: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points)
        if pts.ndim != 3 or pts.shape[2] != 3:
            raise GridError(f"grid points must have shape (rows, cols, 3), got {pts.shape}")
        if not np.issubdtype(pts.dtype, np.number) or np.iscomplexobj(pts):
            raise GridError(f"grid points must be real numbers, got dtype {pts.dtype}")
        pts = np.array(pts, dtype=np.float64, copy=True)
        nan = np.isnan(pts)
        if np.isinf(pts).any():
            raise GridError(f"grid points contain {int(np.isinf(pts).sum())} infinite values")
        partial = nan.any(axis=2) & ~nan.all(axis=2)
        if partial.any():
            r, c = np.argwhere(partial)[0]
            raise GridError(
                f"sample ({r}, {c}) has some but not all coordinates NaN; "
                "a missing sample must be NaN in x, y and z"
            )
        rows, cols = pts.shape[:2]
        if rows < MIN_SAMPLES or cols < MIN_SAMPLES:
            raise GridError(f"a grid needs at least {MIN_SAMPLES} x {MIN_SAMPLES} samples, got {rows} x {cols}")
        if not (~nan[..., 0]).any():
            raise GridError("the grid has no valid sample (all NaN)")
        if not isinstance(self.units, str) or not self.units:
            raise GridError(f"units must be a non-empty string, got {self.units!r}")
        pts.setflags(write=False)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "periodic", bool(self.periodic))
        for name, shape in (("angles", (cols,)), ("heights", (rows,)), ("viewpoints", (cols, 3))):
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.array(value, dtype=np.float64, copy=True)
            if arr.shape != shape or not np.isfinite(arr).all():
                raise GridError(f"{name} must be finite numbers of shape {shape}, got shape {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def shape(self) -> tuple[int, int]:
        """``(R, C)``: rows and columns."""
        return self.points.shape[0], self.points.shape[1]

    @property
    def valid(self) -> np.ndarray:
        """``(R, C) bool``: where a sample exists."""
        return ~np.isnan(self.points[..., 0])

    @property
    def valid_count(self) -> int:
        return int(self.valid.sum())

    def extent(self) -> float:
        """Diagonal of the bounding box of the valid samples (the object's size)."""
        flat = self.points.reshape(-1, 3)  # NaN (no sample) is passed over by fmax and fmin
        hi = np.array([np.fmax.reduce(flat[:, k]) for k in range(3)])
        lo = np.array([np.fmin.reduce(flat[:, k]) for k in range(3)])
        return float(np.linalg.norm(hi - lo))
