"""Replay from disk against the same processing of frames already in memory (target <= 1.5x).

Run: ``.venv/bin/python -m benchmarks replay_bench``. A simulated scan of the demo's configuration
(``configs/ciclop-sim.toml``: 960 x 1280, two lasers and a background per step) with ``STEPS``
steps is recorded first (not timed), and a copy of it whose frames are re-encoded as the recorder
wrote them before (libpng's filter chosen per row; same pixels, new hashes in the journal). Then,
alternating, ``REPEATS`` times each:

- ``disk``: :func:`lasersurf.scanning.replay_session`, what ``lasersurf replay`` does: read,
  hash-check and decode every frame, detect, triangulate, build the grid, fit, write the outputs;
- ``memory``: the same consumer and outputs fed the same documents whose frames were loaded
  before the clock started (detection + triangulation + grid + fit + outputs alone);
- ``load``: reading, hash-checking and decoding every frame alone (``SessionReader.documents``);
- ``filtered``: ``disk`` on the copy (the baseline: a session recorded before, decoded by OpenCV).

All replays must give the same cloud (bit-identical). Best of each, and the ratio best to best;
also the CPU time of the process (all its threads) of each, whose ratio is what the wall-time ratio
tends to when other processes keep both cores busy (the frames are then loaded on no idle core).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from lasersurf.acquisition.session import JOURNAL, SessionReader
from lasersurf.config import load_config
from lasersurf.scanning import Reconstruction, finish, reconstruction_config, recorded_config, replay_session, simulated_scan

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "ciclop-sim.toml"
STEPS = 30
REPEATS = 3
TARGET = 1.5
FILTERED = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
"""The recorder's PNG parameters before its rows were unfiltered (libpng then picks a filter per row)."""


def _filtered_copy(session: Path, copy: Path) -> None:
    """``session`` with every frame re-encoded with :data:`FILTERED` and the journal's hashes to match."""
    shutil.copytree(session, copy)
    lines = []
    for line in (copy / JOURNAL).read_bytes().splitlines():
        record = json.loads(line)
        if record["name"] == "event":
            path = copy / record["doc"]["frame"]
            ok, buf = cv2.imencode(".png", cv2.imread(str(path), cv2.IMREAD_UNCHANGED), FILTERED)
            assert ok
            path.write_bytes(buf.tobytes())
            record["doc"]["sha256"] = hashlib.sha256(buf.tobytes()).hexdigest()
        lines.append(json.dumps(record).encode() + b"\n")
    (copy / JOURNAL).write_bytes(b"".join(lines))


def _timed(fn: Callable[[], object]) -> tuple[float, float]:
    """Wall and process CPU seconds of ``fn()``."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def main() -> dict:
    config = load_config(CONFIG).override("plan", steps_per_revolution=STEPS)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        simulated_scan(config, out / "scan", progress=False)
        session = out / "scan" / "session"
        _filtered_copy(session, out / "filtered")
        sizes = {name: sum(f.stat().st_size for f in (path / "frames").iterdir())
                 for name, path in (("unfiltered", session), ("filtered", out / "filtered"))}
        reader = SessionReader(session)
        frames = len(reader.events)
        recorded = recorded_config(reader)
        docs = list(reader.documents())
        assert all(np.array_equal(a.image, b.image) for a, b in
                   zip(docs[1:-1], list(SessionReader(out / "filtered").documents())[1:-1], strict=True))

        def in_memory(target: Path) -> None:
            recon = Reconstruction(reconstruction_config(recorded), None)
            for doc in docs:
                recon(doc)
            finish(recon, target, recorded, scan={})

        def load_only() -> None:
            for _ in SessionReader(session).documents():
                pass

        load = os.getloadavg()[0]
        runs: dict[str, list[tuple[float, float]]] = {"disk": [], "memory": [], "load": [], "filtered": []}
        clouds = []
        for i in range(REPEATS):
            runs["disk"].append(_timed(lambda: replay_session(SessionReader(session), out / f"disk{i}", recorded)))
            runs["memory"].append(_timed(lambda: in_memory(out / f"memory{i}")))
            runs["load"].append(_timed(load_only))
            runs["filtered"].append(_timed(lambda: replay_session(SessionReader(out / "filtered"), out / f"filtered{i}",
                                                                  recorded)))
            clouds.append({(out / f"{name}{i}" / "cloud.ply").read_bytes() for name in ("disk", "memory", "filtered")})
        same = all(len(c) == 1 for c in clouds) and len(set.union(*clouds)) == 1
    load_after = os.getloadavg()[0]
    wall = {name: [w for w, _ in r] for name, r in runs.items()}
    cpu = {name: min(c for _, c in r) for name, r in runs.items()}
    ratio = min(wall["disk"]) / min(wall["memory"])
    before = min(wall["filtered"]) / min(wall["memory"])
    pairs = {name: [d / m for d, m in zip(wall[name], wall["memory"])] for name in ("disk", "filtered")}
    print(f"load {load:.1f} -> {load_after:.1f}; {STEPS} steps, {frames} frames, "
          f"{sizes['unfiltered'] / frames / 1e6:.3f} MB per frame on disk "
          f"({sizes['filtered'] / frames / 1e6:.3f} filtered); clouds identical: {same}")
    for name, label in (("disk", "replay from disk"), ("memory", "frames in memory"), ("load", "loading alone"),
                        ("filtered", "replay, filtered rows")):
        print(f"  {label:22s} {min(wall[name]):6.2f} s (range {min(wall[name]):.2f}-{max(wall[name]):.2f}), "
              f"CPU {cpu[name]:.2f} s")
    print(f"  ratio disk / memory {ratio:.2f}x (target <= {TARGET}x; the runs' {min(pairs['disk']):.2f}-"
          f"{max(pairs['disk']):.2f}x), CPU {cpu['disk'] / cpu['memory']:.2f}x; filtered rows (before) "
          f"{before:.2f}x (the runs' {min(pairs['filtered']):.2f}-{max(pairs['filtered']):.2f}x), "
          f"CPU {cpu['filtered'] / cpu['memory']:.2f}x")
    if not same:
        raise AssertionError("replays from disk and from memory gave different clouds")
    return {"steps": STEPS, "frames": frames, "mb_per_frame": sizes["unfiltered"] / frames / 1e6,
            "mb_per_frame_filtered": sizes["filtered"] / frames / 1e6, "disk_s": min(wall["disk"]),
            "memory_s": min(wall["memory"]), "load_s": min(wall["load"]), "filtered_s": min(wall["filtered"]),
            "ratio": ratio, "filtered_ratio": before, "target_ratio": TARGET, "identical": same,
            "cpu_s": cpu, "cpu_ratio": cpu["disk"] / cpu["memory"],
            "filtered_cpu_ratio": cpu["filtered"] / cpu["memory"], "load": load, "load_after": load_after,
            "ranges": {name: [min(w), max(w)] for name, w in wall.items()}
            | {f"{name}_ratio": [min(p), max(p)] for name, p in pairs.items()}}


if __name__ == "__main__":
    main()
