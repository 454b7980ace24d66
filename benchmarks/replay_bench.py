"""Replay from disk against the same processing of frames already in memory (target <= 1.5x).

Run: ``.venv/bin/python -m benchmarks replay_bench``. A simulated scan of the demo's configuration
(``configs/ciclop-sim.toml``: 960 x 1280, two lasers and a background per step) with ``STEPS``
steps is recorded first (not timed). Then, alternating, ``REPEATS`` times each:

- ``disk``: :func:`lasersurf.scanning.replay_session`, what ``lasersurf replay`` does: read,
  hash-check and decode every frame, detect, triangulate, build the grid, fit, write the outputs;
- ``memory``: the same consumer and outputs fed the same documents whose frames were loaded
  before the clock started (detection + triangulation + grid + fit + outputs alone);
- ``load``: reading, hash-checking and decoding every frame alone (``SessionReader.documents``).

Both replays must give the same cloud (bit-identical). Best of each, and the ratio best to best.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path


from lasersurf.acquisition.session import SessionReader
from lasersurf.config import load_config
from lasersurf.scanning import Reconstruction, finish, reconstruction_config, recorded_config, replay_session, simulated_scan

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "ciclop-sim.toml"
STEPS = 30
REPEATS = 3
TARGET = 1.5


def main() -> dict:
    config = load_config(CONFIG).override("plan", steps_per_revolution=STEPS)
    with tempfile.TemporaryDirectory() as tmp:
        scan = Path(tmp) / "scan"
        simulated_scan(config, scan, progress=False)
        session = scan / "session"
        size = sum(f.stat().st_size for f in (session / "frames").iterdir())
        reader = SessionReader(session)
        frames = len(reader.events)
        recorded = recorded_config(reader)
        docs = list(reader.documents())
        load = os.getloadavg()[0]
        disk, memory, loading = [], [], []
        clouds = []
        for i in range(REPEATS):
            start = time.perf_counter()
            replay_session(SessionReader(session), Path(tmp) / f"disk{i}", recorded)
            disk.append(time.perf_counter() - start)
            start = time.perf_counter()
            recon = Reconstruction(reconstruction_config(recorded), None)
            for doc in docs:
                recon(doc)
            finish(recon, Path(tmp) / f"memory{i}", recorded, scan={})
            memory.append(time.perf_counter() - start)
            start = time.perf_counter()
            for _ in SessionReader(session).documents():
                pass
            loading.append(time.perf_counter() - start)
            clouds.append(((Path(tmp) / f"disk{i}" / "cloud.ply").read_bytes(),
                           (Path(tmp) / f"memory{i}" / "cloud.ply").read_bytes()))
        same = all(a == b for a, b in clouds)
    ratio = min(disk) / min(memory)
    print(f"load {load:.1f} -> {os.getloadavg()[0]:.1f}; {STEPS} steps, {frames} frames, "
          f"{size / frames / 1e6:.2f} MB per frame on disk; clouds identical: {same}")
    print(f"  replay from disk {min(disk):6.2f} s (range {min(disk):.2f}-{max(disk):.2f})")
    print(f"  frames in memory {min(memory):6.2f} s (range {min(memory):.2f}-{max(memory):.2f})")
    print(f"  loading alone    {min(loading):6.2f} s (range {min(loading):.2f}-{max(loading):.2f})")
    print(f"  ratio disk / memory {ratio:.2f}x (target <= {TARGET}x)")
    if not same:
        raise AssertionError("replay from disk and from memory gave different clouds")
    return {"steps": STEPS, "frames": frames, "mb_per_frame": size / frames / 1e6, "disk_s": min(disk),
            "memory_s": min(memory), "load_s": min(loading), "ratio": ratio, "target_ratio": TARGET,
            "identical": same, "load": load, "ranges": {"disk": [min(disk), max(disk)],
                                                       "memory": [min(memory), max(memory)]}}


if __name__ == "__main__":
    main()
