"""The live point cloud: a processing consumer of a scan's documents, for the 3-D view.

It runs the scan's own reconstruction (a :class:`~lasersurf.triangulation.grid_builder.GridBuilder`
with the scan's options) on its own thread, as every processing consumer does, and publishes the
points of each capture as soon as they are triangulated, with the progress. It keeps the cloud so
far, so a page opened mid-scan gets all of it. Its points are exactly those of ``cloud.ply``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from lasersurf.acquisition.board import STEPS_PER_REV
from lasersurf.acquisition.documents import DocumentRouter, Event, Start, Stop
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.triangulation.grid_builder import GridBuilder, ReconstructionConfig
from lasersurf.triangulation.rig import RigModel

Publish = Callable[[dict[str, Any], bytes], None]


def pack_points(points: np.ndarray, colours: np.ndarray) -> bytes:
    """``N`` points as bytes: x, y, z float32 little-endian (12 N bytes), then R, G, B uint8 (3 N bytes)."""
    return np.ascontiguousarray(points, dtype="<f4").tobytes() + np.ascontiguousarray(colours, dtype=np.uint8).tobytes()


class LiveCloud(DocumentRouter):
    """Consumer publishing each capture's points and the scan's progress.

    Parameters
    ----------
    config : ReconstructionConfig
        The scan's reconstruction options (so the points are the scan's).
    publish : callable
        ``publish(header, payload)``: header ``{"type": "points", "laser", "step", "count", "total",
        "events", "captures"}`` and the points packed by :func:`pack_points`; progress-only
        headers (``{"type": "progress", ...}``) come with an empty payload.
    rig : RigModel, optional
        Default: the rig model of the start document.
    job : str
        Name of the scan or replay, in every header (a page drops what belongs to another one).
    """

    def __init__(self, config: ReconstructionConfig, publish: Publish, rig: RigModel | None = None,
                 job: str = "") -> None:
        self.config = config
        self.job = job
        self.publish = publish
        self.rig = rig
        self.builder: GridBuilder | None = None
        self.captures = 0  # planned captures
        self.steps = 0
        self.events = 0
        self.points = 0
        self._parts: list[tuple[dict[str, Any], bytes]] = []
        self._lock = threading.Lock()

    def start(self, doc: Start) -> None:
        rig = self.rig if self.rig is not None else (RigModel.from_dict(doc.rig) if doc.rig else None)
        plan = ScanPlan.from_dict(doc.plan)
        self.steps = plan.step_count
        self.captures = plan.step_count * len(plan.captures)
        steps_per_rev = int(doc.board.get("steps_per_rev", STEPS_PER_REV))  # as the scan's Reconstruction
        self.builder = GridBuilder(rig, self.config, steps_per_rev=steps_per_rev) if rig is not None else None
        self._send({"type": "progress", "phase": "capturing"}, b"")

    def event(self, doc: Event) -> None:
        self.events += 1
        if self.builder is not None and doc.image is not None:
            self.builder.add(doc.step, doc.angle_deg, doc.laser, doc.image)  # laser 0: the step's background
        if self.builder is None or doc.laser == 0:
            self._send({"type": "progress", "phase": "capturing", "step": doc.step}, b"")
            return
        points, colours = self.builder.capture_points(doc.laser, doc.step)
        self.points += len(points)
        header = {"type": "points", "phase": "capturing", "laser": doc.laser, "step": doc.step, "count": len(points)}
        payload = pack_points(points, colours)
        with self._lock:
            self._parts.append((header, payload))
        self._send(header, payload)

    def stop(self, doc: Stop) -> None:
        self._send({"type": "progress", "phase": "processing", "exit_status": doc.exit_status}, b"")

    def _send(self, header: dict[str, Any], payload: bytes) -> None:
        header = {**header, "job": self.job, "events": self.events, "captures": self.captures, "steps": self.steps,
                  "total": self.points}
        self.publish(header, payload)

    def progress(self) -> dict[str, Any]:
        return {"events": self.events, "captures": self.captures, "steps": self.steps, "total": self.points}

    def cloud(self) -> tuple[dict[str, Any], bytes]:
        """Everything so far in one message (for a page that opens mid-scan)."""
        with self._lock:
            parts = list(self._parts)
        n = sum(h["count"] for h, _ in parts)
        xyz = b"".join(p[: 12 * h["count"]] for h, p in parts)
        rgb = b"".join(p[12 * h["count"]:] for h, p in parts)
        lasers = [h["laser"] for h, _ in parts]
        counts = [h["count"] for h, _ in parts]
        return ({"type": "cloud", "job": self.job, "count": n, "lasers": lasers, "counts": counts, **self.progress()}, xyz + rgb)
