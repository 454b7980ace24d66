"""Resume: SIGKILLed scans (subprocess) lose no completed step and resume to the uninterrupted session."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from lasersurf.acquisition.documents import Document, Event, SessionError, Start, Stop
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.acquisition.resume import (
    BoardProbe,
    ResumeConfirmationError,
    ResumeError,
    position_doubt,
    reestablish_origin,
    resume_scan,
)
from lasersurf.acquisition.runner import ScanError, ScanRunner
from lasersurf.acquisition.session import JOURNAL, SessionReader, SessionRecorder
from lasersurf.simulators.firmware import Faults
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.rig_session import simulated_scanner
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import ciclop

PLAN = ScanPlan(steps_per_revolution=6, lasers=(1, 2), settle_s=0.05, discard_frames=1)
REPO = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent("""
    import os, signal, sys, threading
    from lasersurf import simulators
    from lasersurf.acquisition import session as session_module
    from lasersurf.acquisition.plan import ScanPlan
    from lasersurf.acquisition.runner import ScanRunner
    from lasersurf.acquisition.session import SessionRecorder
    from lasersurf.simulators.renderer import Renderer
    from lasersurf.simulators.rig_session import simulated_scanner
    from lasersurf.simulators.scene import Scene, make_object
    from lasersurf.simulators.simrig import ciclop

    directory, plan_file, mode, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    count = [0]

    def die():
        os.kill(os.getpid(), signal.SIGKILL)

    real_replace, real_write_all = os.replace, session_module._write_all
    if mode == "after_rename":  # the n-th frame is in place, its event line not written yet
        def patched_replace(a, b):
            real_replace(a, b)
            count[0] += 1
            if count[0] == n:
                die()
        os.replace = patched_replace
    elif mode == "start_line":  # half of the start line written: the journal must not exist yet
        def patched_write_all(fd, data):
            if data.startswith(b'{"name":"start"'):
                real_write_all(fd, data[: len(data) // 2])
                die()
            real_write_all(fd, data)
        session_module._write_all = patched_write_all
    elif mode in ("torn_line", "torn_frame"):  # half of the n-th event line / frame file written
        def patched_write_all(fd, data):
            is_line = data.startswith(b'{"name":"event"')
            if is_line == (mode == "torn_line") and not data.startswith(b'{"name":"start"'):
                count[0] += 1
                if count[0] == n:
                    real_write_all(fd, data[: len(data) // 2])
                    die()
            real_write_all(fd, data)
        session_module._write_all = patched_write_all

    def announce(doc):
        if doc.name == "event":
            print("event", doc.seq, flush=True)
            if mode == "external" and doc.seq == n:
                threading.Event().wait()  # hold here until the parent kills the process

    renderer = Renderer(Scene(object=make_object("sphere", 50.0)), ciclop(0.25))
    scanner = simulated_scanner(renderer=renderer)
    runner = ScanRunner(ScanPlan.from_toml(plan_file), board=scanner.board, camera=scanner.camera,
                        clock=scanner.clock, recorder=SessionRecorder(directory), consumers=[announce],
                        rig=scanner.rig_dict(), queue_size=1, record_queue=1)
    runner.run()
    print("finished", flush=True)
""")


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(Scene(object=make_object("sphere", 50.0)), ciclop(0.25))


@pytest.fixture(scope="module")
def reference(renderer: Renderer, tmp_path_factory: pytest.TempPathFactory) -> SessionReader:
    directory = tmp_path_factory.mktemp("reference") / "session"
    scanner = simulated_scanner(renderer=renderer)
    ScanRunner(PLAN, board=scanner.board, camera=scanner.camera, clock=scanner.clock,
               recorder=SessionRecorder(directory)).run()
    reader = SessionReader(directory)
    assert reader.complete and len(reader.events) == 18
    return reader


def _keys(reader: SessionReader) -> list:
    return [(e.seq, *e.key()) for e in reader.events]


def _run_child(directory: Path, mode: str, n: int, tmp_path: Path) -> str:
    plan_file = tmp_path / "plan.toml"
    plan_file.write_text(PLAN.to_toml_string())
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(directory), str(plan_file), mode, str(n)],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out = []
    if mode == "external":
        assert child.stdout is not None
        for line in child.stdout:
            out.append(line)
            if line.strip() == f"event {n}":
                os.kill(child.pid, signal.SIGKILL)
                break
    rest, err = child.communicate(timeout=120)
    assert child.returncode == -signal.SIGKILL, err
    return "".join(out) + rest


@pytest.mark.parametrize(("mode", "n", "durable"), [
    ("after_rename", 5, 4),  # frame 5 renamed into place, its line never written
    ("torn_frame", 8, 7),  # frame 8 half written to its temporary file
    ("torn_line", 7, 6),  # the line of event 7 half written
    ("external", 10, 10),  # killed by the parent at some point after event 10 was recorded
])
def test_sigkill_loses_no_completed_step_and_resumes_to_the_uninterrupted_session(
        renderer: Renderer, reference: SessionReader, tmp_path: Path, mode: str, n: int, durable: int) -> None:
    directory = tmp_path / "session"
    output = _run_child(directory, mode, n, tmp_path)
    assert "finished" not in output
    reader = SessionReader(directory)
    reader.verify()
    assert reader.stop is None
    if mode == "external":
        assert durable <= len(reader.events) < 18
    else:
        assert len(reader.events) == durable
    assert reader.torn_bytes > 0 if mode == "torn_line" else reader.torn_bytes == 0
    # every recorded event is exactly the reference's
    assert _keys(reader) == _keys(reference)[: len(reader.events)]
    first = reader.first_incomplete_step()
    assert first == len(reader.events) // 3

    # the board died with the process: a fresh one at 0 deg, on a link that does not reset it when opened
    # (an Arduino on USB resets, prints its hello, and so always needs the confirmation)
    scanner = simulated_scanner(renderer=renderer, connect=False, auto_reset=False)
    if first >= 1:  # a fresh board at 0 deg: not where the scan left the table, or (step 1) not told apart from it
        match = "turn the table back to where the scan started"
        if first == 1:
            match = r"position is in doubt \(it stands at 0 deg, where a restarted board stands too.*59\.9625 deg\)"
        with pytest.raises(ResumeConfirmationError, match=match):
            resume_scan(directory, board=scanner.board, camera=scanner.camera, clock=scanner.clock)
    seen: list[Document] = []
    result = resume_scan(directory, board=scanner.board, camera=scanner.camera, clock=scanner.clock,
                         consumers=[seen.append], confirm_reset=True)
    assert result.stop.exit_status == "success" and result.stop.events == 18
    final = SessionReader(directory)
    final.verify()
    assert final.complete and _keys(final) == _keys(reference)
    assert len(final.resumes) == 1 and final.resumes[0].from_step == first
    assert final.resumes[0].board["position"] == ("kept" if first == 0 else "reset")
    assert not any(p.name.endswith(".tmp") for p in (directory / "frames").iterdir())
    # the processing consumers saw the whole session, as a replay would show it
    assert isinstance(seen[0], Start) and isinstance(seen[-1], Stop)
    events = [d for d in seen if isinstance(d, Event)]
    assert [(e.seq, *e.key()) for e in events] == _keys(reference)
    for mine, theirs in zip(events, reference.events, strict=True):
        assert np.array_equal(mine.image, reference.load(theirs).image)


class InterruptingCamera:
    """The simulated camera, with Ctrl-C arriving during the ``after``-th read."""

    def __init__(self, camera, after: int) -> None:
        self.camera, self.after, self.reads = camera, after, 0

    def __getattr__(self, name: str):
        return getattr(self.camera, name)

    def read(self):
        self.reads += 1
        if self.reads == self.after:
            raise KeyboardInterrupt
        return self.camera.read()


def test_board_that_kept_its_position_is_homed_without_confirmation(
        renderer: Renderer, reference: SessionReader, tmp_path: Path) -> None:
    directory = tmp_path / "session"
    scanner = simulated_scanner(renderer=renderer, auto_reset=False)  # a link that does not reset the board
    camera = InterruptingCamera(scanner.camera, after=19)  # Ctrl-C during step 3 (at 180 deg)
    with pytest.raises(KeyboardInterrupt):
        ScanRunner(PLAN, board=scanner.board, camera=camera, clock=scanner.clock,
                   recorder=SessionRecorder(directory)).run()
    reader = SessionReader(directory)
    assert reader.stop.exit_status == "abort" and reader.first_incomplete_step() == 3
    assert scanner.firmware.table_state().angle_deg == 180.0
    # a new host connection to the same (still powered) board; the homing move of 180 deg at 30 deg/s
    # takes 6.2 s, and horus-fw answers it only when done: far beyond the 2 s reply timeout
    board = scanner.new_board(speed=30.0)
    t0 = scanner.clock.now()
    result = resume_scan(directory, board=board, camera=scanner.camera, clock=scanner.clock)
    assert scanner.clock.now() - t0 >= 6.0
    assert result.stop.exit_status == "success"
    final = SessionReader(directory)
    assert _keys(final) == _keys(reference)
    info = final.resumes[0].board
    assert info["position"] == "kept" and info["found_deg"] == 180.0 and info["homed_by_deg"] == -180.0
    assert final.resumes[0].reason == "interrupted (Ctrl-C)"
    with pytest.raises(ResumeError, match="finished successfully; nothing to resume"):
        resume_scan(directory, board=scanner.new_board(), camera=scanner.camera, clock=scanner.clock)


def test_an_arduino_that_resets_when_the_port_opens_needs_confirmation(
        renderer: Renderer, reference: SessionReader, tmp_path: Path) -> None:
    directory = tmp_path / "session"
    scanner = simulated_scanner(renderer=renderer)  # USB Arduino: DTR resets it on every open
    camera = InterruptingCamera(scanner.camera, after=19)
    with pytest.raises(KeyboardInterrupt):
        ScanRunner(PLAN, board=scanner.board, camera=camera, clock=scanner.clock,
                   recorder=SessionRecorder(directory)).run()
    with pytest.raises(ResumeConfirmationError, match=r"it printed its hello \(it reset, e.g. when the port"):
        resume_scan(directory, board=scanner.new_board(), camera=scanner.camera, clock=scanner.clock)
    assert scanner.firmware.table_state().angle_deg == 0.0  # RAM cleared by the reset: the position is gone
    result = resume_scan(directory, board=scanner.new_board(), camera=scanner.camera, clock=scanner.clock,
                         confirm_reset=True)
    assert result.stop.exit_status == "success"
    final = SessionReader(directory)
    assert _keys(final) == _keys(reference) and final.resumes[0].board["position"] == "reset"


def test_board_that_stands_elsewhere_needs_confirmation(renderer: Renderer, tmp_path: Path) -> None:
    directory = tmp_path / "session"
    scanner = simulated_scanner(renderer=renderer, auto_reset=False)
    camera = InterruptingCamera(scanner.camera, after=12)  # during step 2
    with pytest.raises(KeyboardInterrupt):
        ScanRunner(PLAN, board=scanner.board, camera=camera, clock=scanner.clock,
                   recorder=SessionRecorder(directory)).run()
    scanner.board = scanner.new_board()
    scanner.board.connect()
    scanner.board.move_to(33.0)  # another program zeroed the board and turned the table
    # 60 and 120 deg are not whole motor steps (3200 / 6): the table stops at the nearest ones
    with pytest.raises(ResumeConfirmationError, match=r"stands at 32\.962 deg, expected one of 59\.9625, 120\.0375"):
        resume_scan(directory, board=scanner.new_board(), camera=scanner.camera, clock=scanner.clock)


@pytest.mark.parametrize("leftover", ["killed while writing the start line", "empty journal of an older recorder"])
def test_a_scan_stopped_before_its_start_line_leaves_a_folder_a_new_scan_takes_over(
        renderer: Renderer, reference: SessionReader, tmp_path: Path, leftover: str) -> None:
    # issue 13: a kill right after session.jsonl was created (0 bytes, before the start line) was a
    # dead end: --resume said "no complete start document" and a new scan into it was refused
    directory = tmp_path / "session"
    if leftover.startswith("killed"):
        assert "finished" not in _run_child(directory, "start_line", 0, tmp_path)
        assert not (directory / JOURNAL).exists()  # the journal appears with its start line or not at all
    else:
        (directory / "frames").mkdir(parents=True)
        (directory / JOURNAL).write_bytes(b"")
    for attempt in (lambda: SessionReader(directory),
                    lambda: resume_scan(directory, board=simulated_scanner(renderer=renderer, connect=False).board,
                                        camera=None, clock=None)):
        with pytest.raises(SessionError, match="no scan was recorded here .*start the scan again"):
            attempt()
    scanner = simulated_scanner(renderer=renderer)
    ScanRunner(PLAN, board=scanner.board, camera=scanner.camera, clock=scanner.clock,
               recorder=SessionRecorder(directory)).run()
    final = SessionReader(directory)
    assert final.complete and _keys(final) == _keys(reference)
    assert sorted(p.name for p in directory.iterdir()) == ["frames", JOURNAL]


def test_a_board_that_rebooted_during_step_1_is_not_trusted(
        renderer: Renderer, reference: SessionReader, tmp_path: Path) -> None:
    # issue 13: a reset during step 1's commands (line 17 is step 1's M71T2) leaves the board at 0,
    # which matches step 0's angle: resume recorded "position: kept" and asked nothing, though on a
    # real rig the table stands at 60 deg and every later step would be off
    directory = tmp_path / "session"
    scanner = simulated_scanner(renderer=renderer, faults=Faults(reset=17))
    with pytest.raises(ScanError, match="BoardResetError"):
        ScanRunner(PLAN, board=scanner.board, camera=scanner.camera, clock=scanner.clock,
                   recorder=SessionRecorder(directory)).run()
    reader = SessionReader(directory)
    assert reader.stop.exit_status == "fail" and reader.first_incomplete_step() == 1
    state = scanner.firmware.table_state()
    assert state.angle_deg == 0.0 and not state.lasers_on
    with pytest.raises(ResumeConfirmationError, match=r"position is in doubt \(the board rebooted\)"):
        resume_scan(directory, board=scanner.new_board(), camera=scanner.camera, clock=scanner.clock)
    result = resume_scan(directory, board=scanner.new_board(), camera=scanner.camera, clock=scanner.clock,
                         confirm_reset=True)
    assert result.stop.exit_status == "success"
    final = SessionReader(directory)
    assert _keys(final) == _keys(reference)
    assert final.resumes[0].board["position"] == "reset" and final.resumes[0].board["why"] == "the board rebooted"


@pytest.mark.parametrize(("reason", "doubt"), [
    ("BoardResetError: sim://horus: board reset itself", "the board rebooted"),
    ("BoardAlarmError: sim://horus: 'ALARM: Abort during cycle'", "alarm"),
    ("BoardDisconnectedError: sim://horus: link lost", "link was lost"),
    ("MotorStuckError: sim://horus: move to 60 deg did not finish", "stalled"),
    ("BoardTimeoutError: sim://horus: no reply to 'M71T1'", None),
    ("UnexpectedReplyError: sim://horus: unreadable bytes", None),
    ("NoFrameError: camera: no frame", None),
    ("interrupted (Ctrl-C)", None),
])
def test_the_stop_reason_says_when_the_position_is_in_doubt(renderer: Renderer, reason: str, doubt: str | None) -> None:
    stop = Stop(time=0.0, exit_status="fail", reason=reason, events=7)
    found = position_doubt(stop)
    assert (found is None) if doubt is None else (doubt in found)
    if found is not None:  # even at a position the scan could have left the table at
        board = simulated_scanner(renderer=renderer, connect=False).board
        with pytest.raises(ResumeConfirmationError, match="position is in doubt"):
            reestablish_origin(board, BoardProbe("Idle", 180.0, False), [120.0375, 180.0], confirm_reset=False,
                               doubt=found)
    assert position_doubt(None) is None
