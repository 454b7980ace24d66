"""The scan runner: drives board and camera step by step and hands documents to consumers.

Per step: move and wait until the board reports the table Idle at the target, settle (on the
injected clock), flush the camera, capture the laser-off background, then each laser alone
(flushing and discarding ``plan.discard_frames`` frames after every change of lasers); lasers go
off before the next move.

Documents flow through one pipeline thread (so PNG encoding and disk writes overlap the next
move): it takes each capture's PNG bytes and hash (encoded, as soon as the capture is submitted,
on ``encode_threads`` threads: OpenCV's PNG coder is single-threaded and releases the GIL), builds
its :class:`~lasersurf.acquisition.documents.Event`, hands it to the *recorder* in capture order (a
failure there stops the scan: data would be lost; a capture is journaled only after its frame
file is durable), then to each *processing consumer*, each running on its own thread behind a
bounded queue (capture waits only when a queue is full; a failing processing consumer is
reported in the result and gets no more documents, the scan goes on).

Ctrl-C (or a :class:`TerminatedError`), an exception or a board fault: every laser off and the
motor off (closing the board, which resets it first, if a command fails), then a ``stop``
document with ``exit_status`` ``abort`` or ``fail`` and the reason; the error is then raised
(:class:`ScanError`, or the ``KeyboardInterrupt`` itself). A stop requested from another thread
(the ``stop`` event, as a user interface sets it) ends the scan the same way after the current
capture, with ``exit_status`` ``abort`` and the reason :data:`STOP_REASON`, and returns the result.
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from lasersurf.acquisition.board import LASERS, STEPS_PER_REV, Board, BoardError
from lasersurf.acquisition.camera import Camera, CameraSettings, Frame
from lasersurf.acquisition.clock import Clock
from lasersurf.acquisition.documents import (
    SOFTWARE,
    Consumer,
    Document,
    Event,
    Resume,
    Start,
    Stop,
    json_ready,
    software_version,
)
from lasersurf.acquisition.errors import AcquisitionError
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.acquisition.session import PNG_COMPRESSION, RecorderError, encode_frame, frame_name

log = logging.getLogger(__name__)

STOP_REASON = "stopped on request"


class _StopRequested(Exception):
    """The ``stop`` event was set: end the scan after the current capture."""


class TerminatedError(KeyboardInterrupt):
    """The process was asked to stop (SIGTERM): the scan ends as after Ctrl-C (lasers off, stop
    document), its reason the message of this exception."""


class ScanError(AcquisitionError):
    """The scan ended in failure; ``result`` holds its stop document."""

    def __init__(self, message: str, result: ScanResult) -> None:
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class ScanResult:
    """How a scan ended.

    Attributes
    ----------
    stop : Stop
        The stop document (also handed to the consumers).
    processing_errors : tuple of str
        One line per processing consumer that failed (it got no documents after its failure).
    """

    stop: Stop
    processing_errors: tuple[str, ...] = ()


def describe(device: object, attributes: Iterable[str]) -> dict[str, Any]:
    """The given attributes of a device that it has, as JSON types, plus its type name."""
    out: dict[str, Any] = {"type": type(device).__name__}
    for name in attributes:
        value = getattr(device, name, None)
        if isinstance(value, (str, int, float, bool)):
            out[name] = value
    return out


def table_position(angle_deg: float, steps_per_rev: int = STEPS_PER_REV) -> float:
    """The whole-motor-step angle the board stops at for a commanded angle, degrees."""
    step = 360.0 / steps_per_rev
    return round(angle_deg / step) * step


class BackgroundConsumer:
    """A consumer run on its own thread behind a bounded queue.

    Calling it enqueues the document (waiting while the queue is full). An exception in the
    consumer is kept (``error``), logged once, and later documents are dropped for it.

    Parameters
    ----------
    consumer : callable
        Receives the documents, in order, on the worker thread.
    maxsize : int
        Queue length (>= 1).
    """

    def __init__(self, consumer: Consumer, *, maxsize: int = 16) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize: expected >= 1, got {maxsize}")
        self.consumer = consumer
        self.error: str | None = None
        self._queue: queue.Queue[Document | None] = queue.Queue(maxsize)
        self._thread = threading.Thread(target=self._work, name=f"consumer-{_name(consumer)}", daemon=True)
        self._thread.start()

    def __call__(self, doc: Document) -> None:
        self._queue.put(doc)

    def _work(self) -> None:
        while True:
            doc = self._queue.get()
            if doc is None:
                return
            if self.error is not None:
                continue
            try:
                self.consumer(doc)
            except Exception as exc:  # reported, never fatal to the scan
                self.error = f"{_name(self.consumer)}: {type(exc).__name__}: {exc} (at {doc.name} {_label(doc)})"
                log.error("processing consumer failed, it gets no more documents: %s\n%s", self.error,
                          traceback.format_exc())

    def close(self) -> str | None:
        """Wait until every queued document is consumed; returns the error, if any."""
        self._queue.put(None)
        self._thread.join()
        return self.error


def _name(consumer: object) -> str:
    return getattr(consumer, "__name__", None) or type(consumer).__name__


def _label(doc: Document) -> str:
    return f"seq {doc.seq}" if isinstance(doc, Event) else ""


@dataclass(frozen=True, eq=False)
class _Capture:
    """A frame taken by the runner, waiting to become an event on the pipeline thread."""

    seq: int
    step: int
    laser: int
    commanded_deg: float
    angle_deg: float
    frame: Frame


class _Pipeline:
    """Captures and documents -> events -> recorder (critical) -> processing consumers."""

    def __init__(self, recorder: Consumer | None, processors: Sequence[Consumer], *, maxsize: int,
                 queue_size: int, compression: int, encode_threads: int) -> None:
        self.recorder = recorder
        self.processors = [BackgroundConsumer(p, maxsize=queue_size) for p in processors]
        self.compression = compression
        self.error: BaseException | None = None
        self._queue: queue.Queue[tuple[object, bool, bool] | None] = queue.Queue(max(1, maxsize))
        self._encoders = ThreadPoolExecutor(max(1, encode_threads), thread_name_prefix="scan-encode")
        self._thread = threading.Thread(target=self._work, name="scan-pipeline", daemon=True)
        self._thread.start()

    def check(self) -> None:
        """Raise :class:`RecorderError` if the recorder (or encoding) has failed."""
        if self.error is not None:
            raise RecorderError(f"recording failed, scan stopped: {type(self.error).__name__}: {self.error}") \
                from self.error

    def submit(self, item: _Capture | Document, *, record: bool = True, process: bool = True) -> None:
        """Queue a document, or a capture (its encoding starts now; it is recorded in turn)."""
        self.check()
        entry = self._encoders.submit(self._event, item) if isinstance(item, _Capture) else item
        self._queue.put((entry, record, process))

    def _work(self) -> None:
        while True:
            entry = self._queue.get()
            try:
                if entry is None:
                    return
                self._handle(*entry)
            finally:
                self._queue.task_done()

    def _handle(self, item: object, record: bool, process: bool) -> None:
        try:
            doc = item.result() if isinstance(item, Future) else item
        except Exception as exc:
            self.error = self.error or exc
            log.error("encoding a frame failed: %s", exc)
            return
        if record and self.recorder is not None and self.error is None:
            try:
                self.recorder(doc)  # type: ignore[arg-type]
            except Exception as exc:
                self.error = exc
                log.error("recorder failed: %s", exc)
        if process:
            for p in self.processors:
                p(doc)  # type: ignore[arg-type]

    def drain(self) -> None:
        """Wait until every submitted item has been recorded (or the recorder has failed)."""
        self._queue.join()

    def _event(self, c: _Capture) -> Event:
        image = c.frame.image
        image.setflags(write=False)
        png, digest = encode_frame(image, compression=self.compression)
        return Event(seq=c.seq, step=c.step, laser=c.laser, commanded_deg=c.commanded_deg, angle_deg=c.angle_deg,
                     frame=frame_name(c.step, c.laser), sha256=digest, timestamp=float(c.frame.timestamp),
                     camera=json_ready(dict(c.frame.metadata)), image=image, png=png)

    def put_last(self, stop: Stop) -> None:
        """Queue the stop document (also after a recorder failure: the consumers still get it)."""
        self._queue.put((stop, True, True))

    def finish(self) -> tuple[str, ...]:
        """Drain everything, stop the threads; returns the processing consumers' errors."""
        self._queue.put(None)
        self._thread.join()
        self._encoders.shutdown()
        errors = [p.close() for p in self.processors]
        return tuple(e for e in errors if e is not None)


class ScanRunner:
    """Runs a :class:`~lasersurf.acquisition.plan.ScanPlan` on a board and a camera.

    Parameters
    ----------
    plan : ScanPlan
    board : Board
        Connected board (the runner switches the motor on, and lasers and motor off at the end;
        it closes the board only to recover from a failed shutdown command).
    camera : Camera
        Opened camera.
    clock : Clock
        Time for settling (the board's clock with a simulated rig).
    recorder : callable, optional
        The critical consumer (a :class:`~lasersurf.acquisition.session.SessionRecorder`): its failure
        stops the scan.
    consumers : sequence of callables
        Processing consumers, each on its own thread behind a queue of ``queue_size``.
    queue_size : int
        Length of each processing consumer's queue.
    record_queue : int
        Captures that may wait for encoding and recording while the scan goes on (>= 1).
    encode_threads : int
        Threads encoding the queued captures' PNG frames (recorded in capture order all the same).
    rig, calibration, processing : mapping, optional
        Rig model (``RigModel.to_dict()``), calibration facts and processing options for the start
        document.
    progress : bool, optional
        Show a progress bar on stderr; default: only when stderr is a terminal.
    uid : str, optional
        Scan identifier (default: a random UUID).
    wall_time : callable
        Wall-clock time for the documents (Unix seconds).
    compression : int
        PNG zlib level of the frames.
    stop : threading.Event, optional
        Set it (from any thread) to end the scan after the current capture: lasers and motor
        off, a stop document with ``exit_status`` ``abort``, the result returned.
    """

    def __init__(self, plan: ScanPlan, *, board: Board, camera: Camera, clock: Clock,
                 recorder: Consumer | None = None, consumers: Sequence[Consumer] = (), queue_size: int = 16,
                 record_queue: int = 8, encode_threads: int = 2, rig: Mapping[str, Any] | None = None,
                 calibration: Mapping[str, Any] | None = None, processing: Mapping[str, Any] | None = None,
                 progress: bool | None = None,
                 uid: str | None = None, wall_time: Callable[[], float] = time.time,
                 compression: int = PNG_COMPRESSION, stop: threading.Event | None = None) -> None:
        self.plan = plan
        self.board = board
        self.camera = camera
        self.clock = clock
        self.recorder = recorder
        self.consumers = list(consumers)
        self.queue_size = queue_size
        self.record_queue = record_queue
        self.encode_threads = encode_threads
        self.rig = dict(rig) if rig is not None else None
        self.calibration = dict(calibration) if calibration is not None else None
        self.processing = dict(processing) if processing is not None else None
        self.progress = progress
        self.uid = uid or uuid.uuid4().hex
        self.wall_time = wall_time
        self.compression = compression
        self.stop = stop
        self.steps_per_rev = int(getattr(board, "steps_per_rev", STEPS_PER_REV))
        self.lasers = tuple(getattr(board, "lasers", LASERS))
        self._lasers_on: set[int] = set()
        self._submitted = 1  # sequence number of the next capture

    # ------------------------------------------------------------------ entry points

    def start_document(self, settings: CameraSettings) -> Start:
        """The start document of this scan (devices described as they are now)."""
        board = describe(self.board, ("name", "dialect", "version", "speed", "acceleration", "steps_per_rev"))
        camera = describe(self.camera, ("source",))
        camera.update({k: v for k, v in settings.to_dict().items() if v is not None})
        return Start(uid=self.uid, time=self.wall_time(), plan=self.plan.to_dict(), board=board, camera=camera,
                     rig=self.rig, calibration=self.calibration, processing=self.processing,
                     software={"name": SOFTWARE, "version": software_version()})

    def run(self) -> ScanResult:
        """Scan every step of the plan; returns the result or raises :class:`ScanError`."""
        settings = self.camera.configure(CameraSettings(exposure=self.plan.exposure_s))
        start = self.start_document(settings)
        return self._execute(from_step=0, seq=1, opening=[(start, True, True)])

    def resume(self, start: Start, recorded: Iterable[Event], *, from_step: int, next_seq: int,
               board: Mapping[str, Any], reason: str) -> ScanResult:
        """Continue a recorded scan at ``from_step`` (the board's origin already re-established).

        The processing consumers first receive the recorded ``start`` and events (with frames),
        so they see the whole session as a replay of it would show it; the recorder receives a
        :class:`~lasersurf.acquisition.documents.Resume` document, then the new events.

        Parameters
        ----------
        start : Start
            The session's start document.
        recorded : iterable of Event
            The kept events of the steps before ``from_step``, with frames, in order (consumed
            lazily, so frames are loaded as the consumers' queues accept them).
        from_step : int
            First step to capture.
        next_seq : int
            Sequence number of the first new event (number of recorded events + 1).
        board : mapping
            How the position was re-established (goes into the resume document).
        reason : str
            Why the scan is resumed.
        """
        if self.plan.exposure_s is not None:
            self.camera.configure(CameraSettings(exposure=self.plan.exposure_s))
        resume = Resume(time=self.wall_time(), from_step=from_step, next_seq=next_seq, board=dict(board),
                        reason=reason)

        def opening() -> Iterator[tuple[Document, bool, bool]]:
            yield start, False, True
            for event in recorded:
                yield event, False, True
            yield resume, True, False

        return self._execute(from_step=from_step, seq=next_seq, opening=opening())

    # ------------------------------------------------------------------ the scan

    def _execute(self, *, from_step: int, seq: int, opening: Iterable[tuple[Document, bool, bool]]) -> ScanResult:
        pipeline = _Pipeline(self.recorder, self.consumers, maxsize=self.record_queue, queue_size=self.queue_size,
                             compression=self.compression, encode_threads=self.encode_threads)
        show = self.progress if self.progress is not None else sys.stderr.isatty()
        bar = tqdm(total=self.plan.step_count, initial=from_step, desc="scan", unit="step", file=sys.stderr,
                   disable=not show, dynamic_ncols=True)
        status, reason = "success", ""
        failure: BaseException | None = None
        self._submitted = seq
        try:
            for doc, record, process in opening:
                pipeline.submit(doc, record=record, process=process)
            self._steps(pipeline, bar, from_step, seq)
        except KeyboardInterrupt as exc:
            reason = str(exc) if isinstance(exc, TerminatedError) else "interrupted (Ctrl-C)"
            status, failure = "abort", exc
        except _StopRequested:
            status, reason = "abort", STOP_REASON
        except Exception as exc:
            status, failure = "fail", exc
            reason = f"{type(exc).__name__}: {exc}"
        finally:
            bar.close()
        problems = self._shutdown()
        pipeline.drain()
        if failure is None and pipeline.error is not None:
            status, reason = "fail", f"RecorderError: recording failed: {pipeline.error}"
        stop = Stop(time=self.wall_time(), exit_status=status, reason=reason, events=self._submitted - 1,
                    shutdown=problems)
        pipeline.put_last(stop)
        errors = pipeline.finish()
        result = ScanResult(stop=stop, processing_errors=errors)
        if isinstance(failure, KeyboardInterrupt):
            raise failure
        if status == "fail":
            raise ScanError(f"scan failed: {reason}", result) from (failure or pipeline.error)
        return result

    def _steps(self, pipeline: _Pipeline, bar: tqdm, from_step: int, seq: int) -> None:
        plan, board, camera = self.plan, self.board, self.camera
        board.motor_on()
        self._set_lasers(0, force=True)
        for step in range(from_step, plan.step_count):
            pipeline.check()
            self._check_stop()
            commanded = plan.angle(step)
            board.move_to(commanded)
            angle = table_position(commanded, self.steps_per_rev)
            self.clock.sleep(plan.settle_s)
            camera.flush()
            for laser in plan.captures:
                pipeline.check()
                self._check_stop()
                if self._set_lasers(laser):
                    camera.flush()
                    for _ in range(plan.discard_frames):
                        camera.read()
                frame = camera.read()
                pipeline.submit(_Capture(seq, step, laser, commanded, angle, frame))
                seq += 1
                self._submitted = seq
            self._set_lasers(0)
            bar.update(1)
        board.motor_off()

    def _check_stop(self) -> None:
        if self.stop is not None and self.stop.is_set():
            raise _StopRequested

    def _set_lasers(self, laser: int, *, force: bool = False) -> bool:
        """Make ``laser`` (0: none) the only laser on; returns whether anything changed."""
        want = {laser} if laser else set()
        changed = False
        for index in sorted((set(self.lasers) if force else self._lasers_on) - want):
            self.board.laser_off(index)
            self._lasers_on.discard(index)
            changed = True
        for index in sorted(want - self._lasers_on):
            self.board.laser_on(index)
            self._lasers_on.add(index)
            changed = True
        return changed

    def _shutdown(self) -> list[str]:
        """Every laser off and the motor off; close the board if a command fails. Problems found."""
        problems: list[str] = []
        try:
            for index in self.lasers:
                self.board.laser_off(index)
            self._lasers_on.clear()
            self.board.motor_off()
            return problems
        except BoardError as exc:
            problems.append(f"shutdown command failed ({exc}); closing the board to reset it")
        try:
            self.board.close()
            self._lasers_on.clear()
        except BoardError as exc:
            problems.append(str(exc))
        return problems
