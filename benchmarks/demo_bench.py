"""``make demo``: wall and CPU time of the simulated scan it runs, against a baseline checkout.

Run: ``.venv/bin/python -m benchmarks demo_bench``. The command of the Makefile's ``demo`` target
(``lasersurf scan --simulate --config configs/ciclop-sim.toml``, the venv already built) into a
temporary folder, :data:`REPEATS` times; wall time, and CPU time (user + system of the child). With
``DEMO_BASELINE=/path/to/checkout`` (another worktree with its own ``.venv``, e.g. main before a
change) its demo runs interleaved with this one's, so both see the same load, and the ratios are
before / now; the two scans must give the same cloud (``cloud.ply`` byte for byte) and the bench
says whether their frames' hashes are the same too (a different PNG encoder changes the hashes,
not the pixels). Target (issue 14): <= 60 s wall on 2 cores.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3
TARGET_S = 60.0


def _demo(checkout: Path, out: Path) -> dict[str, Any]:
    """Run the demo's scan of ``checkout`` into ``out``: wall s, CPU s, the load around it."""
    command = [str(checkout / ".venv" / "bin" / "lasersurf"), "scan", "--simulate", "--config",
               str(checkout / "configs" / "ciclop-sim.toml"), "-o", str(out), "--overwrite", "-q"]
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command, cwd=checkout, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "load": [round(load, 1), round(os.getloadavg()[0], 1)]}


def _hashes(out: Path) -> list[str]:
    lines = (out / "session" / "session.jsonl").read_text().splitlines()
    return [doc["doc"]["sha256"] for doc in map(json.loads, lines) if doc["name"] == "event"]


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    walls, cpus = [r["wall_s"] for r in runs], [r["cpu_s"] for r in runs]
    return {"wall_s": min(walls), "wall_s_range": [min(walls), max(walls)], "cpu_s": min(cpus),
            "cpu_s_range": [min(cpus), max(cpus)], "runs": runs}


def main() -> dict[str, Any]:
    baseline = os.environ.get("DEMO_BASELINE")
    sides = {"now": ROOT} | ({"before": Path(baseline).resolve()} if baseline else {})
    runs: dict[str, list[dict[str, Any]]] = {side: [] for side in sides}
    with tempfile.TemporaryDirectory() as folder:
        for k in range(REPEATS):
            for side, checkout in sides.items():
                run = _demo(checkout, Path(folder) / side)
                runs[side].append(run)
                print(f"{side} ({checkout}), run {k + 1}: {run['wall_s']} s wall, {run['cpu_s']} s CPU, "
                      f"load {run['load'][0]}-{run['load'][1]}")
        figures: dict[str, Any] = {side: _summary(r) for side, r in runs.items()}
        figures["now"]["target_wall_s"] = TARGET_S
        if baseline:
            a, b = Path(folder) / "now", Path(folder) / "before"
            figures["before"]["checkout"] = baseline
            figures["ratio_wall_before_over_now"] = round(figures["before"]["wall_s"] / figures["now"]["wall_s"], 2)
            figures["ratio_cpu_before_over_now"] = round(figures["before"]["cpu_s"] / figures["now"]["cpu_s"], 2)
            figures["cloud_identical"] = (a / "cloud.ply").read_bytes() == (b / "cloud.ply").read_bytes()
            figures["frame_hashes_identical"] = _hashes(a) == _hashes(b)
    print(json.dumps({k: v for k, v in figures.items() if k not in ("now", "before")}))
    return figures


if __name__ == "__main__":
    main()
