"""The batch table: figures read from reports by key, the summary, the two files."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from lasersurf.batch.table import figures, read_report, read_table, summarize, write_table

REPORT = {
    "scan": {"events": 24, "points_per_laser": {"1": 100, "2": 50}, "new_key": {"x": 1}},
    "fit": {"final": {"patches": 12, "max_error": 0.3, "rms_bound": 0.1}},
    "accuracy": {"cloud": {"rms": 0.02, "max": 0.1}, "surface": {"rms": 0.05, "max": 0.4}},
}


def test_figures_of_a_simulated_scan_report() -> None:
    assert figures(REPORT) == {
        "frames": 24, "points": 150, "patches": 12, "max_error": 0.3, "rms_bound": 0.1,
        "cloud_rms": 0.02, "cloud_max": 0.1, "surface_rms": 0.05, "surface_max": 0.4,
    }


@pytest.mark.parametrize("report", [{}, {"scan": [], "fit": {"final": None}}, {"fit": {"final": {"patches": "12"}}},
                                    {"scan": {"points_per_laser": {"1": 3, "2": None}}}])
def test_figures_a_report_lacks_are_empty_not_an_error(report: dict) -> None:
    assert set(figures(report).values()) == {None}


def test_summary_mean_and_worst_over_finished_tasks() -> None:
    rows = [
        {"name": "a", "status": "done", "max_error": 0.2, "points": 100, "seconds": 3.0},
        {"name": "b", "status": "skipped", "max_error": 0.6, "points": 80, "seconds": None},
        {"name": "c", "status": "failed", "max_error": None, "error": "error: x"},
        {"name": "d", "status": "done", "max_error": 0.4, "points": 120, "seconds": 5.0},
    ]
    s = summarize(rows)
    assert (s["tasks"], s["done"], s["skipped"], s["failed"], s["failed_tasks"]) == (4, 2, 1, 1, ["c"])
    assert s["figures"]["max_error"] == {"mean": pytest.approx(0.4), "worst": 0.6, "worst_task": "b", "count": 3}
    assert s["figures"]["points"]["worst"] == 80 and s["figures"]["points"]["worst_task"] == "b"  # fewest points
    assert s["figures"]["seconds"] == {"mean": 4.0, "worst": 5.0, "worst_task": "d", "count": 2}
    assert "cloud_rms" not in s["figures"]


def test_write_table_json_and_csv(tmp_path: Path) -> None:
    rows = [{"name": "a", "kind": "replay", "status": "done", "input": "/s/a", **figures(REPORT), "seconds": 2.5,
             "worker": "tcp://w:1", "options": "abc"},
            {"name": "b", "kind": "replay", "status": "failed", "input": "/s/b", "error": "error: broken, badly"}]
    summary = write_table(tmp_path, rows)
    doc = json.loads((tmp_path / "batch.json").read_text())
    assert doc == {"tasks": rows, "summary": summary}
    with open(tmp_path / "batch.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [r["name"] for r in table] == ["a", "b", "mean", "worst"]
    assert table[0]["points"] == "150" and table[0]["cloud_rms"] == "0.02" and table[1]["error"] == "error: broken, badly"
    assert table[3]["kind"] == "summary" and table[3]["max_error"] == "0.3"
    assert read_table(tmp_path) == {"a": rows[0], "b": rows[1]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["batch.csv", "batch.json"]  # no temporary file left


def test_a_report_counts_only_when_complete(tmp_path: Path) -> None:
    assert read_report(tmp_path) is None
    (tmp_path / "report.json").write_text('{"scan": {')  # torn: not what report.json's atomic write leaves
    assert read_report(tmp_path) is None
    (tmp_path / "report.json").write_text(json.dumps(REPORT))
    assert read_report(tmp_path) == REPORT
    (tmp_path / "batch.json").write_text("[1, 2]")
    assert read_table(tmp_path) == {}
