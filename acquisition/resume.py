"""Resume an interrupted scan: find the first incomplete step, re-establish the board's origin.

A session interrupted at any point (process killed, Ctrl-C, board fault) is continued in its
own directory from the first step whose captures are not all recorded; the steps before it are
kept, the incomplete one is captured again (a ``resume`` document marks where).

The table's origin is re-established before the board is zeroed again, through the board's
own protocol (:meth:`~lasersurf.acquisition.board.Board.probe`, ``connect``, ``zero``):

- The board is asked for its status *before* the handshake. If it answers Idle at a position
  the interrupted scan could have left it at (the last recorded step's angle or the next
  step's), it **kept** its position: the driver connects, turns the table back to the recorded
  origin (the nearest multiple of a full turn) and zeroes it there.
- Otherwise (it printed its hello on its own, as an Arduino does when the port is opened, is in
  alarm, stands somewhere else, or cannot report a position at all, as the FabScan firmware)
  the board was **reset** and its position is lost. The user must put the table back where the scan
  started and say so (``confirm_reset=True``, the CLI's confirmation flag);
  :class:`ResumeConfirmationError` explains this.
- The position is also in doubt, and confirmation needed, when the interrupted scan's stop
  document says the board rebooted, raised an alarm, lost its link or its motor stalled
  (:func:`position_doubt`), and when the board stands at 0 while the scan may have left the table
  elsewhere: a board that restarted stands at 0 too, and its status cannot tell the two apart.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from lasersurf.acquisition.board import (
    Board,
    BoardAlarmError,
    BoardDisconnectedError,
    BoardProbe,
    BoardResetError,
    MotorStuckError,
)
from lasersurf.acquisition.camera import Camera
from lasersurf.acquisition.clock import Clock
from lasersurf.acquisition.documents import Consumer, SessionError, Stop
from lasersurf.acquisition.runner import ScanResult, ScanRunner, table_position
from lasersurf.acquisition.session import PNG_COMPRESSION, SessionReader, SessionRecorder

log = logging.getLogger(__name__)


class ResumeError(SessionError):
    """The session cannot be resumed (finished already, or the board cannot be found)."""


class ResumeConfirmationError(ResumeError):
    """The board lost its position: the user must put the table at the origin and confirm."""


#: Stop reasons (the failure's class name) after which the board's position cannot be trusted.
POSITION_LOST = {
    BoardResetError.__name__: "the board rebooted",
    BoardAlarmError.__name__: "the board raised an alarm (a move may have been cut short)",
    BoardDisconnectedError.__name__: "the board's link was lost (it may have been unplugged or restarted)",
    MotorStuckError.__name__: "a move did not finish (the motor may have stalled)",
}


def position_doubt(stop: Stop | None) -> str | None:
    """Why the interrupted scan's stop document puts the board's position in doubt (None: it does not).

    The runner records a failure as ``"<ErrorClass>: <message>"``; :data:`POSITION_LOST` lists the
    classes after which a board's step count may no longer match the table.
    """
    if stop is None:
        return None
    name = stop.reason.split(":", 1)[0].strip()
    return POSITION_LOST.get(name)


def reestablish_origin(board: Board, probe: BoardProbe, candidates: Sequence[float], *,
                       confirm_reset: bool, doubt: str | None = None) -> dict[str, object]:
    """Connect ``board`` so that its zero is the session's origin; returns what was done.

    Parameters
    ----------
    board : Board
        Not yet connected driver (the probe was taken on its port).
    probe : BoardProbe
        The board's status before the handshake (:meth:`Board.probe`).
    candidates : sequence of float
        Positions (degrees from the origin) where the interrupted scan may have left the table.
    confirm_reset : bool
        The user confirms the table stands at the origin (needed when the position was lost).
    doubt : str, optional
        Why the position cannot be trusted whatever the board says (:func:`position_doubt`).
    """
    half_step = 180.0 / board.steps_per_rev
    found = probe.position_deg
    at_candidate = found is not None and any(abs(found - c) <= half_step for c in candidates)
    elsewhere = [c for c in candidates if abs(c) > half_step]
    if doubt is None and found == 0.0 and elsewhere:
        doubt = (f"it stands at 0 deg, where a restarted board stands too, and the scan may have left the table at "
                 f"{' or '.join(f'{c:.4f}' for c in elsewhere)} deg")
    kept = doubt is None and not probe.hello_seen and probe.state == "Idle" and at_candidate
    info: dict[str, object] = {"state": probe.state, "found_deg": found, "hello_seen": probe.hello_seen}
    if kept:
        assert found is not None
        position = table_position(found, board.steps_per_rev)
        board.connect()  # zero here, at `position` from the origin
        back = -position + 360.0 * round(position / 360.0)
        if back != 0.0:
            board.motor_on()
            board.move_to(back)
            board.zero()  # zero at the origin
        info.update(position="kept", homed_by_deg=back, confirmed=False)
        log.info("board kept its position (%.4f deg): table turned back to the origin", position)
        return info
    why = (doubt if doubt is not None and at_candidate else
           "it printed its hello (it reset, e.g. when the port was opened)" if probe.hello_seen else
           "the board cannot report where the table stands" if found is None else
           f"it is in state {probe.state}" if probe.state != "Idle" else
           f"it stands at {found:.3f} deg, expected one of "
           f"{', '.join(f'{c:.4f}' for c in candidates)} deg")
    if not confirm_reset:
        doubted = doubt is not None and at_candidate
        lost = "the board's position is in doubt" if doubted else "the board lost the scan's position"
        raise ResumeConfirmationError(
            f"{board.name}: {lost} ({why}); turn the table back to where the scan "
            "started and confirm it to resume (confirm_reset=True, --confirm-reset)")
    board.connect()
    info.update(position="reset", homed_by_deg=0.0, confirmed=True, why=why)
    log.warning("board was reset (%s); the user confirmed the table is at the origin", why)
    return info


def check_resumable(reader: SessionReader) -> None:
    """Raise :class:`ResumeError` if nothing is left to capture (saying how to make the outputs)."""
    if reader.complete:
        raise ResumeError(f"{reader.directory}: the scan finished successfully; nothing to resume (if its outputs "
                          f"are missing, make them from the recording: lasersurf replay {reader.directory} -o OUTDIR)")
    if reader.first_incomplete_step() == reader.plan.step_count:  # a fault after the last capture
        why = reader.stop.reason if reader.stop is not None else "no stop document"
        raise ResumeError(f"{reader.directory}: every capture of the scan is recorded (it ended after the last one: "
                          f"{why}); nothing to resume: make the outputs from the recording: lasersurf replay "
                          f"{reader.directory} -o OUTDIR")


def resume_scan(session: str | Path, *, board: Board, camera: Camera, clock: Clock,
                consumers: Sequence[Consumer] = (), confirm_reset: bool = False, progress: bool | None = None,
                queue_size: int = 16, record_queue: int = 8, wall_time: Callable[[], float] = time.time,
                compression: int = PNG_COMPRESSION, stop: threading.Event | None = None) -> ScanResult:
    """Continue an interrupted scan in its session directory.

    Parameters
    ----------
    session : str or Path
        The session directory.
    board : Board
        A driver on the scanner's port, **not connected** (its status is probed first).
    camera : Camera
        Opened camera.
    clock : Clock
        Time for settling and deadlines.
    consumers : sequence of callables
        Processing consumers: they first receive the recorded part of the session.
    confirm_reset : bool
        The table was put back at the origin by hand (required when the board lost its position).
    progress, queue_size, record_queue, wall_time, compression, stop
        As for :class:`~lasersurf.acquisition.runner.ScanRunner`.

    Raises
    ------
    ResumeError
        The session already finished successfully.
    ResumeConfirmationError
        The board lost its position and ``confirm_reset`` is False.
    """
    reader = SessionReader(session)
    check_resumable(reader)
    reader.verify()
    plan = reader.plan
    first = reader.first_incomplete_step()
    candidates = {table_position(plan.angle(s), board.steps_per_rev) for s in (first - 1, first)
                  if 0 <= s < plan.step_count}
    if first == 0:
        candidates.add(0.0)
    probe = board.probe()
    info = reestablish_origin(board, probe, sorted(candidates), confirm_reset=confirm_reset,
                              doubt=position_doubt(reader.stop))
    previous = reader.stop.reason if reader.stop is not None else "no stop document (the process was interrupted)"
    recorder = SessionRecorder(reader.directory, append=True, compression=compression)
    runner = ScanRunner(plan, board=board, camera=camera, clock=clock, recorder=recorder, consumers=consumers,
                        queue_size=queue_size, record_queue=record_queue, progress=progress,
                        uid=reader.start.uid, wall_time=wall_time, compression=compression, stop=stop)
    kept = [e for e in reader.events if e.step < first]
    return runner.resume(reader.start, (reader.load(e) for e in kept), from_step=first, next_seq=len(kept) + 1,
                         board=info, reason=previous)
