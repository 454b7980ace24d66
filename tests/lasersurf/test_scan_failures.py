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


# -- the fault-injection sweep through the CLI (issue 13, item 5) -------------------------------
# Each fault ends with exit 1 and one line: the --resume command (which then works, after
# --confirm-reset when the board's position is in doubt, and gives the uninterrupted scan's
# captures bit for bit), or, when every capture is recorded, the replay command that makes the
# outputs. The library-level sweep over every line is tests/acquisition/test_fault_sweep.py.

@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[int, int], str]:
    out = tmp_path_factory.mktemp("uninterrupted") / "scan"
    assert main(scan_args(out)) == 0
    return {(e.step, e.laser): e.sha256 for e in SessionReader(out / "session").events}


def recover(out: Path, code: int, err: list[str], capsys: pytest.CaptureFixture[str],
            expected: dict[tuple[int, int], str]) -> str:
    """Follow the failed scan's one line to a finished scan; returns what it took."""
    if code == 0:  # a fault the driver rides out (garbage it can skip)
        how = "unharmed"
    else:
        assert code == 1 and len(err) == 1, (code, err)
        if "continue it with: " in err[0]:
            command = shlex.split(err[0].split("continue it with: ", 1)[1])
            assert command[0] == "lasersurf" and command[-2:] == ["--resume", str(out / "session")]
            words = command[1:]
            if "--port" in words:  # the fault was a one-off: resume on a sound board
                at = words.index("--port")
                del words[at: at + 2]
            code, how = main(words), "resumed"
            if code == 2:
                message = error_lines(capsys)
                assert len(message) == 1 and "--confirm-reset" in message[0], message
                code, how = main([*words, "--confirm-reset"]), "confirmed"
            assert code == 0, error_lines(capsys)
        else:
            assert "every capture is recorded" in err[0] and "lasersurf replay" in err[0], err
            command = shlex.split(err[0].split("make the outputs with: ", 1)[1])
            assert main(["-q", *command[1:]]) == 0
            how = "replayed"
    final = SessionReader(out / "session")
    assert {(e.step, e.laser): e.sha256 for e in final.events} == expected
    assert json.loads((out / "report.json").read_text())["scan"]["events"] == len(expected)
    return how


@pytest.mark.parametrize(("fault", "how"), [
    # the reply to step 1's M71T2 never comes; each command makes a new mock board, standing at 0
    # where the first scan left the table at 60 deg, so the user must confirm here too
    ("drop=17", "confirmed"),
    ("reset=17", "confirmed"),  # the board reboots: its position is lost, the user must confirm
    ("disconnect=17", "confirmed"),  # the cable is pulled: the position is in doubt
    ("garbage=17", None),  # noise before a reply
])
def test_a_board_fault_mid_scan_ends_with_exit_1_and_recovers(tmp_path: Path, capsys, uninterrupted, fault: str,
                                                               how: str | None) -> None:
    out = tmp_path / "scan"
    code = main(scan_args(out, "--port", f"sim://horus?{fault}"))
    err = error_lines(capsys)
    if code == 1:
        reader = SessionReader(out / "session")
        assert reader.stop.exit_status == "fail" and reader.stop.events == len(reader.events)
    got = recover(out, code, err, capsys, uninterrupted)
    assert how is None or got == how


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["drop", "reset", "disconnect", "garbage"])
def test_a_board_fault_at_every_line_through_the_cli(tmp_path: Path, capsys, uninterrupted, kind: str) -> None:
    for line in range(1, 80):
        out = tmp_path / f"line{line}"
        code = main(scan_args(out, "--port", f"sim://horus?{kind}={line}"))
        err = error_lines(capsys)
        if code == 2 and not (out / "session").exists():  # while connecting: nothing recorded, one line
            assert len(err) == 1 and "error:" in err[0]
            continue
        recover(out, code, err, capsys, uninterrupted)


def killed_and_recovered(tmp_path: Path, capsys, expected, after: int) -> str:
    out = tmp_path / f"kill{after}"
    child = run_killed("SIGKILL", after, scan_args(out))
    assert child.returncode == -9, child.stderr
    reader = SessionReader(out / "session")
    assert reader.stop is None or after == 2 + len(expected)  # nothing could write a stop document
    code = main(scan_args(out, "--resume", str(out / "session")))
    err = error_lines(capsys)
    if code == 0:
        how = "resumed"
    elif "--confirm-reset" in " ".join(err):  # a new mock board stands at 0: where was the table?
        assert code == 2 and len(err) == 1
        assert main(scan_args(out, "--resume", str(out / "session"), "--confirm-reset")) == 0
        how = "confirmed"
    else:  # killed after the stop document: the outputs come from the recording
        assert code == 2 and len(err) == 1 and "nothing to resume" in err[0], err
        assert main(["-q", "replay", str(out / "session"), "-o", str(out)]) == 0
        how = "replayed"
    final = SessionReader(out / "session")
    assert final.complete and {(e.step, e.laser): e.sha256 for e in final.events} == expected
    return how


@pytest.mark.parametrize("after", [1, 9, 20])  # the start, step 2's first capture, the stop document
def test_a_kill_at_a_document_resumes(tmp_path: Path, capsys, uninterrupted, after: int) -> None:
    how = killed_and_recovered(tmp_path, capsys, uninterrupted, after)
    assert how == ("replayed" if after == 20 else "confirmed" if after > 1 else how)


@pytest.mark.slow
def test_a_kill_at_every_document_resumes(tmp_path: Path, capsys, uninterrupted) -> None:
    for after in range(1, 2 + len(uninterrupted) + 1):
        killed_and_recovered(tmp_path, capsys, uninterrupted, after)
