"""Fitting benchmark: wall time and peak memory of ``fitting.fit``, against the fit before issue 10
and against geomdl.

Run: ``.venv/bin/python -m benchmarks fit_bench`` (geomdl comparison when geomdl is installed;
``make bench`` installs it).

- The 69 x 120 and 400 x 512 vases at 0.05: today's fit against the package before issue 10's
  exact distance (:mod:`benchmarks.baseline`, from git), alternating runs in this process; the
  ratio is of the best times (issue 10: not slower than before).
- The 1000 x 1000 vase at 0.05 in a fresh process: wall and CPU time of the fit and its report,
  peak RSS of the whole process (issue 14: <= 3 s and <= 1 GB on 2 cores), then the time of the
  exact distance of every sample (``FitResult.errors``, computed on first use); alternating with
  the same in a fresh process of the package before issue 10, for a ratio in the same run.
- geomdl's ``approximate_surface`` on the 69 x 120 vase at three control grids against ours at a
  threshold of geomdl's max error, both errors the exact closest-point distance (issue 14:
  >= 200x at equal or lower max error).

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
        "unaccepted": final["unaccepted"],
        "control_points": len(np.unique(result.control_nets.reshape(-1, 3), axis=0)),
    }


def geomdl_fit(grid: Grid, control: tuple[int, int], *, repeat: int = 2) -> dict:
    """geomdl's least-squares B-spline approximation (NURBS Book A9.7) with ``control`` points:
    best time of ``repeat``, and its exact max distance to the samples (:func:`exact_max`)."""
    from geomdl import fitting as gfit

    points = grid.points
    if grid.periodic:
        points = np.concatenate([points, points[:, :1]], axis=1)  # geomdl has no periodic surfaces
    rows, cols = points.shape[:2]
    flat = points.reshape(-1, 3).tolist()
    seconds = []
    for _ in range(repeat):
        start = time.perf_counter()
        surf = gfit.approximate_surface(flat, rows, cols, 3, 3, ctrlpts_size_u=control[0], ctrlpts_size_v=control[1])
        seconds.append(time.perf_counter() - start)
    uk, vl = gfit.compute_params_surface(flat, rows, cols)  # geomdl's own parameters of the data
    uu, vv = np.meshgrid(uk, vl, indexing="ij")
    evaluated = np.array(surf.evaluate_list(list(zip(uu.ravel(), vv.ravel()))))
    samples = points.reshape(-1, 3)
    parametric = np.linalg.norm(evaluated - samples, axis=1)
    return {
        "seconds": min(seconds), "control_points": control[0] * control[1],
        "max_parametric_error": float(parametric.max()),
        "max_error": exact_max(bezier_nets(surf), samples, parametric),
    }


def bezier_nets(surf) -> np.ndarray:
    """``(P, 4, 4, 3)``: the bicubic Bezier patches of a geomdl B-spline surface, one per knot
    span: its points at 4 x 4 parameters of the span, through the inverse of the Bernstein
    matrix (exact: the surface is one bicubic polynomial on each span)."""
    from lasersurf.fitting.surface import bernstein

    ku = np.unique(surf.knotvector_u)
    kv = np.unique(surf.knotvector_v)
    t = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
    inverse = np.linalg.inv(bernstein(t)[0])
    pu = (ku[:-1, None] + t[None, :] * np.diff(ku)[:, None]).ravel()
    pv = (kv[:-1, None] + t[None, :] * np.diff(kv)[:, None]).ravel()
    uu, vv = np.meshgrid(np.clip(pu, 0, 1), np.clip(pv, 0, 1), indexing="ij")
    values = np.array(surf.evaluate_list(list(zip(uu.ravel(), vv.ravel()))))
    values = values.reshape(len(ku) - 1, 4, len(kv) - 1, 4, 3).transpose(0, 2, 1, 3, 4)
    return np.einsum("ia,uvabk,jb->uvijk", inverse, values, inverse).reshape(-1, 4, 4, 3)


def exact_max(nets: np.ndarray, samples: np.ndarray, bounds: np.ndarray) -> float:
    """The largest exact closest-point distance of ``samples`` to the patches ``nets``, by the fit's
    own projection (:func:`lasersurf.fitting.closest.project`, projected Newton with its
    first-order test) from the nearest point of a 24 x 24 lattice of every patch whose control-net
    box is nearer than the sample's bound. Samples go in decreasing order of their bounds (each
    an upper bound of the exact distance) until no bound left exceeds the largest found."""
    from lasersurf.fitting.closest import FINE_LATTICE, lattice_seeds, project

    lo = nets.reshape(len(nets), -1, 3).min(axis=1)
    hi = nets.reshape(len(nets), -1, 3).max(axis=1)
    scale = float(np.linalg.norm(hi.max(axis=0) - lo.min(axis=0)))
    order = np.argsort(-bounds)
    found = -np.inf
    for start in range(0, len(order), 64):
        batch = order[start:start + 64]
        if bounds[batch[0]] <= found:
            break
        x = samples[batch]
        gap = np.maximum(lo[None] - x[:, None], 0.0) + np.maximum(x[:, None] - hi[None], 0.0)
        sample, patch = np.nonzero(np.linalg.norm(gap, axis=2) <= bounds[batch][:, None])
        u0, v0, _ = lattice_seeds(nets, patch, x[sample], size=FINE_LATTICE)
        _, _, distance, _, _ = project(nets, patch, x[sample], u0, v0, scale=scale)
        best = np.minimum(np.full(len(batch), np.inf), bounds[batch])
        np.minimum.at(best, sample, distance)
        found = max(found, float(best.max()))
    return found


def compare_with_geomdl(grid: Grid) -> list[dict] | None:
    """geomdl at a few control grids against ours at a threshold of geomdl's exact max error.

    Both errors are the exact closest-point distance (the report's for ours, :func:`exact_max`
    for geomdl's); ours at ``threshold`` = geomdl's max error has a max error no larger (every
    square accepted within it), so the speed-up is at equal or lower max error.
    """
    if importlib.util.find_spec("geomdl") is None:
        print("geomdl not installed: no comparison (pip install geomdl, or make bench)")
        return None
    rows, cols = grid.shape
    out = []
    for scale in (0.2, 0.3, 0.4):
        control = (max(4, round(rows * scale)), max(4, round(cols * scale)))
        theirs = geomdl_fit(grid, control)
        ours = measure(grid, theirs["max_error"], repeat=5)
        assert ours["max_error"] <= theirs["max_error"] and ours["unaccepted"] == 0
        row = {
            "threshold": theirs["max_error"], "seconds": ours["seconds"], "control_points": ours["control_points"],
            "patches": ours["patches"], "max_error": ours["max_error"],
            "max_parametric_error": ours["max_parametric_error"], "geomdl_seconds": theirs["seconds"],
            "geomdl_control_points": theirs["control_points"], "geomdl_max_error": theirs["max_error"],
            "geomdl_max_parametric_error": theirs["max_parametric_error"],
            "speedup": theirs["seconds"] / ours["seconds"],
        }
        print(
            f"geomdl approximate_surface {control[0]} x {control[1]} = {theirs['control_points']} control points: "
            f"{theirs['seconds']:.3f} s, max error {theirs['max_error']:.4g} (at its parameters "
            f"{theirs['max_parametric_error']:.4g}); lasersurf at that threshold: {ours['seconds']:.4f} s, "
            f"{ours['patches']} patches, {ours['control_points']} distinct control points, max error "
            f"{ours['max_error']:.4g} (at its parameters {ours['max_parametric_error']:.4g}); "
            f"speed-up {row['speedup']:.1f}x (load {os.getloadavg()[0]:.1f})"
        )
        out.append(row)
    return out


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
import sys, time
sys.path.insert(0, {path!r})
from {package} import fit
from {package}.synthetic import vase
grid = vase(rows={rows}, cols={cols})
start, cpu = time.perf_counter(), time.process_time()
result = fit(grid, threshold={threshold})
final = result.report()["final"]
seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
# the new process's own peak (VmHWM): getrusage's ru_maxrss keeps the parent's peak across exec
rss = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(seconds, cpu, rss, final["patches"], final["max_error"])
if {exact}:
    start = time.perf_counter()
    result.errors
    every = time.perf_counter() - start
    print(final["not_converged"], final["unaccepted"], final["exact_samples"], every)
"""


def fresh_process(rows: int, cols: int, threshold: float, *, base: Path | None = None) -> dict:
    """One fit and its report in a new interpreter: wall and CPU time, the process's peak RSS
    (imports included; VmHWM, Linux); then, apart, the exact distance of every sample
    (``FitResult.errors``). With ``base`` (the folder :func:`benchmarks.baseline.load` wrote),
    the baseline package's fit and report instead (its max error is its own measure)."""
    package, path = ("lasersurf.fitting", "") if base is None else (baseline.NAME, str(base))
    out = subprocess.run(
        [sys.executable, "-c",
         _ONE_FIT.format(path=path, package=package, rows=rows, cols=cols, threshold=threshold, exact=base is None)],
        capture_output=True, text=True, check=True,
    ).stdout.split()
    seconds, cpu, rss_kb, patches, max_error = out[:5]
    figures = {"seconds": float(seconds), "cpu_seconds": float(cpu), "peak_rss_gb": int(rss_kb) / 2**20,
               "patches": int(patches), "max_error": float(max_error)}
    which = "today" if base is None else "before issue 10"
    line = (f"{rows} x {cols} vase at {threshold}, fresh process, {which}: fit and report {float(seconds):.2f} s wall "
            f"({float(cpu):.2f} CPU-s), peak RSS {int(rss_kb) / 2**20:.2f} GB (load {os.getloadavg()[0]:.1f}; "
            f"{patches} patches, max error {float(max_error):.4g}")
    if base is None:
        not_converged, unaccepted, exact, every = out[5:]
        figures.update(not_converged=int(not_converged), exact_samples=int(exact),
                       every_sample_exact_seconds=float(every))
        line += (f", {exact} samples measured exactly, {not_converged} not converged, {unaccepted} unaccepted); "
                 f"the exact distance of every sample after: {float(every):.2f} s")
    else:
        line += ", by its own measure)"
    print(line)
    return figures


def fresh_against_baseline(rows: int, cols: int, threshold: float, base: Path | None, *, repeat: int = 2) -> dict:
    """:func:`fresh_process` ``repeat`` times, alternating with the baseline's (when there is
    one); the ratio is of the best wall times."""
    today, before = [], []
    for _ in range(repeat):
        if base is not None:
            before.append(fresh_process(rows, cols, threshold, base=base))
        today.append(fresh_process(rows, cols, threshold))
    out: dict = {"today": today}
    if before:
        ratio = min(r["seconds"] for r in today) / min(r["seconds"] for r in before)
        print(f"{rows} x {cols} vase, fresh process: best wall time today / before issue 10 = {ratio:.3f}")
        out.update(before_issue_10=before, ratio=ratio)
    return out


def main() -> dict:
    figures: dict = {}
    with tempfile.TemporaryDirectory() as folder:
        base = baseline.load(Path(folder))
        if base is not None:
            for rows, cols in ((69, 120), (400, 512)):
                figures[f"vase_{rows}x{cols}_against_before_issue_10"] = against_baseline(rows, cols, 0.05, base)
        figures["vase_1000x1000_fresh_process"] = fresh_against_baseline(
            1000, 1000, 0.05, None if base is None else Path(folder)
        )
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
    figures["geomdl_69x120_vase"] = compare_with_geomdl(vase(rows=69, cols=120))
    return figures


if __name__ == "__main__":
    main()
