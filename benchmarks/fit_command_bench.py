"""``lasersurf fit`` end to end: what a user waits for, against ``import numpy, cv2`` and a baseline checkout.

Run: ``.venv/bin/python -m benchmarks fit_command_bench``. The command on the 69 x 120 vase
(``builtin:vase``) and on the 1000 x 1000 vase (a grid file written first), threshold 0.05, in a
fresh interpreter each time, :data:`REPEATS` times, interleaved with ``python -c "import numpy,
cv2"`` (the start-up baseline of :mod:`benchmarks.startup_bench`) and, with
``DEMO_BASELINE=/path/to/checkout`` (the baseline checkout of :mod:`benchmarks.demo_bench`, with its
own ``.venv``), the same command of that checkout, so all see the same load. Wall time and CPU
time (user + system of the child), best and worst; the fit's own time is the ``seconds`` of its
``report.json`` (fit and outputs), the rest is start-up, imports and reading the grid.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchmarks.startup_bench import child_seconds
from lasersurf.fitting.grid_io import write_grid
from lasersurf.fitting.synthetic import vase

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3
THRESHOLD = 0.05


def _fit(checkout: Path, grid: str, out: Path) -> dict[str, float]:
    command = [str(checkout / ".venv" / "bin" / "lasersurf"), "-q", "fit", grid, "-o", str(out), "--overwrite",
               "--threshold", str(THRESHOLD)]
    wall, cpu = child_seconds(command, checkout)
    report = json.loads((out / "report.json").read_text())
    return {"wall_s": wall, "cpu_s": cpu, "fit_and_outputs_s": report["seconds"],
            "patches": report["final"]["patches"]}


def _summary(runs: list[dict[str, float]]) -> dict[str, Any]:
    walls = [r["wall_s"] for r in runs]
    return {"wall_s": min(walls), "wall_s_range": [min(walls), max(walls)], "cpu_s": min(r["cpu_s"] for r in runs),
            "fit_and_outputs_s": min(r["fit_and_outputs_s"] for r in runs), "patches": runs[0]["patches"]}


def main() -> dict[str, Any]:
    baseline = os.environ.get("DEMO_BASELINE")
    sides = {"now": ROOT} | ({"before": Path(baseline).resolve()} if baseline else {})
    figures: dict[str, Any] = {"load": os.getloadavg()[0], "repeats": REPEATS, "threshold": THRESHOLD}
    if baseline:
        figures["before_checkout"] = baseline
    with tempfile.TemporaryDirectory() as folder:
        big = Path(folder) / "vase1000.npz"
        write_grid(vase(rows=1000, cols=1000), big)
        for name, grid in (("69 x 120 vase", "builtin:vase"), ("1000 x 1000 vase", str(big))):
            runs: dict[str, list[dict[str, float]]] = {side: [] for side in sides}
            imports: list[tuple[float, float]] = []
            for _ in range(REPEATS):
                imports.append(child_seconds([sys.executable, "-c", "import numpy, cv2"], ROOT))
                for side, checkout in sides.items():
                    runs[side].append(_fit(checkout, grid, Path(folder) / side))
            entry: dict[str, Any] = {side: _summary(r) for side, r in runs.items()}
            entry["import_numpy_cv2_wall_s"] = min(w for w, _ in imports)
            now = entry["now"]
            entry["ratio_wall_to_import"] = now["wall_s"] / entry["import_numpy_cv2_wall_s"]
            line = (f"{name}: lasersurf fit {now['wall_s']:.2f}-{now['wall_s_range'][1]:.2f} s wall, {now['cpu_s']:.2f} "
                    f"CPU-s, of which fit and outputs {now['fit_and_outputs_s']:.2f} s; {entry['ratio_wall_to_import']:.1f}x "
                    f"import numpy, cv2 ({entry['import_numpy_cv2_wall_s']:.2f} s)")
            if baseline:
                before = entry["before"]
                entry["ratio_wall_before_over_now"] = before["wall_s"] / now["wall_s"]
                line += (f"; before {before['wall_s']:.2f}-{before['wall_s_range'][1]:.2f} s wall (fit and outputs "
                         f"{before['fit_and_outputs_s']:.2f} s): {entry['ratio_wall_before_over_now']:.2f}x")
            print(f"{line} (load {os.getloadavg()[0]:.1f})")
            figures[name] = entry
    return figures


if __name__ == "__main__":
    main()
