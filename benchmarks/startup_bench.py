"""Command start-up: ``lasersurf --help`` and ``lasersurf CMD --help`` against ``import numpy, cv2``.

Run: ``.venv/bin/python -m benchmarks startup_bench``. Each command line runs in a fresh interpreter
(``python -m lasersurf ...``), interleaved with the baseline ``python -c "import numpy, cv2"`` so
both see the same load; the figures are the best of ``REPEATS`` runs of each, wall time and CPU
time (user + system of the child: on a shared, loaded machine the steadier of the two), and the
ratios best to best (target: <= 1.5x for every command).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from lasersurf.cli import COMMANDS

REPEATS = 5
TARGET = 1.5
BASELINE = "python -c 'import numpy, cv2'"


def _seconds(args: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds of ``python ARGS`` in a fresh process."""
    start = time.perf_counter()
    child = subprocess.Popen([sys.executable, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - start
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise subprocess.CalledProcessError(child.returncode, args)
    return wall, usage.ru_utime + usage.ru_stime


def main() -> dict:
    lines = {"lasersurf --help": ["-m", "lasersurf", "--help"]}
    lines |= {f"lasersurf {name} --help": ["-m", "lasersurf", name, "--help"] for name in COMMANDS}
    baseline = ["-c", "import numpy, cv2"]
    load = os.getloadavg()[0]
    times: dict[str, list[tuple[float, float]]] = {"baseline": [], **{k: [] for k in lines}}
    for _ in range(REPEATS):
        for key, args in lines.items():
            times["baseline"].append(_seconds(baseline))
            times[key].append(_seconds(args))
    wall0 = min(w for w, _ in times["baseline"])
    cpu0 = min(c for _, c in times["baseline"])
    print(f"load {load:.1f} -> {os.getloadavg()[0]:.1f}; best of {REPEATS}, wall and CPU seconds")
    print(f"  {BASELINE:28s} wall {wall0:5.2f} s (max {max(w for w, _ in times['baseline']):.2f})"
          f"  CPU {cpu0:5.2f} s")
    results = {"baseline_wall_s": wall0, "baseline_cpu_s": cpu0, "load": load, "target_ratio": TARGET, "commands": {}}
    for key in lines:
        wall = min(w for w, _ in times[key])
        cpu = min(c for _, c in times[key])
        over = "" if max(wall / wall0, cpu / cpu0) <= TARGET else "  over target"
        results["commands"][key] = {"wall_s": wall, "max_wall_s": max(w for w, _ in times[key]), "cpu_s": cpu,
                                    "wall_ratio": wall / wall0, "cpu_ratio": cpu / cpu0}
        print(f"  {key:28s} wall {wall:5.2f} s (max {max(w for w, _ in times[key]):.2f}) {wall / wall0:4.1f}x"
              f"  CPU {cpu:5.2f} s {cpu / cpu0:4.1f}x{over}")
    return results


if __name__ == "__main__":
    main()
