"""Wiring of the fitting stage: read a grid, fit it, write the outputs a user opens.

Outputs in ``OUTDIR``: ``surface.json``, ``surface.obj`` (OBJ free-form Bezier, as Rhino reads
it), ``mesh.<fmt>`` (tessellated, trimmed to the data), ``preview.png`` and ``report.json``.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from lasersurf.fitting import FitResult, Grid, LevelStats, fit
from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.fitting.grid_io import read_grid
from lasersurf.fitting.surface_io import write_mesh, write_preview, write_surface_json, write_surface_obj
from lasersurf.fitting.synthetic import BUILTINS, builtin

log = logging.getLogger("lasersurf")

BUILTIN_PREFIX = "builtin:"
MESH_FORMATS = ("ply", "stl", "obj")


def load_input(spec: str) -> Grid:
    """A grid from a ``.npz`` / range-grid ``.ply`` path or ``builtin:NAME`` (synthetic)."""
    if spec.startswith(BUILTIN_PREFIX):
        return builtin(spec[len(BUILTIN_PREFIX):])
    return read_grid(spec)


def input_names() -> str:
    return ", ".join(BUILTIN_PREFIX + name for name in BUILTINS)


def log_level(stats: LevelStats) -> None:
    log.info(
        "level %d: %d squares, %d accepted, %d new vertices (%d in all), max error %.4g, rms %.4g (%.2f s)",
        stats.level, stats.squares, stats.accepted, stats.new_points, stats.accumulated_points,
        stats.max_error, stats.rms_error, stats.seconds,
    )


def input_report(grid: Grid, path: str) -> dict[str, Any]:
    rows, cols = grid.shape
    return {
        "path": path, "rows": rows, "cols": cols, "periodic": grid.periodic, "valid_points": grid.valid_count,
        "units": grid.units,
    }


def fit_grid(
    grid: Grid,
    outdir: Path,
    *,
    input_path: str,
    threshold: float,
    initial: tuple[int, int] = (3, 6),
    plane: str = "tls",
    max_depth: int = 8,
    quantile: float = 1.0,
    mesh_format: str = "ply",
    mesh_step: float | None = None,
    cloud: np.ndarray | None = None,
) -> tuple[FitResult, dict[str, Any]]:
    """Fit ``grid``, write surface, OBJ, mesh and preview; return the result and the fit report."""
    start = time.perf_counter()
    result = fit(
        grid, threshold=threshold, initial=initial, plane=plane, max_depth=max_depth, quantile=quantile,
        progress=log_level,
    )
    write_outputs(result, outdir, mesh_format=mesh_format, mesh_step=mesh_step, cloud=cloud)
    report = {"input": input_report(grid, input_path), **result.report()}
    report["seconds"] = time.perf_counter() - start
    return result, report


def write_report(outdir: Path, report: dict[str, Any]) -> None:
    """``report.json``, written last and atomically: its presence means the outputs are complete."""
    with atomic_write(outdir / "report.json", text=True) as fh:
        json.dump(report, fh, indent=2)
        fh.write("\n")


def default_mesh_step(grid: Grid) -> float:
    """One mesh vertex per sample up to 250 000 samples, coarser beyond."""
    rows, cols = grid.shape
    return max(1.0, float(int((rows * cols / 250_000) ** 0.5 + 0.999)))


def write_outputs(
    result: FitResult, outdir: Path, *, mesh_format: str = "ply", mesh_step: float | None = None,
    cloud: np.ndarray | None = None,
) -> None:
    surface = result.surface
    write_surface_json(surface, outdir / "surface.json")
    write_surface_obj(surface, outdir / "surface.obj")
    step = default_mesh_step(result.grid) if mesh_step is None else mesh_step
    vertices, triangles = result.tessellate(step=step)
    write_mesh(vertices, triangles, outdir / f"mesh.{mesh_format}")
    write_preview(surface, outdir / "preview.png", grid=result.grid, cloud=cloud)
