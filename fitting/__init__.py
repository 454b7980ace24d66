"""Fitting: adaptive G1 bicubic Bezier surfaces from a rectangular grid.

The method is that of A. Marhraoui Hsaini, A. Bouazi, A. Mahdaoui and E. H. Sbai, "Reconstruction
and adjustment of surfaces from a 3-D point cloud" (Ecole Superieure de Technologie de Meknes):
bicubic Bernstein-Bezier patches (eq 1) over the squares of a control grid whose vertices carry
tangent-plane stencils (eq 8, 9-1...9-6), adaptively subdivided until every sample is within a
threshold. Where it assumes one smooth sheet of clean data, this package cuts the grid at its
discontinuities, measures exact closest-point distances, trims to the data and orients the result.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from lasersurf.fitting.adaptive import FitResult, LevelStats, Vertices, fit
    from lasersurf.fitting.closest import Closest, surface_distance
    from lasersurf.fitting.continuity import Continuity, measure_continuity
    from lasersurf.fitting.discontinuities import Segmentation, segment
    from lasersurf.fitting.errors import FitParameterError, FittingError, GridError, GridFileError
    from lasersurf.fitting.grid import Grid
    from lasersurf.fitting.options import FitOptions
    from lasersurf.fitting.surface import BezierSurface

# the public names and their modules, imported on first use (PEP 562): the fit loads scipy.sparse
# and scipy.ndimage, and a command that only needs the options or the grid (the configuration,
# every command's --help) should not wait for them
_MODULES = {
    "FitResult": "adaptive", "LevelStats": "adaptive", "Vertices": "adaptive", "fit": "adaptive",
    "Closest": "closest", "surface_distance": "closest",
    "Continuity": "continuity", "measure_continuity": "continuity",
    "Segmentation": "discontinuities", "segment": "discontinuities",
    "FitParameterError": "errors", "FittingError": "errors", "GridError": "errors", "GridFileError": "errors",
    "Grid": "grid",
    "FitOptions": "options",
    "BezierSurface": "surface",
}

__all__ = [
    "BezierSurface",
    "Closest",
    "Continuity",
    "FitOptions",
    "FitParameterError",
    "FitResult",
    "FittingError",
    "Grid",
    "GridError",
    "GridFileError",
    "LevelStats",
    "Segmentation",
    "Vertices",
    "fit",
    "measure_continuity",
    "segment",
    "surface_distance",
]


def __getattr__(name: str) -> object:
    if name not in _MODULES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_MODULES[name]}"), name)
    globals()[name] = value  # once: the next look-up finds it without calling here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
