"""lasersurf batch on a real Dask LocalCluster: outputs as the single commands write them, failures, re-runs, a killed worker."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from lasersurf.cli import main

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim-small.toml"
STEPS = "8"  # a few seconds per session: these tests check the wiring, not the accuracy
SESSIONS = {"vase": ("vase", "1"), "sphere": ("sphere", "2"), "torus": ("torus", "3")}


def strip_seconds(doc: Any) -> Any:
    """A report without its timings (the only part two runs of the same code may differ in)."""
    if isinstance(doc, dict):
        return {k: strip_seconds(v) for k, v in doc.items() if k != "seconds"}
    if isinstance(doc, list):
        return [strip_seconds(v) for v in doc]
    return doc


def journal(path: Path) -> list[dict[str, Any]]:
    """A session journal less what differs between two recordings of the same scan (uid, wall clock)."""
    docs = [json.loads(line) for line in path.read_text().splitlines()]
    uid = docs[0]["doc"]["uid"]
    for doc in docs:
        if doc["name"] in ("start", "stop"):
            doc["doc"].pop("time")
    return json.loads(json.dumps(docs).replace(uid, "UID"))


def assert_same_outputs(expected: Path, got: Path) -> None:
    names = sorted(str(p.relative_to(expected)) for p in expected.rglob("*") if p.is_file())
    assert names == sorted(str(p.relative_to(got)) for p in got.rglob("*") if p.is_file())
    for name in names:
        if name == "report.json":  # names the files it describes, in its own folder
            a, b = (json.loads((d / name).read_text().replace(str(d), "OUTDIR")) for d in (expected, got))
            for report in (a, b):  # the scan's uid (of a new recording: its own, as in the journal)
                report.get("scan", {}).pop("uid", None)
            assert strip_seconds(a) == strip_seconds(b)
        elif name == "session/session.jsonl":  # a new recording: its own uid and wall-clock start and stop
            assert journal(expected / name) == journal(got / name)
        else:
            assert (expected / name).read_bytes() == (got / name).read_bytes(), name


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Three small recorded sessions (scans/<name>/session) and a plain `lasersurf replay` of each."""
    root = tmp_path_factory.mktemp("recorded")
    out = {}
    for name, (obj, seed) in SESSIONS.items():
        scan = root / "scans" / name
        assert main(["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", STEPS, "--object", obj,
                     "--seed", seed, "-o", str(scan)]) == 0
        assert main(["-q", "replay", str(scan / "session"), "-o", str(root / "plain" / name)]) == 0
        out[name] = scan / "session"
    return out


def plain(recorded: dict[str, Path], name: str) -> Path:
    return recorded[name].parents[2] / "plain" / name


def table(outdir: Path) -> dict[str, dict[str, str]]:
    with open(outdir / "batch.csv", newline="") as fh:
        return {row["name"]: row for row in csv.DictReader(fh) if row["kind"] != "summary"}


def corrupt_copy(session: Path, where: Path) -> Path:
    """A copy of ``session`` with one frame overwritten (its sha256 no longer matches the journal)."""
    copy = where / "broken" / "session"
    shutil.copytree(session, copy)
    frame = sorted((copy / "frames").iterdir())[4]
    frame.write_bytes(b"not a png")
    return copy


def test_batch_replay_matches_plain_replays_reports_a_corrupt_session_and_skips_on_rerun(
    recorded: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = corrupt_copy(recorded["vase"], tmp_path)
    outdir = tmp_path / "batch"
    sessions = [str(recorded["vase"]), str(broken), str(recorded["sphere"]), str(recorded["torus"])]
    code = main(["batch", "replay", *sessions, "--workers", "2", "--dashboard", ":0", "-o", str(outdir)])
    err = capsys.readouterr().err
    assert code == 1
    assert "2 workers" in err and "dashboard http://" in err
    broken_lines = [line for line in err.splitlines() if line.startswith("broken: error:")]
    assert len(broken_lines) == 1 and "sha256" in broken_lines[0]
    for name in SESSIONS:
        assert_same_outputs(plain(recorded, name), outdir / name)
    assert not (outdir / "broken" / "report.json").exists()
    rows = table(outdir)
    assert [rows[n]["status"] for n in ("vase", "broken", "sphere", "torus")] == ["done", "failed", "done", "done"]
    assert "sha256" in rows["broken"]["error"]
    for name in SESSIONS:
        report = json.loads((plain(recorded, name) / "report.json").read_text())
        assert int(rows[name]["points"]) == sum(report["scan"]["points_per_laser"].values())
        assert int(rows[name]["patches"]) == report["fit"]["final"]["patches"]
        assert float(rows[name]["max_error"]) == report["fit"]["final"]["max_error"]
        assert rows[name]["worker"].startswith("tcp://")
    summary = json.loads((outdir / "batch.json").read_text())["summary"]
    assert (summary["done"], summary["failed"], summary["failed_tasks"]) == (3, 1, ["broken"])
    worst = max(float(rows[n]["max_error"]) for n in SESSIONS)
    assert summary["figures"]["max_error"]["worst"] == worst
    assert rows[summary["figures"]["max_error"]["worst_task"]]["max_error"] == str(worst)

    stamps = {name: (outdir / name / "report.json").stat().st_mtime_ns for name in SESSIONS}
    code = main(["batch", "replay", *sessions, "--workers", "1", "--dashboard", ":0", "-o", str(outdir)])
    err = capsys.readouterr().err
    assert code == 1 and "3 of 4 tasks finished before" in err and "broken: error:" in err
    assert stamps == {name: (outdir / name / "report.json").stat().st_mtime_ns for name in SESSIONS}
    rows = table(outdir)
    assert [rows[n]["status"] for n in ("vase", "broken", "sphere", "torus")] == ["skipped", "failed", "skipped", "skipped"]
    assert rows["vase"]["patches"] and rows["vase"]["seconds"]  # the earlier run's figures stay in the table


def test_a_worker_killed_mid_task_is_retried_elsewhere(recorded: dict[str, Path], tmp_path: Path) -> None:
    from distributed import Client, LocalCluster

    outdir = tmp_path / "batch"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        pids = client.run(os.getpid)
        result: dict[str, int] = {}
        args = ["-q", "batch", "replay", *map(str, recorded.values()), "--scheduler", cluster.scheduler_address,
                "-o", str(outdir)]
        runner = threading.Thread(target=lambda: result.update(code=main(args)))
        runner.start()
        killed = None
        deadline = time.monotonic() + 120
        while killed is None and time.monotonic() < deadline and runner.is_alive():
            busy = {w: keys for w, keys in client.processing().items() if keys}
            started = [w for w, keys in busy.items() for key in keys
                       if (outdir / str(key).split("-")[1]).is_dir()]  # the task made its folder: it runs
            if started:
                killed = started[0]
                victim = str(next(k for k in busy[killed] if (outdir / str(k).split("-")[1]).is_dir())).split("-")[1]
                os.kill(pids[killed], signal.SIGKILL)
            time.sleep(0.02)
        runner.join(timeout=300)
    assert killed is not None, "no task was seen running"
    assert result.get("code") == 0
    for name in SESSIONS:
        assert_same_outputs(plain(recorded, name), outdir / name)
    rows = table(outdir)
    assert all(rows[name]["status"] == "done" for name in SESSIONS)
    assert rows[victim]["worker"] != killed  # its task was run again on another worker


def test_batch_simulate_two_objects_two_seeds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    outdir = tmp_path / "sweep"
    code = main(["-q", "batch", "simulate", "--config", str(CONFIG), "--steps", STEPS, "--objects", "sphere,vase",
                 "--seeds", "1-2", "--workers", "2", "--dashboard", ":0", "-o", str(outdir)])
    assert code == 0
    rows = table(outdir)
    assert sorted(rows) == ["sphere-seed1", "sphere-seed2", "vase-seed1", "vase-seed2"]
    for name, row in rows.items():
        report = json.loads((outdir / name / "report.json").read_text())
        assert row["status"] == "done" and row["input"] == name.split("-")[0] and row["seed"] == name[-1]
        assert float(row["cloud_rms"]) == report["accuracy"]["cloud"]["rms"] > 0
        assert float(row["surface_rms"]) == report["accuracy"]["surface"]["rms"] > 0
        assert report["scan"]["simulated"]["seed"] == int(name[-1])
    # one of them against a plain scan --simulate of the same object and seed
    single = tmp_path / "single"
    assert main(["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", STEPS, "--object", "vase",
                 "--seed", "2", "-o", str(single)]) == 0
    assert_same_outputs(single, outdir / "vase-seed2")
