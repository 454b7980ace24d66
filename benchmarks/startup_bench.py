"""Command start-up: ``lasersurf --help`` and ``lasersurf CMD --help`` against ``import numpy, cv2``.

Run: ``.venv/bin/python -m benchmarks startup_bench``. Each command line runs in a fresh interpreter
(``python -m lasersurf ...``), interleaved with the baseline ``python -c "import numpy, cv2"`` so
both see the same load; the figures are the best of ``REPEATS`` runs of each, wall time and CPU
time (user + system of the child: on a shared, loaded machine the steadier of the two), and the
ratios best to best, each command line's against the ``REPEATS`` baseline runs paired with it (a
best of all the baseline runs would be a best of more tries; target: <= 1.5x for every command).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from lasersurf.cli import COMMANDS

REPEATS = 10
TARGET = 1.5
BASELINE = "python -c 'import numpy, cv2'"


def child_seconds(command: list[str], cwd: Path | None = None) -> tuple[float, float]:
    """Wall and CPU seconds (the child's user + system time) of ``command`` in a fresh process."""
    start = time.perf_counter()
    child = subprocess.Popen(command, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - start
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise subprocess.CalledProcessError(child.returncode, command)
    return wall, usage.ru_utime + usage.ru_stime


def _seconds(args: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds of ``python ARGS`` in a fresh process."""
    return child_seconds([sys.executable, *args])


def main() -> dict:
    lines = {"lasersurf --help": ["-m", "lasersurf", "--help"]}
    lines |= {f"lasersurf {name} --help": ["-m", "lasersurf", name, "--help"] for name in COMMANDS}
    baseline = ["-c", "import numpy, cv2"]
    load = os.getloadavg()[0]
    # per command line, (baseline, command) pairs run one after the other: each command's ratio is to the
    # best of the REPEATS baseline runs paired with it (the same number of tries, under the same load)
    pairs: dict[str, list[tuple[tuple[float, float], tuple[float, float]]]] = {k: [] for k in lines}
    for _ in range(REPEATS):
        for key, args in lines.items():
            pairs[key].append((_seconds(baseline), _seconds(args)))
    every = [b for runs in pairs.values() for b, _ in runs]
    print(f"load {load:.1f} -> {os.getloadavg()[0]:.1f}; best of {REPEATS}, wall and CPU seconds, ratios to the "
          f"best of the {REPEATS} baseline runs paired with each command line")
    print(f"  {BASELINE:28s} wall {min(w for w, _ in every):5.2f} s (max {max(w for w, _ in every):.2f})"
          f"  CPU {min(c for _, c in every):5.2f} s  (best of all {len(every)} runs)")
    results = {"baseline_wall_s": min(w for w, _ in every), "baseline_cpu_s": min(c for _, c in every), "load": load,
               "repeats": REPEATS, "target_ratio": TARGET, "commands": {}}
    for key, runs in pairs.items():
        wall0, cpu0 = min(b[0] for b, _ in runs), min(b[1] for b, _ in runs)
        wall, cpu = min(r[0] for _, r in runs), min(r[1] for _, r in runs)
        over = "" if max(wall / wall0, cpu / cpu0) <= TARGET else "  over target"
        results["commands"][key] = {"wall_s": wall, "max_wall_s": max(r[0] for _, r in runs), "cpu_s": cpu,
                                    "baseline_wall_s": wall0, "baseline_cpu_s": cpu0,
                                    "wall_ratio": wall / wall0, "cpu_ratio": cpu / cpu0}
        print(f"  {key:28s} wall {wall:5.2f} s (max {max(r[0] for _, r in runs):.2f}) {wall / wall0:4.1f}x"
              f"  CPU {cpu:5.2f} s {cpu / cpu0:4.1f}x  (baseline {wall0:.2f} / {cpu0:.2f} s){over}")
    return results


if __name__ == "__main__":
    main()
