"""Triangulation: laser-line detection, rig calibration and frames-to-grid reconstruction."""

from lasersurf.triangulation.errors import TriangulationError

__all__ = ["TriangulationError"]
