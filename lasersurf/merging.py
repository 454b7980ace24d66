"""Wiring of ``lasersurf merge``: scans of one object in several poses -> one cloud and a Poisson mesh.

Each input is the output folder of a scan or replay (its ``cloud.ply``, with normals). The first
is the reference frame; every other scan is registered onto the cloud merged so far
(:func:`lasersurf.triangulation.registration.register`: FPFH + RANSAC, then point-to-plane ICP),
moved and added. Outputs in ``OUTDIR``: ``cloud.ply`` (every scan's points, normals and colours in
the reference frame), ``mesh_poisson.ply`` and ``report.json`` (last: each registration's
transform, RMS and overlap). When the reference is a simulated scan (its ``ground_truth/object.ply``),
the report's ``accuracy`` gives the merged cloud's and mesh's distances to that true object and the
share of its surface the scans cover (its vertices within ``COVERED_MM`` of a point), the
reference alone and merged.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from lasersurf.config import ConfigError
from lasersurf.fitting_outputs import write_report
from lasersurf.scanning import POISSON_FILE, distance_stats, write_poisson
from lasersurf.triangulation.grid_builder import write_cloud_ply
from lasersurf.triangulation.registration import RegistrationOptions, register, transform_cloud

log = logging.getLogger("lasersurf")


COVERED_MM = 0.5


class MergeInputError(ConfigError):
    """An input that is not a scan's output folder with an oriented cloud."""


def read_scan_cloud(scan: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``scan/cloud.ply`` (or the ``.ply`` file given): points (N, 3), normals (N, 3), colours (N, 3) uint8."""
    path = scan if scan.suffix.lower() == ".ply" else scan / "cloud.ply"
    if not path.is_file():
        raise MergeInputError(f"{scan}: no {path.name} here; expected the output folder of lasersurf scan or replay")
    cloud = o3d.io.read_point_cloud(str(path))  # type: ignore[arg-type]  # open3d's stubs miss str paths
    if not cloud.has_points():
        raise MergeInputError(f"{path}: open3d read no points from this file")
    if not cloud.has_normals():
        raise MergeInputError(f"{path}: the cloud has no normals (written by an older lasersurf); replay its session "
                              "into a new folder (lasersurf replay SESSION -o NEW) and merge that")
    colours = (np.round(np.asarray(cloud.colors) * 255).astype(np.uint8) if cloud.has_colors()
               else np.full((len(cloud.points), 3), 200, np.uint8))
    return np.asarray(cloud.points).copy(), np.asarray(cloud.normals).copy(), colours


def merge_scans(
    scans: Sequence[Path], outdir: Path, *, options: RegistrationOptions | None = None, poisson: bool = True,
    poisson_depth: int = 8, poisson_trim: float = 0.02,
) -> dict[str, Any]:
    """What ``lasersurf merge`` does: register ``scans[1:]`` onto ``scans[0]``, write the merged outputs.

    Returns
    -------
    dict
        The report (as written to ``report.json``).
    """
    opt = options or RegistrationOptions()
    if len(scans) < 2:
        raise MergeInputError(f"expected at least two scans to merge, got {len(scans)}")
    out = outdir.resolve()
    for s in scans:
        if Path(s).resolve() in (out, *out.parents):
            raise MergeInputError(f"-o {outdir}: the output folder must not be (or hold) one of the scans ({s})")
    clouds = [read_scan_cloud(Path(s)) for s in scans]  # every input checked before any work
    t0 = time.perf_counter()
    points, normals, colours = (list(x) for x in zip(clouds[0]))
    registrations = []
    for scan, (p, n, c) in zip(scans[1:], clouds[1:]):
        r = register(p, n, np.concatenate(points), np.concatenate(normals), opt)
        moved_p, moved_n = transform_cloud(r.transform, p, n)
        points.append(moved_p)
        normals.append(moved_n)
        colours.append(c)
        registrations.append({"scan": str(scan), **r.report()})
        log.info("%s onto %s: rotated %.2f deg, moved %s mm; RMS %.3g mm over %.0f %% of its points", scan, scans[0],
                 r.rotation_deg, np.array2string(r.transform[:3, 3], precision=2), r.rms, 100 * r.overlap)
    seconds = {"registration": time.perf_counter() - t0}
    merged_p, merged_n, merged_c = np.concatenate(points), np.concatenate(normals), np.concatenate(colours)
    outdir.mkdir(parents=True, exist_ok=True)
    write_cloud_ply(outdir / "cloud.ply", merged_p, merged_c, merged_n)
    report: dict[str, Any] = {"merge": {
        "reference": str(scans[0]), "registrations": registrations, "points": int(len(merged_p)),
        "points_per_scan": [int(len(c[0])) for c in clouds], "voxel_mm": opt.voxel, "seed": opt.seed,
        "seconds": seconds,
    }}
    mesh = None
    if poisson:
        t1 = time.perf_counter()
        mesh = write_poisson(outdir, merged_p, merged_n, depth=poisson_depth, trim=poisson_trim)
        report["poisson"] = {"file": POISSON_FILE, **mesh.report()}
        seconds["poisson"] = time.perf_counter() - t1
    truth_path = Path(scans[0]) / "ground_truth" / "object.ply"
    if truth_path.is_file():
        truth = o3d.io.read_triangle_mesh(str(truth_path))  # type: ignore[arg-type]  # open3d's stubs miss str paths
        report["accuracy"] = merged_accuracy(truth, points[0], merged_p, None if mesh is None else mesh.vertices)
        report["accuracy"]["truth"] = str(truth_path)
    write_report(outdir, report)
    return report


def coverage(truth: o3d.geometry.TriangleMesh, points: np.ndarray, *, within: float = COVERED_MM) -> float:
    """Share of the true object's vertices within ``within`` mm of a point of the cloud (the part of
    its surface the scans saw; its vertices are about evenly spread)."""
    d, _ = cKDTree(np.asarray(points)).query(np.asarray(truth.vertices), distance_upper_bound=within)
    return float(np.mean(np.isfinite(d)))


def merged_accuracy(truth: o3d.geometry.TriangleMesh, reference: np.ndarray, merged: np.ndarray,
                    mesh_vertices: np.ndarray | None) -> dict[str, Any]:
    """Distances of the merged cloud (and mesh) to the reference scan's true object; coverage of
    its surface by the reference scan alone and by all scans merged."""
    out: dict[str, Any] = {"units": "mm", "cloud": distance_stats(truth, merged),
                           "coverage_within_mm": COVERED_MM,
                           "coverage": {"reference": round(coverage(truth, reference), 4),
                                        "merged": round(coverage(truth, merged), 4)}}
    if mesh_vertices is not None:
        out["poisson"] = distance_stats(truth, mesh_vertices)
    return out
