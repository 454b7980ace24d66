"""Command start-up: ``lasersurf --help`` and ``lasersurf CMD --help`` against ``import numpy, cv2``.

Run: ``.venv/bin/python -m benchmarks startup_bench``. Each command line runs in a fresh interpreter
(``python -m lasersurf ...``), interleaved with the baseline ``python -c "import numpy, cv2"`` so
both see the same load; the figure is the best of ``REPEATS`` runs of each, and the ratio best to
best (target: <= 1.5x for every command).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from lasersurf.cli import COMMANDS

REPEATS = 5
TARGET = 1.5


def _seconds(args: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, *args], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> dict:
    lines = {"lasersurf --help": ["-m", "lasersurf", "--help"]}
    lines |= {f"lasersurf {name} --help": ["-m", "lasersurf", name, "--help"] for name in COMMANDS}
    baseline = ["-c", "import numpy, cv2"]
    load = os.getloadavg()[0]
    times: dict[str, list[float]] = {"baseline": [], **{k: [] for k in lines}}
    for _ in range(REPEATS):
        for key, args in lines.items():
            times["baseline"].append(_seconds(baseline))
            times[key].append(_seconds(args))
    base = min(times["baseline"])
    print(f"load {load:.1f} -> {os.getloadavg()[0]:.1f}; best of {REPEATS}")
    print(f"  python -c 'import numpy, cv2': {base:.2f} s (range {base:.2f}-{max(times['baseline']):.2f})")
    results = {"baseline_s": base, "load": load, "target_ratio": TARGET, "commands": {}}
    for key in lines:
        best = min(times[key])
        ratio = best / base
        results["commands"][key] = {"seconds": best, "max_seconds": max(times[key]), "ratio": ratio}
        print(f"  {key:28s} {best:5.2f} s (range {best:.2f}-{max(times[key]):.2f}) {ratio:4.1f}x"
              f"{'' if ratio <= TARGET else '  over target'}")
    return results


if __name__ == "__main__":
    main()
