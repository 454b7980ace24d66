"""``preview.png`` of a 10 000-patch surface: time of ``write_preview`` (target <= 0.5 s).

Run: ``.venv/bin/python -m benchmarks preview_bench``. The surface is the built-in vase grid
(100 x 100 samples, periodic) fitted with 99 x 100 initial squares and no subdivision: 9 900
patches, with its 10 000 samples as the cloud panel. Baseline in the same run: encoding the
preview image itself as PNG (what writing any preview costs at least). Best of ``REPEATS``, and
where the time goes (cProfile of one more call, the top functions by own time).
"""

from __future__ import annotations

import cProfile
import os
import pstats
import tempfile
import time
from pathlib import Path

import cv2

from lasersurf.fitting import fit
from lasersurf.fitting.preview import write_preview
from lasersurf.fitting.synthetic import vase

REPEATS = 5
TARGET_S = 0.5


def main() -> dict:
    grid = vase(rows=100, cols=100)
    start = time.perf_counter()
    result = fit(grid, threshold=1e-3, initial=(99, 100), max_depth=0)
    fit_s = time.perf_counter() - start
    cloud = grid.points[grid.valid]
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "preview.png"
        write_preview(result, path, cloud=cloud)  # warm caches (the result's lazy fields)
        image = cv2.imread(str(path))
        times, cpu, encodes = [], [], []
        for _ in range(REPEATS):
            start, start_cpu = time.perf_counter(), time.process_time()
            write_preview(result, path, cloud=cloud)
            times.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
            start = time.perf_counter()
            cv2.imencode(".png", image)
            encodes.append(time.perf_counter() - start)
        profile = cProfile.Profile()
        profile.runcall(write_preview, result, path, cloud=cloud)
    stats = pstats.Stats(profile)
    top = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:5]  # type: ignore[attr-defined]
    hot = [{"function": f"{Path(f).name}:{line}({fn})", "calls": nc, "own_s": round(tt, 3)}
           for (f, line, fn), (_, nc, tt, _, _) in top]
    best, base = min(times), min(encodes)
    print(f"load {load:.1f}; fit of {result.surface.patch_count} patches {fit_s:.1f} s (not timed)")
    print(f"  write_preview {best:.3f} s (range {best:.3f}-{max(times):.3f}), target {TARGET_S} s; "
          f"CPU {min(cpu):.3f} s; PNG encode of the {image.shape[1]}x{image.shape[0]} image {base:.3f} s ({best / base:.0f}x)")
    for h in hot:
        print(f"  {h['own_s']:6.3f} s own, {h['calls']:6d} calls  {h['function']}")
    return {"patches": result.surface.patch_count, "seconds": best, "max_seconds": max(times), "cpu_s": min(cpu), "target_s": TARGET_S,
            "png_encode_s": base, "ratio_to_encode": best / base, "load": load, "hot": hot}


if __name__ == "__main__":
    main()
