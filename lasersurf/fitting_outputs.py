"""Wiring of the fitting stage: read a grid, fit it, write the outputs a user opens.

Outputs in ``OUTDIR``: ``surface.json``, ``surface.obj`` (OBJ free-form Bezier, as Rhino reads
it), ``mesh.<fmt>`` (tessellated, trimmed to the data, or closed with ``close``), ``preview.png``,
``surface.step`` (with ``step_file``) and ``report.json``.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lasersurf.fitting import FitOptions, Grid
from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.fitting.errors import FitParameterError
from lasersurf.fitting.limits import MAX_MESH_VERTICES
from lasersurf.fitting.closing import closed_mesh, mesh_measures, require_tube
from lasersurf.fitting.grid_io import read_grid
from lasersurf.fitting.preview import write_preview
from lasersurf.fitting.step_export import require_occt, write_step
from lasersurf.fitting.surface_io import write_mesh, write_surface_json, write_surface_obj
from lasersurf.fitting.synthetic import BUILTIN_PREFIX, builtin

if TYPE_CHECKING:
    from lasersurf.fitting import FitResult, LevelStats

log = logging.getLogger("lasersurf")

def load_input(spec: str) -> Grid:
    """A grid from a ``.npz`` / range-grid ``.ply`` path or ``builtin:NAME`` (synthetic)."""
    if spec.startswith(BUILTIN_PREFIX):
        return builtin(spec[len(BUILTIN_PREFIX):])
    return read_grid(spec)


def log_level(stats: LevelStats) -> None:
    log.info(
        "pass %d (depth %d): %d squares, %d accepted, %d new vertices (%d in all), max error %.4g, rms <= %.4g (%.2f s)",
        stats.level, stats.depth, stats.squares, stats.accepted, stats.new_points, stats.accumulated_points,
        stats.max_error, stats.rms_bound, stats.seconds,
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
    options: FitOptions,
    mesh_format: str = "ply",
    mesh_step: float | None = None,
    cloud: np.ndarray | None = None,
    step_file: bool = False,
    close: bool = False,
) -> tuple[FitResult, dict[str, Any]]:
    """Fit ``grid``; write surface.json, surface.obj, the mesh, preview.png (and surface.step);
    return the result and the fit report (``warning`` set when samples remain over the threshold)."""
    from lasersurf.fitting import fit  # here: scipy.sparse and scipy.ndimage load when a fit runs

    if step_file:
        require_occt()  # the missing extra is said before the fit, not after
    if close:
        require_tube(grid)
    check_mesh_step(grid, mesh_step)
    start = time.perf_counter()
    result = fit(grid, options, progress=log_level)
    report = {"input": input_report(grid, input_path), **result.report()}
    report["mesh"] = write_outputs(
        result, outdir, mesh_format=mesh_format, mesh_step=mesh_step, cloud=cloud, step_file=step_file, close=close
    )
    warning = result.warning()
    if warning is not None:
        report["warning"] = warning
    report["seconds"] = time.perf_counter() - start
    return result, report


def write_report(outdir: Path, report: dict[str, Any]) -> None:
    """``report.json``, written last and atomically: its presence means the outputs are complete."""
    with atomic_write(outdir / "report.json", text=True) as fh:
        json.dump(report, fh, indent=2)
        fh.write("\n")


def mesh_vertices(grid: Grid, step: float) -> int:
    """Vertices of the mesh :meth:`BezierSurface.tessellate` makes at ``step`` (an upper bound)."""
    rows, cols = grid.shape
    return (int((rows - 1) / step) + 2) * (int(cols / step) + 2)


def check_mesh_step(grid: Grid, mesh_step: float | None) -> None:
    """A mesh step that is a positive number and gives at most :data:`MAX_MESH_VERTICES` vertices."""
    if mesh_step is None:
        return
    rows, cols = grid.shape
    if not (isinstance(mesh_step, (int, float)) and math.isfinite(mesh_step) and mesh_step > 0):
        raise FitParameterError(f"--mesh-step: expected a positive number of grid samples, got {mesh_step!r}")
    vertices = mesh_vertices(grid, mesh_step)
    if vertices > MAX_MESH_VERTICES:
        finest = (rows * cols / MAX_MESH_VERTICES) ** 0.5
        while mesh_vertices(grid, finest) > MAX_MESH_VERTICES:
            finest *= 1.05
        raise FitParameterError(
            f"--mesh-step {mesh_step:g}: about {vertices} mesh vertices for a {rows} x {cols} grid; the limit is "
            f"{MAX_MESH_VERTICES} (give --mesh-step {finest:.3g} or more)"
        )


def default_mesh_step(grid: Grid) -> float:
    """One mesh vertex per sample up to 250 000 samples, coarser beyond."""
    rows, cols = grid.shape
    return max(1.0, float(int((rows * cols / 250_000) ** 0.5 + 0.999)))


def write_outputs(
    result: FitResult, outdir: Path, *, mesh_format: str = "ply", mesh_step: float | None = None,
    cloud: np.ndarray | None = None, step_file: bool = False, close: bool = False,
) -> dict[str, Any]:
    """Write a fit's files; return what the mesh (and STEP file) hold, for the report."""
    surface = result.surface
    write_surface_json(surface, outdir / "surface.json")
    write_surface_obj(surface, outdir / "surface.obj")
    step = default_mesh_step(result.grid) if mesh_step is None else mesh_step
    if close:
        vertices, triangles = closed_mesh(result, step=step)
    else:
        vertices, triangles = result.tessellate(step=step)
    write_mesh(vertices, triangles, outdir / f"mesh.{mesh_format}")
    info: dict[str, Any] = {"file": f"mesh.{mesh_format}", "vertices": len(vertices), "triangles": len(triangles),
                            **mesh_measures(vertices, triangles)}
    if step_file:
        summary = write_step(surface.oriented_nets(), outdir / "surface.step", units=result.grid.units)
        info["step"] = {**asdict(summary), "path": summary.path.name}
    write_preview(result, outdir / "preview.png", cloud=cloud, title=f"{surface.patch_count} patches")
    return info
