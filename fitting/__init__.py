"""Fitting: adaptive G1 bicubic Bezier surfaces from a rectangular grid (the seed paper)."""

from lasersurf.fitting.continuity import Continuity, measure_continuity
from lasersurf.fitting.errors import FitParameterError, FittingError, GridError, GridFileError
from lasersurf.fitting.adaptive import FitResult, LevelStats, Vertices, fit
from lasersurf.fitting.grid import Grid
from lasersurf.fitting.surface import BezierSurface

__all__ = [
    "BezierSurface",
    "Continuity",
    "FitParameterError",
    "FitResult",
    "FittingError",
    "Grid",
    "GridError",
    "GridFileError",
    "LevelStats",
    "Vertices",
    "fit",
    "measure_continuity",
]
