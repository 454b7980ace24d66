"""The batch table: one row per task with its figures, and a summary (mean, worst) a regression check reads.

Written to ``OUTDIR/batch.json`` (``{"tasks": [...], "summary": {...}}``) and ``OUTDIR/batch.csv``
(the rows, then a ``mean`` and a ``worst`` row of kind ``summary``), both atomically. Figures come
from each task's ``report.json`` by key; a key a report does not have leaves the cell empty.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from lasersurf.fitting.atomic_file import atomic_write

REPORT = "report.json"
TABLE_JSON = "batch.json"
TABLE_CSV = "batch.csv"

#: figure -> which end is worse ("high": the largest value, "low": the smallest)
FIGURES = {
    "frames": "low", "points": "low", "patches": "high", "max_error": "high", "rms_bound": "high",
    "cloud_rms": "high", "cloud_max": "high", "surface_rms": "high", "surface_max": "high", "seconds": "high",
}
COLUMNS = ("name", "kind", "status", "input", "seed", "noise", *FIGURES, "worker", "error")


def _get(doc: Any, *keys: str) -> Any:
    for key in keys:
        if not isinstance(doc, dict) or key not in doc:
            return None
        doc = doc[key]
    return doc


def _number(value: Any) -> float | int | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return value


def figures(report: dict[str, Any]) -> dict[str, Any]:
    """The table's figures from a ``report.json`` of ``replay`` or ``scan`` (missing keys: None).

    ``frames``: captures processed; ``points``: cloud points; ``patches``, ``max_error``,
    ``rms_bound``: the fit (mm, to the grid; the rms an upper bound); ``cloud_*`` / ``surface_*``: RMS and max distance to
    the true object (simulated scans only, mm).
    """
    per_laser = _get(report, "scan", "points_per_laser")
    counts = [_number(v) for v in per_laser.values()] if isinstance(per_laser, dict) else [None]
    out = {
        "frames": _number(_get(report, "scan", "events")),
        "points": sum(counts) if counts and None not in counts else None,  # type: ignore[arg-type]
        "patches": _number(_get(report, "fit", "final", "patches")),
        "max_error": _number(_get(report, "fit", "final", "max_error")),
        "rms_bound": _number(_get(report, "fit", "final", "rms_bound")),
    }
    for part in ("cloud", "surface"):
        for stat in ("rms", "max"):
            out[f"{part}_{stat}"] = _number(_get(report, "accuracy", part, stat))
    return out


def read_report(folder: Path) -> dict[str, Any] | None:
    """The task folder's ``report.json`` if it is there and complete (it is written last), else None."""
    try:
        report = json.loads((folder / REPORT).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) else None


def read_table(outdir: Path) -> dict[str, dict[str, Any]]:
    """The rows of an earlier run's ``batch.json`` by task name (none if absent or unreadable)."""
    try:
        doc = json.loads((outdir / TABLE_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    rows = doc.get("tasks") if isinstance(doc, dict) else None
    if not isinstance(rows, list):
        return {}
    return {row["name"]: row for row in rows if isinstance(row, dict) and isinstance(row.get("name"), str)}


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts per status, and per figure the mean and the worst value (with its task) over the finished tasks."""
    finished = [row for row in rows if row["status"] in ("done", "skipped")]
    summary: dict[str, Any] = {
        "tasks": len(rows), **{s: sum(row["status"] == s for row in rows) for s in ("done", "skipped", "failed")},
        "failed_tasks": [row["name"] for row in rows if row["status"] == "failed"],
    }
    stats = {}
    for name, worse in FIGURES.items():
        values = [(row[name], row["name"]) for row in finished if row.get(name) is not None]
        if not values:
            continue
        value, task = (max if worse == "high" else min)(values, key=lambda item: item[0])
        stats[name] = {"mean": sum(v for v, _ in values) / len(values), "worst": value, "worst_task": task,
                       "count": len(values)}
    summary["figures"] = stats
    return summary


def write_table(outdir: Path, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Write ``batch.json`` and ``batch.csv`` (atomically); return the summary."""
    summary = summarize(rows)
    with atomic_write(outdir / TABLE_JSON, text=True) as fh:
        json.dump({"tasks": rows, "summary": summary}, fh, indent=2)
        fh.write("\n")
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    for label in ("mean", "worst"):
        writer.writerow({"name": label, "kind": "summary",
                         **{k: v[label] for k, v in summary["figures"].items()}})
    with atomic_write(outdir / TABLE_CSV, text=True) as fh:
        fh.write(buffer.getvalue())
    return summary
