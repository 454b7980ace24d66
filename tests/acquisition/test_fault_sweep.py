"""Fault-injection sweep (issue 13, item 5): a board fault at every line a small scan sends, and a
Ctrl-C at every document it records. Each one ends with the lasers off (or, when the link is gone,
the stop document saying so and the firmware's own timer switching them off), a stop document
that matches the recording, and a resume that gives the uninterrupted scan, frame for frame, or a
confirmation error saying what to do (after which it does), or, when every capture is recorded,
an error naming ``lasersurf replay``. A fault in the switching off after the last capture ends
the scan with success and the problem in the stop document.

The rig is the simulated one (mock horus-fw behind a pyserial port, ray-cast camera, virtual time):
the faults are the mock firmware's (dropped reply, reboot, pulled cable, garbage bytes), counted by
the lines it receives. The default run sweeps every line of a 3-step scan with one laser (~40
lines, 4 kinds of fault) in well under a minute of CPU; ``slow`` sweeps a 4-step scan with both
lasers.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from lasersurf.acquisition import AcquisitionError
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.acquisition.resume import ResumeConfirmationError, ResumeError, resume_scan
from lasersurf.acquisition.runner import ScanError, ScanRunner
from lasersurf.acquisition.session import SessionReader, SessionRecorder
from lasersurf.simulators.firmware import LASER_AUTO_OFF, Faults
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.rig_session import SimulatedScanner, simulated_scanner
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import ciclop

SMALL = ScanPlan(steps_per_revolution=3, lasers=(1,), settle_s=0.05, discard_frames=0)
LARGER = ScanPlan(steps_per_revolution=4, lasers=(1, 2), settle_s=0.05, discard_frames=1)
KINDS = ("drop", "reset", "disconnect", "garbage")
CONNECT_LINES = simulated_scanner(rig=ciclop(0.25), auto_reset=False).firmware.lines_received
"""Lines the driver sends while connecting (the hello, settings): a fault there stops before the scan."""


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(Scene(object=make_object("sphere", 50.0)), ciclop(0.25))


def frames_of(reader: SessionReader) -> dict[tuple[int, int], str]:
    """Each capture's frame hash: what an uninterrupted scan and a resumed one must share."""
    return {(e.step, e.laser): e.sha256 for e in reader.events}


def reference(renderer: Renderer, plan: ScanPlan, directory: Path) -> tuple[dict[tuple[int, int], str], int]:
    scanner = simulated_scanner(renderer=renderer, auto_reset=False)
    ScanRunner(plan, board=scanner.board, camera=scanner.camera, clock=scanner.clock,
               recorder=SessionRecorder(directory)).run()
    return frames_of(SessionReader(directory)), scanner.firmware.lines_received


@pytest.fixture(scope="module")
def small(renderer: Renderer, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[tuple[int, int], str], int]:
    return reference(renderer, SMALL, tmp_path_factory.mktemp("small") / "session")


def assert_ends_safe(scanner: SimulatedScanner, reader: SessionReader, *, link_gone: bool) -> None:
    """Lasers and motor off, and a stop document that matches what was recorded."""
    assert reader.stop is not None and reader.stop.exit_status in ("fail", "abort")
    assert reader.stop.events == len(reader.events)
    state = scanner.firmware.table_state()
    if link_gone:  # the host cannot switch them off: the stop document says so, the firmware's timer does
        assert any("link is gone" in p for p in reader.stop.shutdown), reader.stop.shutdown
        later = scanner.clock.now() + LASER_AUTO_OFF
        assert scanner.firmware.table_state(later).lasers_on == frozenset()
    else:
        assert reader.stop.shutdown == [] and state.lasers_on == frozenset() and not state.motor_enabled


def assert_resumes(scanner: SimulatedScanner, directory: Path, expected: dict[tuple[int, int], str]) -> str:
    """Resume on a new connection to the same firmware; returns how ("kept" or "reset")."""
    try:
        result = resume_scan(directory, board=scanner.new_board(), camera=scanner.camera, clock=scanner.clock)
    except ResumeConfirmationError as exc:
        message = str(exc)
        assert "\n" not in message and "where the scan started" in message and "--confirm-reset" in message, message
        scanner.firmware.power_cycle()  # the user puts the table back at the origin (as a reboot leaves it)
        result = resume_scan(directory, board=scanner.new_board(), camera=scanner.camera, clock=scanner.clock,
                             confirm_reset=True)
    assert result.stop.exit_status == "success"
    final = SessionReader(directory)
    assert final.complete and frames_of(final) == expected  # the same captures, bit for bit
    state = scanner.firmware.table_state()
    assert state.lasers_on == frozenset() and not state.motor_enabled
    return final.resumes[-1].board["position"]


def fault_at(renderer: Renderer, plan: ScanPlan, directory: Path, expected: dict[tuple[int, int], str],
             kind: str, line: int) -> str:
    """One fault at one line: the scan fails safe and resumes (or was not disturbed at all)."""
    try:
        scanner = simulated_scanner(renderer=renderer, faults=Faults(**{kind: line}), auto_reset=False)
    except AcquisitionError as exc:  # while connecting: before the scan, nothing to record or resume
        assert line <= CONNECT_LINES and "\n" not in str(exc), (line, exc)
        return "before"
    runner = ScanRunner(plan, board=scanner.board, camera=scanner.camera, clock=scanner.clock,
                        recorder=SessionRecorder(directory))
    try:
        runner.run()
    except ScanError:
        pass
    else:  # a fault in the switching off after the last capture: said in the stop document
        final = SessionReader(directory)
        assert final.complete and frames_of(final) == expected
        gone = any("link is gone" in p for p in final.stop.shutdown)
        later = scanner.clock.now() + (LASER_AUTO_OFF if gone else 0.0)  # the firmware's timer, if need be
        assert scanner.firmware.table_state(later).lasers_on == frozenset()
        if final.stop.shutdown:
            assert "shutdown command failed" in final.stop.shutdown[0], final.stop.shutdown
            return "shutdown"
        return "unharmed"
    reader = SessionReader(directory)
    assert_ends_safe(scanner, reader, link_gone=kind == "disconnect")
    if kind == "disconnect":  # the user plugs the cable back in: a USB-powered board restarts
        scanner.firmware.connected = True
        scanner.firmware.power_cycle()
    if reader.first_incomplete_step() == plan.step_count:  # a fault after the last capture
        # found by this sweep: a resume wrote a resume document from step 3 of 3, which made the
        # session unreadable; now nothing is left to resume and replay makes the outputs
        with pytest.raises(ResumeError, match=r"every capture of the scan is recorded .* lasersurf replay"):
            resume_scan(directory, board=scanner.new_board(), camera=scanner.camera, clock=scanner.clock)
        assert frames_of(SessionReader(directory)) == expected
        return "replay"
    how = assert_resumes(scanner, directory, expected)
    if kind in ("reset", "disconnect"):  # the stop reason puts the position in doubt: never "kept"
        assert how == "reset", (kind, line, how)
    return how


@pytest.mark.parametrize("kind", KINDS)
def test_a_board_fault_at_every_line_ends_safe_and_resumes(renderer: Renderer, small, tmp_path: Path,
                                                           kind: str) -> None:
    expected, lines = small
    assert 20 < lines < 80
    outcomes = {line: fault_at(renderer, SMALL, tmp_path / f"line{line}", expected, kind, line)
                for line in range(1, lines + 1)}
    scan = {line: how for line, how in outcomes.items() if line > CONNECT_LINES}
    # every line matters: each fault stops the scan, or is said in its stop document
    assert "unharmed" not in scan.values() and "before" not in scan.values(), outcomes
    assert {"kept" if kind in ("drop", "garbage") else "reset", "replay", "shutdown"} <= set(scan.values()), outcomes


class InterruptingCamera:
    """The simulated camera, with Ctrl-C arriving during its ``after``-th read."""

    def __init__(self, camera, after: int) -> None:
        self.camera, self.after, self.reads = camera, after, 0

    def __getattr__(self, name: str):
        return getattr(self.camera, name)

    def read(self):
        self.reads += 1
        if self.reads == self.after:
            raise KeyboardInterrupt
        return self.camera.read()


def test_ctrl_c_after_every_document_ends_safe_and_resumes(renderer: Renderer, small, tmp_path: Path) -> None:
    expected, _ = small
    for after in range(1, len(expected) + 1):  # during the read of each capture: after the start, each event
        directory = tmp_path / f"read{after}"
        scanner = simulated_scanner(renderer=renderer, auto_reset=False)  # reconnecting does not reboot it
        runner = ScanRunner(SMALL, board=scanner.board, camera=InterruptingCamera(scanner.camera, after),
                            clock=scanner.clock, recorder=SessionRecorder(directory))
        with pytest.raises(KeyboardInterrupt):
            runner.run()
        reader = SessionReader(directory)
        assert len(reader.events) == after - 1 and "Ctrl-C" in reader.stop.reason, after
        assert_ends_safe(scanner, reader, link_gone=False)
        assert assert_resumes(scanner, directory, expected) == "kept"  # the board kept its position


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_a_board_fault_at_every_line_of_a_larger_scan(renderer: Renderer, tmp_path: Path, kind: str) -> None:
    expected, lines = reference(renderer, LARGER, tmp_path / "reference")
    for line in range(1, lines + 1):
        fault_at(renderer, LARGER, tmp_path / f"line{line}", expected, kind, line)
