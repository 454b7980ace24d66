"""Scans, stops, resumes and replays from the web view, in-process, against the command line's outputs."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from starlette.testclient import TestClient

from lasersurf.acquisition.runner import STOP_REASON
from lasersurf.acquisition.session import SessionReader
from lasersurf.fitting.grid_io import read_grid
from lasersurf.web.service import LiveService


def read_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """cloud.ply as written by the grid builder: (points (N, 3) float32, colours (N, 3) uint8); its normals
    are left out (the live view has none)."""
    data = path.read_bytes()
    head, body = data.split(b"end_header\n", 1)
    rec = np.frombuffer(body, dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)])
    return rec["p"], rec["c"]


def rows(points: np.ndarray, colours: np.ndarray) -> list[tuple]:
    return sorted(map(tuple, np.column_stack([points.astype(np.float64), colours])))


def collect_points(ws, web, *, until) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Points messages until ``until(message)``; returns the points, colours and the headers seen."""
    pts, cols, seen = [], [], []

    def want(m, payload) -> bool:
        seen.append(m)
        if m.get("type") == "points":
            n = m["count"]
            pts.append(np.frombuffer(payload[: 12 * n], "<f4").reshape(n, 3))
            cols.append(np.frombuffer(payload[12 * n :], np.uint8).reshape(n, 3))
        return until(m)

    web.receive_until(ws, want, limit=100000)
    return np.concatenate(pts), np.concatenate(cols), seen


def test_scan_streams_the_clouds_points_and_ends_with_the_outputs(client: TestClient, service: LiveService,
                                                                   web) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        r = web.post(client, "/api/scan/start", {"steps": 12, "name": "vase"}, as_client=me)
        assert r.status_code == 200, r.text
        assert r.json()["state"] == "running"
        again = web.post(client, "/api/scan/start", {"steps": 12}, as_client=me)
        assert again.status_code == 409 and "running" in again.json()["error"]
        pts, cols, seen = collect_points(ws, web, until=lambda m: m.get("type") == "job" and m["job"]["state"] != "running")
        job = seen[-1]["job"]
        assert job["state"] == "done", job["message"]
        totals = [m["total"] for m in seen if m.get("type") == "points"]
        assert totals == sorted(totals) and len(totals) == 24  # one message per laser capture, growing
        assert [m["events"] for m in seen if m.get("type") == "points"][-1] == 36
    out = service.data_dir / "vase"
    report = json.loads((out / "report.json").read_text())
    assert report["scan"]["exit_status"] == "success" and report["scan"]["steps"] == 12
    assert job["report"]["scan"]["points_per_laser"] == report["scan"]["points_per_laser"]
    # the live points are exactly those of cloud.ply (same consumer code as the scan's)
    assert len(pts) == sum(report["scan"]["points_per_laser"].values()) == totals[-1]
    assert rows(pts, cols) == rows(*read_ply(out / "cloud.ply"))
    assert report["accuracy"]["cloud"]["rms"] < 0.1  # against the true object (simulated rig)
    names = [f["path"] for f in client.get("/api/outputs/vase").json()]
    for expected in ("cloud.ply", "grid.npz", "surface.obj", "mesh.ply", "preview.png", "report.json",
                     "ground_truth/object.ply", "session/session.jsonl"):
        assert expected in names
    assert not any(n.startswith("session/frames") for n in names)
    download = client.get("/api/files/vase/report.json")
    assert download.status_code == 200 and download.json() == report
    assert client.get("/api/files/vase/preview.png").content[:8] == b"\x89PNG\r\n\x1a\n"
    for bad in ("../../etc/passwd", "session/../../vase/report.json/x", "nothing.txt"):
        assert client.get(f"/api/files/vase/{bad}").status_code == 404
    assert client.get("/api/files/..%2F..%2Fetc/passwd").status_code == 404
    archive = zipfile.ZipFile(io.BytesIO(client.get("/api/session/vase.zip").content))
    frames = [n for n in archive.namelist() if n.startswith("vase-session/frames/")]
    assert len(frames) == 36 and "vase-session/session.jsonl" in archive.namelist()
    sessions = client.get("/api/sessions").json()
    assert [s["name"] for s in sessions] == ["vase"] and sessions[0]["complete"]
    assert any("12 of 12 steps complete" in line for line in sessions[0]["lines"])
    assert service.rig.simulated.firmware.table_state().lasers_on == frozenset()


def test_stop_then_resume_gives_the_uninterrupted_scan(client: TestClient, service: LiveService, web) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        web.post(client, "/api/scan/start", {"steps": 16, "name": "whole"}, as_client=me)
        web.wait_job(service)
        assert service.job.state == "done"
        web.post(client, "/api/scan/start", {"steps": 16, "name": "parts"}, as_client=me)
        web.receive_until(ws, lambda m, _: m.get("type") == "points" and m["job"] == "parts" and m["events"] >= 9)
        r = web.post(client, "/api/scan/stop", {}, as_client=me)
        assert r.status_code == 200 and r.json()["state"] == "stopping"
        job = web.wait_job(service)
        assert job.state == "stopped" and STOP_REASON in job.message and "recording is kept" in job.message
        state = service.rig.simulated.firmware.table_state()
        assert state.lasers_on == frozenset() and not state.motor_enabled
        reader = SessionReader(service.data_dir / "parts" / "session")
        assert not reader.complete and reader.stop.exit_status == "abort" and reader.stop.reason == STOP_REASON
        assert 9 <= len(reader.events) < 48
        assert web.post(client, "/api/scan/stop", {}, as_client=me).status_code == 400  # nothing to stop
        r = web.post(client, "/api/scan/resume", {"name": "parts"}, as_client=me)
        assert r.status_code == 200, r.text
        job = web.wait_job(service)
        assert job.state == "done", job.message
    whole = read_grid(service.data_dir / "whole" / "grid.npz")
    parts = read_grid(service.data_dir / "parts" / "grid.npz")
    assert np.array_equal(whole.points, parts.points, equal_nan=True)  # frame-for-frame the same captures
    assert rows(*read_ply(service.data_dir / "whole" / "cloud.ply")) == rows(*read_ply(service.data_dir / "parts" / "cloud.ply"))
    reader = SessionReader(service.data_dir / "parts" / "session")
    assert reader.complete and len(reader.resumes) == 1


def test_controller_leaving_mid_scan_stops_it_with_lasers_and_motor_off(client: TestClient, service: LiveService,
                                                                         web) -> None:
    with client.websocket_connect(web.ws) as ws, client.websocket_connect(web.ws) as watcher:
        me = ws.receive_json()["client"]
        watcher.receive_json()
        web.post(client, "/api/scan/start", {"steps": 24, "name": "left"}, as_client=me)
        web.receive_until(ws, lambda m, _: m.get("type") == "points" and m["events"] >= 6)
    job = web.wait_job(service)
    assert job.state == "stopped"
    state = service.rig.simulated.firmware.table_state()
    assert state.lasers_on == frozenset() and not state.motor_enabled
    assert not SessionReader(service.data_dir / "left" / "session").complete


def test_watchers_see_the_cloud_so_far_on_arrival(client: TestClient, service: LiveService, web) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        web.post(client, "/api/scan/start", {"steps": 12, "name": "seen"}, as_client=me)
        web.wait_job(service)
        with client.websocket_connect(web.ws) as late:
            hello = late.receive_json()
            assert hello["control"] is False and hello["job"]["state"] == "done"
            header, payload = web.receive_until(late, lambda m, _: m.get("type") == "cloud")
    n = header["count"]
    assert n == sum(header["counts"]) == header["total"] and len(payload) == 15 * n
    pts = np.frombuffer(payload[: 12 * n], "<f4").reshape(n, 3)
    cols = np.frombuffer(payload[12 * n :], np.uint8).reshape(n, 3)
    assert rows(pts, cols) == rows(*read_ply(service.data_dir / "seen" / "cloud.ply"))


def test_replay_with_other_options(client: TestClient, service: LiveService, web) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        web.post(client, "/api/scan/start", {"steps": 12, "name": "orig"}, as_client=me)
        web.wait_job(service)
        r = web.post(client, "/api/replay", {"name": "orig", "options": "recorded"}, as_client=me)
        assert r.status_code == 200, r.text
        same = web.wait_job(service)
        assert same.state == "done" and same.name.startswith("orig-replay")
        web.post(client, "/api/adjust", {"detection": {"threshold": 40.0}}, as_client=me)
        r = web.post(client, "/api/replay", {"name": "orig", "options": "current", "threshold": 0.5,
                                             "output": "orig-t40"}, as_client=me)
        other = web.wait_job(service)
        assert other.state == "done", other.message
        for body, words in (({"name": "nope"}, "no scan 'nope'"), ({"name": "orig", "options": "mine"}, "options"),
                            ({"name": "orig", "output": "orig-t40"}, "exists")):
            r = web.post(client, "/api/replay", body, as_client=me)
            assert r.status_code == 400 and words in r.json()["error"], r.text
    base = json.loads((service.data_dir / "orig" / "report.json").read_text())
    again = json.loads((service.data_dir / same.name / "report.json").read_text())
    changed = json.loads((service.data_dir / "orig-t40" / "report.json").read_text())
    assert again["scan"]["points_per_laser"] == base["scan"]["points_per_laser"]
    assert np.array_equal(read_grid(service.data_dir / "orig" / "grid.npz").points,
                          read_grid(service.data_dir / same.name / "grid.npz").points, equal_nan=True)
    assert changed["fit"]["params"]["threshold"] == 0.5
    assert sum(changed["scan"]["points_per_laser"].values()) < sum(base["scan"]["points_per_laser"].values())


def test_shutdown_mid_scan_stops_it_and_closes_the_rig(client: TestClient, service: LiveService, web) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        web.post(client, "/api/scan/start", {"steps": 24, "name": "exit"}, as_client=me)
        web.receive_until(ws, lambda m, _: m.get("type") == "points" and m["events"] >= 6)
        service.shutdown()
        assert service.job.state == "stopped"
        state = service.rig.simulated.firmware.table_state()
        assert state.lasers_on == frozenset() and not state.motor_enabled


@pytest.mark.parametrize(("body", "words"), [
    ({"steps": 0}, "steps_per_revolution"),
    ({"name": "../x"}, "name: expected letters"),
    ({"steps": "many"}, "steps: expected a number"),
])
def test_scan_start_refusals(client: TestClient, service: LiveService, web, body, words) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        r = web.post(client, "/api/scan/start", body, as_client=me)
        assert r.status_code == 400 and words in r.json()["error"], r.text
    assert service.job is None
