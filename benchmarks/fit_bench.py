"""Fitting benchmark: wall time and peak memory of ``fitting.fit``, against the fit before issue 10
and against geomdl.

Run: ``.venv/bin/python -m benchmarks fit_bench`` (geomdl comparison when geomdl is installed;
``make bench`` installs it).

- The 69 x 120 and 400 x 512 vases at 0.05: today's fit against the package before issue 10's
  exact distance (:mod:`benchmarks.baseline`, from git), alternating runs in this process; the
  ratio is of the best times (issue 10: not slower than before).
- The 1000 x 1000 vase at 0.05 in a fresh process: wall time and peak RSS of the whole process
  (issue 14: <= 3 s and <= 1 GB on 2 cores).

``main()`` returns these figures for ``benchmarks/results.json``.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from types import ModuleType

import numpy as np

from benchmarks import baseline
from lasersurf.fitting import Grid, fit
from lasersurf.fitting.grid_io import read_grid
from lasersurf.fitting.synthetic import vase

BUNNY = Path(__file__).resolve().parents[1] / "tests" / "data" / "stanford-bunny-range" / "bun000.ply"


def measure(grid: Grid, threshold: float, *, repeat: int = 3) -> dict:
    """Best wall time of ``repeat`` fits, then one more fit under tracemalloc for the peak memory.

    Timed runs go without tracemalloc: it slows numpy's allocations and serialises threads.
    """
    seconds = []
    for _ in range(repeat):
        start = time.perf_counter()
        result = fit(grid, threshold=threshold)
        seconds.append(time.perf_counter() - start)
    tracemalloc.start()
    fit(grid, threshold=threshold)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    final = result.report()["final"]
    return {
        "seconds": min(seconds),
        "peak_mb": peak / 2**20,
        "patches": final["patches"],
        "max_error": final["max_error"],
        "max_parametric_error": final["max_parametric_error"],
        "control_points": len(np.unique(result.control_nets.reshape(-1, 3), axis=0)),
    }


def geomdl_fit(grid: Grid, control: tuple[int, int]) -> dict:
    """geomdl's least-squares B-spline approximation (NURBS Book A9.7) with ``control`` points."""
    from geomdl import fitting as gfit

    points = grid.points
    if grid.periodic:
        points = np.concatenate([points, points[:, :1]], axis=1)  # geomdl has no periodic surfaces
    rows, cols = points.shape[:2]
    flat = points.reshape(-1, 3).tolist()
    start = time.perf_counter()
    surf = gfit.approximate_surface(flat, rows, cols, 3, 3, ctrlpts_size_u=control[0], ctrlpts_size_v=control[1])
    seconds = time.perf_counter() - start
    uk, vl = gfit.compute_params_surface(flat, rows, cols)  # geomdl's own parameters of the data
    uu, vv = np.meshgrid(uk, vl, indexing="ij")
    evaluated = np.array(surf.evaluate_list(list(zip(uu.ravel(), vv.ravel()))))
    error = np.linalg.norm(evaluated - points.reshape(-1, 3), axis=1)
    return {"seconds": seconds, "control_points": control[0] * control[1], "max_parametric_error": float(error.max())}


def compare_with_geomdl(grid: Grid, threshold: float) -> dict | None:
    """Ours at ``threshold`` against geomdl with the fewest control points reaching our max error."""
    if importlib.util.find_spec("geomdl") is None:
        print("geomdl not installed: no comparison (pip install geomdl, or make bench)")
        return None
    ours = measure(grid, threshold)
    print(
        f"lasersurf, threshold {threshold}: {ours['seconds']:.4f} s, {ours['patches']} patches, "
        f"{ours['control_points']} distinct control points, max parametric error {ours['max_parametric_error']:.4g}"
    )
    rows, cols = grid.shape
    for scale in (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5):
        control = (max(4, round(rows * scale)), max(4, round(cols * scale)))
        theirs = geomdl_fit(grid, control)
        print(
            f"geomdl approximate_surface {control[0]} x {control[1]} control points: {theirs['seconds']:.3f} s, "
            f"max parametric error {theirs['max_parametric_error']:.4g}"
        )
        if theirs["max_parametric_error"] <= ours["max_parametric_error"]:
            print(f"speed-up at equal or lower max error: {theirs['seconds'] / ours['seconds']:.0f}x")
            return {
                "seconds": ours["seconds"], "control_points": ours["control_points"],
                "max_parametric_error": ours["max_parametric_error"], "geomdl_seconds": theirs["seconds"],
                "geomdl_control_points": theirs["control_points"],
                "geomdl_max_parametric_error": theirs["max_parametric_error"],
                "speedup": theirs["seconds"] / ours["seconds"],
            }
    print("geomdl did not reach our max error on this ladder")
    return None


def against_baseline(rows: int, cols: int, threshold: float, base: ModuleType, *, repeat: int = 3) -> dict:
    """Best and worst of ``repeat`` alternating fits of today's package and the baseline's."""
    grid = vase(rows=rows, cols=cols)
    old_grid = base.synthetic.vase(rows=rows, cols=cols)
    fit(grid, threshold=threshold)  # first calls pay for lazy imports
    base.fit(old_grid, threshold=threshold)
    new, old = [], []
    for _ in range(repeat):
        start = time.perf_counter()
        base.fit(old_grid, threshold=threshold)
        old.append(time.perf_counter() - start)
        start = time.perf_counter()
        result = fit(grid, threshold=threshold)
        new.append(time.perf_counter() - start)
    final = result.report()["final"]
    print(
        f"{rows} x {cols} vase at {threshold}: today {min(new):.3f}-{max(new):.3f} s, before issue 10 "
        f"{min(old):.3f}-{max(old):.3f} s, ratio of the best {min(new) / min(old):.2f} "
        f"(load {os.getloadavg()[0]:.1f}; today {final['patches']} patches, exact max {final['max_error']:.4g})"
    )
    return {
        "seconds": [min(new), max(new)], "before_issue_10_seconds": [min(old), max(old)],
        "ratio": min(new) / min(old), "patches": final["patches"], "max_error": final["max_error"],
    }


_ONE_FIT = """
import resource, sys, time
from lasersurf.fitting import fit
from lasersurf.fitting.synthetic import vase
grid = vase(rows={rows}, cols={cols})
start = time.perf_counter()
result = fit(grid, threshold={threshold})
seconds = time.perf_counter() - start
final = result.report()["final"]
print(seconds, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, final["patches"], final["max_error"],
      final["not_converged"], final["unaccepted"])
"""


def fresh_process(rows: int, cols: int, threshold: float) -> dict:
    """One fit in a new interpreter: its wall time and the process's peak RSS (imports included)."""
    out = subprocess.run(
        [sys.executable, "-c", _ONE_FIT.format(rows=rows, cols=cols, threshold=threshold)],
        capture_output=True, text=True, check=True,
    ).stdout.split()
    seconds, rss_kb, patches, max_error, not_converged, unaccepted = out
    print(
        f"{rows} x {cols} vase at {threshold}, fresh process: fit {float(seconds):.2f} s wall, peak RSS "
        f"{int(rss_kb) / 2**20:.2f} GB (load {os.getloadavg()[0]:.1f}; {patches} patches, exact max "
        f"{float(max_error):.4g}, {not_converged} not converged, {unaccepted} unaccepted)"
    )
    return {"seconds": float(seconds), "peak_rss_gb": int(rss_kb) / 2**20, "patches": int(patches),
            "max_error": float(max_error), "not_converged": int(not_converged)}


def main() -> dict:
    figures: dict = {}
    with tempfile.TemporaryDirectory() as folder:
        base = baseline.load(Path(folder))
        if base is not None:
            for rows, cols in ((69, 120), (400, 512)):
                figures[f"vase_{rows}x{cols}_against_before_issue_10"] = against_baseline(rows, cols, 0.05, base)
    figures["vase_1000x1000_fresh_process"] = [fresh_process(1000, 1000, 0.05) for _ in range(2)]
    cases = [
        ("69 x 120 vase (paper's Victor Hugo size)", vase(rows=69, cols=120), 0.05),
        ("400 x 512 vase", vase(rows=400, cols=512), 0.05),
    ]
    if BUNNY.exists():
        cases.insert(1, ("400 x 512 Stanford bunny (m)", read_grid(BUNNY), 0.0005))
    print("seconds: best of 3 fits; peak MB: numpy's peak allocation (tracemalloc) in a separate fit")
    print(f"{'grid':42s} {'threshold':>9s} {'seconds':>8s} {'peak MB':>8s} {'patches':>8s} {'max err':>10s}")
    for name, grid, threshold in cases:
        m = measure(grid, threshold)
        print(
            f"{name:42s} {threshold:9.4g} {m['seconds']:8.3f} {m['peak_mb']:8.1f} {m['patches']:8d} {m['max_error']:10.4g}"
        )
        figures[name] = {"threshold": threshold, **m}
    figures["geomdl_69x120_vase"] = compare_with_geomdl(vase(rows=69, cols=120), 0.05)
    return figures


if __name__ == "__main__":
    main()
