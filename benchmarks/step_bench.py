"""STEP export benchmark: write and read time, file size of the bunny range grid's 7104-patch fit.

Baselines in the same run: the fit itself and ``write_surface_json`` of the same surface.
Run: ``.venv/bin/python -m benchmarks step_bench`` (needs the extra ``cad``; ``make setup`` installs it).
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
import time
from pathlib import Path

from lasersurf.fitting import fit
from lasersurf.fitting.grid_io import read_grid
from lasersurf.fitting.surface_io import write_surface_json

BUNNY = Path(__file__).resolve().parents[1] / "tests" / "data" / "stanford-bunny-range" / "bun000.ply"
THRESHOLD = 0.0005  # m
REPEAT = 3


def _timed(call, repeat: int = REPEAT) -> tuple[list[float], object]:
    seconds, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = call()
        seconds.append(time.perf_counter() - start)
    return seconds, result


def _range(seconds: list[float]) -> str:
    return f"{min(seconds):.2f}-{max(seconds):.2f} s"


def main() -> dict:
    if importlib.util.find_spec("OCP") is None:
        print("OCP not installed: no STEP benchmark (pip install -e '.[cad]', or make setup)")
        return {"skipped": "OCP not installed"}
    from lasersurf.fitting.step_export import read_step, write_step

    print(f"load average {os.getloadavg()[0]:.1f} (2 cores shared)")
    grid = read_grid(BUNNY)
    fit_s, result = _timed(lambda: fit(grid, threshold=THRESHOLD))
    surface = result.surface
    with tempfile.TemporaryDirectory() as tmp:
        json_path, step_path = Path(tmp) / "surface.json", Path(tmp) / "surface.step"
        json_s, _ = _timed(lambda: write_surface_json(surface, json_path))
        step_s, summary = _timed(lambda: write_step(surface.control_nets, step_path, units=surface.units))
        read_s, contents = _timed(lambda: read_step(step_path), repeat=1)
        json_mb = json_path.stat().st_size / 1e6
    print(f"bun000.ply at {THRESHOLD} m: {surface.patch_count} patches; best of {REPEAT}, range:")
    print(f"  fit                 {_range(fit_s)}")
    print(f"  surface.json        {_range(json_s)}, {json_mb:.1f} MB")
    print(
        f"  surface.step        {_range(step_s)}, {summary.size / 1e6:.1f} MB; {summary.shells} shell(s), "
        f"{summary.free_edges} free edges, tolerance {summary.tolerance:.3g} {summary.units}"
    )
    print(f"  read back (OCCT)    {_range(read_s)}, {len(contents.faces)} faces")
    print(
        f"  ratios (best): step / fit {min(step_s) / min(fit_s):.1f}x, "
        f"step / json {min(step_s) / min(json_s):.0f}x; load now {os.getloadavg()[0]:.1f}"
    )
    return {"patches": surface.patch_count, "fit_seconds": [min(fit_s), max(fit_s)], "json_seconds": [min(json_s), max(json_s)],
            "json_mb": json_mb, "step_seconds": [min(step_s), max(step_s)], "step_mb": summary.size / 1e6, "shells": summary.shells,
            "free_edges": summary.free_edges, "read_seconds": min(read_s), "faces": len(contents.faces),
            "step_over_fit": min(step_s) / min(fit_s), "step_over_json": min(step_s) / min(json_s), "load_after": os.getloadavg()[0]}


if __name__ == "__main__":
    main()
