"""Fitting: adaptive G1 bicubic Bezier surfaces from a rectangular grid.

Implements A. Marhraoui Hsaini, A. Bouazi, A. Mahdaoui and E. H. Sbai (Ecole Superieure de
Technologie de Meknes), "Reconstruction and adjustment of surfaces from a 3-D point cloud": bicubic
Bezier patches over a rectangular-topology grid, G1 across patch edges by tangent-plane control
points (its equations 9-1 to 9-6), adaptive subdivision until every sample is within a threshold.
"""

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
