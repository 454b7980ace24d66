"""Surface targets of issue 10 on real and simulated shapes, checked with independent measures.

``python -m benchmarks surface_bench`` (about 20 min on 2 busy cores: the simulated scan is the
full-size Ciclop, 200 steps):

- ``bun000.ply`` (a real Cyberware range grid) at 0.5 mm with default options: the fraction of the
  fitted samples within the threshold, the vertices as a fraction of the samples, the report's
  maximum, and the distance of the emitted surface to the scanner's own mesh of the samples
  (open3d ray casting);
- a simulated 200-step scan of the ``animal`` figure (not star-shaped), default noise and options:
  the cloud's and the surface's distances to the true object (open3d ray casting), and the
  fraction of mesh faces whose normal agrees with the true object's there.

The grids of the merged and per-laser cases are compared too (the merged grid against the better
laser's).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from lasersurf.config import ScannerConfig
from lasersurf.fitting import fit
from lasersurf.fitting.grid_io import read_grid
from lasersurf.scanning import simulated_scan

BUNNY = Path(__file__).resolve().parents[1] / "tests" / "data" / "stanford-bunny-range" / "bun000.ply"


def _scene(vertices: np.ndarray, triangles: np.ndarray, centre: np.ndarray) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor((vertices - centre).astype(np.float32)),  # type: ignore[call-overload]
        o3d.core.Tensor(triangles.astype(np.uint32)),  # type: ignore[call-overload]
    )
    return scene


def _distance(scene: o3d.t.geometry.RaycastingScene, points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    query = o3d.core.Tensor((points - centre).astype(np.float32))  # type: ignore[call-overload]
    return scene.compute_distance(query).numpy().astype(np.float64)


def bunny() -> dict:
    grid = read_grid(BUNNY)
    start = time.perf_counter()
    result = fit(grid, threshold=0.0005)
    seconds = time.perf_counter() - start
    final = result.report()["final"]
    fitted = result.fitted
    within = float(np.mean(result.errors[fitted] <= 0.0005))
    rows, cols = grid.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    v = grid.valid
    one = v[:-1, :-1] & v[:-1, 1:] & v[1:, :-1]
    two = v[1:, 1:] & v[:-1, 1:] & v[1:, :-1]
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    tri = np.concatenate([np.stack([a[one], b[one], c[one]], 1), np.stack([b[two], d[two], c[two]], 1)])
    centre = grid.points[v].mean(axis=0)
    scene = _scene(np.nan_to_num(grid.points.reshape(-1, 3)), tri, centre)
    t = np.linspace(0, 1, 7)
    uu, vv = (x.ravel() for x in np.meshgrid(t, t, indexing="ij"))
    p = np.repeat(np.arange(result.surface.patch_count), len(uu))
    points = result.surface.evaluate(p, np.tile(uu, result.surface.patch_count), np.tile(vv, result.surface.patch_count))[0]
    stray = _distance(scene, points, centre)
    print(
        f"bun000.ply at 0.5 mm: {seconds:.1f} s, {final['patches']} patches, {final['vertices']} vertices "
        f"({100 * final['vertex_fraction']:.2f} % of {final['fitted_samples']} fitted samples), "
        f"{100 * within:.2f} % within the threshold, max {1000 * final['max_error']:.3f} mm, "
        f"rejected {result.report()['cuts']['rejected_samples']}; surface to the data's mesh: "
        f"max {1000 * stray.max():.3f} mm, p99.9 {1000 * np.percentile(stray, 99.9):.3f} mm"
    )
    return {"seconds": seconds, "patches": final["patches"], "vertices": final["vertices"], "vertex_fraction": final["vertex_fraction"],
            "within_threshold": within, "max_error_mm": 1000 * final["max_error"], "rejected": result.report()["cuts"]["rejected_samples"],
            "surface_to_mesh_max_mm": 1000 * float(stray.max()), "surface_to_mesh_p999_mm": 1000 * float(np.percentile(stray, 99.9))}


def _merge_on_common_support(scene: o3d.t.geometry.RaycastingScene, centre: np.ndarray,
                             samples: dict[str, np.ndarray], radius: float = 0.5) -> dict:
    """The merged grid against each laser where both lasers saw the object.

    The merged grid also holds what only one laser sees (grazing, noisier), so its RMS over all
    samples compares different supports; here only the samples (merged, and each laser's) that
    have a sample of both lasers within ``radius`` mm.
    """
    trees = {k: cKDTree(samples[k]) for k in ("grid_laser1", "grid_laser2")}
    line, figures = [], {}
    for name, pts in samples.items():
        others = [t for k, t in trees.items() if k != name]
        common = np.logical_and.reduce([t.query(pts)[0] < radius for t in others])
        d = _distance(scene, pts[common], centre)
        figures[name] = {"rms_mm": float(np.sqrt(np.mean(d**2))), "p99_mm": float(np.percentile(d, 99)), "samples": int(common.sum())}
        line.append(f"{name} RMS {figures[name]['rms_mm']:.4f} mm, p99 {figures[name]['p99_mm']:.3f} mm ({common.sum()})")
    print(f"animal, where both lasers have a sample within {radius} mm: " + "; ".join(line))
    return figures


def animal(steps: int = 200) -> dict:
    config = ScannerConfig()
    config = config.override("simulation", object="animal").override("plan", steps_per_revolution=steps)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        start = time.perf_counter()
        report = simulated_scan(config, out, progress=False)
        seconds = time.perf_counter() - start
        truth = o3d.io.read_triangle_mesh(str(out / "ground_truth" / "object.ply"))
        tv, tt = np.asarray(truth.vertices), np.asarray(truth.triangles)
        centre = tv.mean(axis=0)
        scene = _scene(tv, tt, centre)
        grids = {name: read_grid(out / f"{name}.npz") for name in ("grid_laser1", "grid_laser2", "grid")}
        figures: dict = {"steps": steps, "scan_and_fit_seconds": seconds, "grids": {}}
        for name, grid in grids.items():
            d = _distance(scene, grid.points[grid.valid], centre)
            row = figures["grids"][name] = {"samples": grid.valid_count, "rms_mm": float(np.sqrt(np.mean(d**2))),
                                            "p99_mm": float(np.percentile(d, 99))}
            print(f"animal {name}: {grid.valid_count} samples, RMS {row['rms_mm']:.4f} mm, p99 {row['p99_mm']:.3f} mm to the true object")
        figures["common_support"] = _merge_on_common_support(scene, centre, {k: g.points[g.valid] for k, g in grids.items()})
        mesh = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
        mv, mt = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
        cloud = np.asarray(o3d.io.read_point_cloud(str(out / "cloud.ply")).points)
        dc = _distance(scene, cloud, centre)
        ds = _distance(scene, mv, centre)
        a, b, c = (mv[mt[:, k]] for k in range(3))
        q = o3d.core.Tensor(((a + b + c) / 3 - centre).astype(np.float32))  # type: ignore[call-overload]
        normals = scene.compute_closest_points(q)["primitive_normals"].numpy()
        outward = float(np.mean(np.einsum("nk,nk->n", np.cross(b - a, c - a), normals) > 0))
        final = report["fit"]["final"]
        print(
            f"animal, {steps} steps, full-size Ciclop: scan+fit {seconds:.0f} s; cloud p99 {np.percentile(dc, 99):.3f} mm; "
            f"surface RMS {np.sqrt(np.mean(ds**2)):.3f} mm, p99 {np.percentile(ds, 99):.3f} mm "
            f"(<= 1 mm and <= 5x the cloud's); {100 * outward:.1f} % of faces outward; "
            f"{final['over_threshold']} samples over the threshold, warning: {'warning' in report['fit']}"
        )
        figures.update(cloud_p99_mm=float(np.percentile(dc, 99)), surface_rms_mm=float(np.sqrt(np.mean(ds**2))),
                       surface_p99_mm=float(np.percentile(ds, 99)), outward_faces=outward, over_threshold=final["over_threshold"],
                       warning="warning" in report["fit"])
    return figures


def main() -> dict:
    return {"bunny": bunny(), "animal": animal()}


if __name__ == "__main__":
    main()
