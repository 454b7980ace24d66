"""Failed and interrupted scans through the CLI: exit status, the --resume command, resuming it."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from lasersurf.acquisition.session import SessionReader
from lasersurf.cli import main

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim-small.toml"


def scan_args(out: Path, *extra: str) -> list[str]:
    return ["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", "6", "-o", str(out), *extra]


def error_lines(capsys: pytest.CaptureFixture[str]) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


def test_a_board_fault_mid_scan_exits_1_with_the_resume_command(tmp_path: Path, capsys) -> None:
    # issue 13: every mid-scan board fault exited 2 with no --resume hint (the runner's ScanError was
    # taken for a user error). Line 17 is step 1's M71T2: the board reboots instead.
    out = tmp_path / "scan"
    assert main(scan_args(out, "--port", "sim://horus?reset=17")) == 1
    err = error_lines(capsys)
    assert len(err) == 1 and "scan failed: BoardResetError" in err[0], err
    command = shlex.split(err[0].split("continue it with: ", 1)[1])
    assert command[0] == "lasersurf" and command[-2:] == ["--resume", str(out / "session")]
    reader = SessionReader(out / "session")
    assert reader.stop.exit_status == "fail" and reader.stop.shutdown == [] and reader.first_incomplete_step() == 1
    assert not (out / "report.json").exists()

    resume = [w for w in command[1:] if not w.startswith("sim://") and w != "--port"]  # the fault was a one-off
    assert main(resume) == 2  # the rebooted board's position cannot be trusted: say what to do
    err = error_lines(capsys)
    assert len(err) == 1 and "position is in doubt (the board rebooted)" in err[0] and "--confirm-reset" in err[0]
    assert main([*resume, "--confirm-reset"]) == 0
    final = SessionReader(out / "session")
    assert final.complete and len(final.events) == 18 and final.resumes[0].board["position"] == "reset"
    assert json.loads((out / "report.json").read_text())["scan"]["exit_status"] == "success"


def test_a_finished_scan_whose_outputs_are_missing_is_recovered_by_replay(tmp_path: Path, capsys) -> None:
    # issue 13: killed after the stop line but before the outputs, --resume said "nothing to resume"
    # and not that `lasersurf replay SESSION -o OUTDIR` recovers the outputs (it does)
    out = tmp_path / "scan"
    assert main(scan_args(out)) == 0
    report = json.loads((out / "report.json").read_text())
    for name in ("report.json", "surface.json", "mesh.ply", "grid.npz"):
        (out / name).unlink()
    assert main(scan_args(out, "--resume", str(out / "session"))) == 2
    err = error_lines(capsys)
    assert len(err) == 1 and "nothing to resume" in err[0]
    command = err[0].split("make them from the recording: ", 1)[1].rstrip(")").replace("OUTDIR", str(out))
    assert main(["-q", *shlex.split(command)[1:]]) == 0
    again = json.loads((out / "report.json").read_text())
    assert again["fit"]["final"] == report["fit"]["final"]


KILLER = """
import os, signal, sys
from lasersurf.acquisition import session
from lasersurf.cli import main

signum, after = getattr(signal, sys.argv[1]), int(sys.argv[2])
record, count = session.SessionRecorder.__call__, [0]

def call(self, doc):  # the signal arrives once the after-th document is on disk
    record(self, doc)
    count[0] += 1
    if count[0] == after:
        os.kill(os.getpid(), signum)

session.SessionRecorder.__call__ = call
sys.exit(main(sys.argv[3:]))
"""


def run_killed(signame: str, after: int, args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", KILLER, signame, str(after), *args], capture_output=True,
                          text=True, timeout=600)


def test_sigterm_stops_the_scan_like_ctrl_c_and_it_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "scan"
    child = run_killed("SIGTERM", 8, scan_args(out))  # after step 2's first event
    err = child.stderr.strip().splitlines()
    assert child.returncode == 1 and len(err) == 1, child.stderr
    assert "scan stopped: terminated (SIGTERM)" in err[0] and f"--resume {out / 'session'}" in err[0]
    reader = SessionReader(out / "session")
    assert reader.stop.exit_status == "abort" and reader.stop.reason == "terminated (SIGTERM)"
    assert reader.stop.shutdown == []  # lasers and motor confirmed off
    command = shlex.split(err[0].split("continue it with: ", 1)[1])
    assert main([*command[1:], "--confirm-reset"]) == 0  # a new mock board: at 0, not where the table was
    assert SessionReader(out / "session").complete
