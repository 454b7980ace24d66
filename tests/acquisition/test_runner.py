"""Scan runner on the simulated rig: events and frames, replay bit-identical, failures, faults."""

from __future__ import annotations

import hashlib
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lasersurf.acquisition.camera import CameraSettings, CameraStateError, Frame, NoFrameError
from lasersurf.acquisition.documents import Document, Event, Start, Stop
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.acquisition import runner as runner_module
from lasersurf.acquisition.runner import STOP_REASON, BackgroundConsumer, ScanError, ScanRunner
from lasersurf.acquisition.session import ReplayCamera, SessionReader, SessionRecorder, encode_frame, replay
from lasersurf.simulators.firmware import LASER_AUTO_OFF, Faults
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.rig_session import SimulatedScanner, simulated_scanner
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import ciclop

PLAN = ScanPlan(steps_per_revolution=4, lasers=(1, 2), settle_s=0.1, discard_frames=1)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(Scene(object=make_object("sphere", 50.0)), ciclop(0.25))


class PeakColumns:
    """A deterministic processing consumer: per laser frame, the sub-pixel peak column per row.

    Background-subtracted red channel, argmax per row, centre of mass in a 5-pixel window;
    rows whose peak is below 20 are NaN.
    """

    def __init__(self) -> None:
        self.background: dict[int, np.ndarray] = {}
        self.peaks: dict[tuple[int, int], np.ndarray] = {}
        self.stop: Stop | None = None
        self.start: Start | None = None

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, Start):
            self.start = doc
        elif isinstance(doc, Stop):
            self.stop = doc
        elif isinstance(doc, Event):
            red = doc.image[:, :, 2].astype(np.float64)
            if doc.laser == 0:
                self.background[doc.step] = red
                return
            signal = np.clip(red - self.background.get(doc.step, 0.0), 0.0, None)
            rows = np.arange(signal.shape[0])
            peak = np.argmax(signal, axis=1)
            offsets = np.arange(-2, 3)
            cols = np.clip(peak[:, None] + offsets, 0, signal.shape[1] - 1)
            w = signal[rows[:, None], cols]
            total = w.sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                centre = (w * cols).sum(axis=1) / total
            centre[signal[rows, peak] < 20] = np.nan
            self.peaks[(doc.step, doc.laser)] = centre

    def digest(self) -> str:
        h = hashlib.sha256()
        for key in sorted(self.peaks):
            h.update(repr(key).encode())
            h.update(self.peaks[key].tobytes())
        return h.hexdigest()


def _scan(renderer: Renderer, directory: Path | None, *, plan: ScanPlan = PLAN, faults: Faults | None = None,
          consumers: tuple = (), camera=None, recorder=None, **options) -> tuple[SimulatedScanner, ScanRunner]:
    scanner = simulated_scanner(renderer=renderer, faults=faults)
    if recorder is None and directory is not None:
        recorder = SessionRecorder(directory)
    runner = ScanRunner(plan, board=scanner.board, camera=camera or scanner.camera, clock=scanner.clock,
                        recorder=recorder, consumers=consumers, rig=scanner.rig_dict(), uid="scan-1", **options)
    return scanner, runner


def test_small_scan_records_the_expected_events_and_frames(renderer: Renderer, tmp_path: Path) -> None:
    scanner, runner = _scan(renderer, tmp_path / "s")
    result = runner.run()
    assert result.stop.exit_status == "success" and result.stop.events == 12 and result.processing_errors == ()
    reader = SessionReader(tmp_path / "s")
    reader.verify()
    assert reader.complete and len(reader.events) == 12
    assert len(list((tmp_path / "s" / "frames").iterdir())) == 12
    assert [(e.step, e.laser) for e in reader.events] == [(s, c) for s in range(4) for c in (0, 1, 2)]
    assert [e.seq for e in reader.events] == list(range(1, 13))
    for e in reader.events:
        assert e.commanded_deg == e.angle_deg == 90.0 * e.step
        # the camera saw the table at rest, at the recorded angle, with exactly the recorded laser
        assert e.camera["moving"] is False and e.camera["changed"] is False
        assert e.camera["angle_deg"] == e.angle_deg
        assert e.camera["lasers_on"] == ([e.laser] if e.laser else [])
    start = reader.start
    assert start.plan == PLAN.to_dict() and start.rig == scanner.rig_dict()
    assert start.board["version"] == "0.2" and start.board["name"] == "sim://horus"
    assert (start.camera["width"], start.camera["height"]) == (240, 320)
    state = scanner.firmware.table_state()
    assert state.lasers_on == frozenset() and not state.motor_enabled
    # per capture: 1 frame after each laser change + the frame itself; the first background needs none
    assert scanner.camera.frames_read == 12 + 8


def test_replay_is_bit_identical_to_live_processing(renderer: Renderer, tmp_path: Path) -> None:
    live = PeakColumns()
    _, runner = _scan(renderer, tmp_path / "s", consumers=(live,))
    runner.run()
    again = PeakColumns()
    stop = replay(tmp_path / "s", [again])
    assert stop == live.stop and again.start == live.start
    assert sorted(again.peaks) == sorted(live.peaks) == [(s, laser) for s in range(4) for laser in (1, 2)]
    assert all(np.array_equal(live.peaks[k], again.peaks[k], equal_nan=True) for k in live.peaks)
    assert again.digest() == live.digest()
    assert sum(np.isfinite(p).sum() for p in live.peaks.values()) > 100  # the lasers were found


def test_runner_against_a_recording_reproduces_it(renderer: Renderer, tmp_path: Path) -> None:
    _, runner = _scan(renderer, tmp_path / "a")
    runner.run()
    scanner = simulated_scanner(renderer=renderer)
    with ReplayCamera(tmp_path / "a", scanner.firmware) as camera:
        ScanRunner(PLAN, board=scanner.board, camera=camera, clock=scanner.clock,
                   recorder=SessionRecorder(tmp_path / "b")).run()
    a, b = SessionReader(tmp_path / "a"), SessionReader(tmp_path / "b")
    assert [e.key() for e in a.events] == [e.key() for e in b.events]
    assert [e.camera["replayed_seq"] for e in b.events] == list(range(1, 13))


def test_replay_camera_refuses_what_the_recording_does_not_hold(renderer: Renderer, tmp_path: Path) -> None:
    _, runner = _scan(renderer, tmp_path / "a")
    runner.run()
    scanner = simulated_scanner(renderer=renderer)
    camera = ReplayCamera(tmp_path / "a", scanner.firmware, preload=True)
    camera.open()
    assert camera.configure(CameraSettings(exposure=0.01)).exposure == 0.01
    with pytest.raises(CameraStateError, match="height is the recording's 320 px"):
        camera.configure(CameraSettings(height=480))
    scanner.board.move_to(45.0)
    with pytest.raises(NoFrameError, match="no frame at 45.0000 deg with laser 0"):
        camera.read()
    scanner.board.move_to(90.0)
    scanner.board.laser_on(2)
    assert camera.read().metadata["replayed_seq"] == 6
    scanner.board.move_by(90.0)
    scanner.board.port.write(b"G1X300\n")  # queue a move without waiting: the table is moving
    with pytest.raises(NoFrameError, match="table is moving"):
        camera.read()


def test_failing_processing_consumer_is_reported_and_not_fatal(renderer: Renderer, tmp_path: Path) -> None:
    calls: list[int] = []

    def fragile(doc: Document) -> None:
        calls.append(1)
        if isinstance(doc, Event) and doc.seq == 3:
            raise RuntimeError("no line found")

    healthy = PeakColumns()
    _, runner = _scan(renderer, tmp_path / "s", consumers=(fragile, healthy))
    result = runner.run()
    assert result.stop.exit_status == "success"
    assert len(result.processing_errors) == 1
    assert "fragile: RuntimeError: no line found (at event seq 3)" in result.processing_errors[0]
    assert len(calls) == 4  # start and events 1..3; nothing after its failure
    assert healthy.stop == result.stop and len(healthy.peaks) == 8
    assert SessionReader(tmp_path / "s").complete


@pytest.mark.parametrize("failing_seq", [5, 12])  # mid-scan, and the very last capture
def test_failing_recorder_stops_the_scan_with_lasers_off(renderer: Renderer, tmp_path: Path, failing_seq: int) -> None:
    recorder = SessionRecorder(tmp_path / "s")

    def disk_full(doc: Document) -> None:
        if isinstance(doc, Event) and doc.seq == failing_seq:
            raise OSError(28, "No space left on device")
        recorder(doc)

    watcher = PeakColumns()
    scanner, runner = _scan(renderer, None, recorder=disk_full, consumers=(watcher,), record_queue=1)
    with pytest.raises(ScanError, match="No space left on device") as info:
        runner.run()
    stop = info.value.result.stop
    assert stop.exit_status == "fail" and "recording failed" in stop.reason
    assert watcher.stop == stop  # the processing consumers are told
    if failing_seq < 12:
        assert len(watcher.peaks) < 8  # capture stopped early
    reader = SessionReader(tmp_path / "s")
    assert len(reader.events) == failing_seq - 1 and reader.stop is None  # what was recorded is intact
    assert scanner.firmware.table_state().lasers_on == frozenset()
    assert not scanner.firmware.table_state().motor_enabled


class InterruptingCamera:
    """The simulated camera, with Ctrl-C arriving during the ``after``-th read."""

    def __init__(self, camera, after: int) -> None:
        self.camera, self.after, self.reads = camera, after, 0

    def __getattr__(self, name: str):
        return getattr(self.camera, name)

    def read(self) -> Frame:
        self.reads += 1
        if self.reads == self.after:
            raise KeyboardInterrupt
        return self.camera.read()


def test_ctrl_c_aborts_with_lasers_and_motor_off(renderer: Renderer, tmp_path: Path) -> None:
    scanner = simulated_scanner(renderer=renderer)
    camera = InterruptingCamera(scanner.camera, after=7)
    runner = ScanRunner(PLAN, board=scanner.board, camera=camera, clock=scanner.clock,
                        recorder=SessionRecorder(tmp_path / "s"))
    with pytest.raises(KeyboardInterrupt):
        runner.run()
    reader = SessionReader(tmp_path / "s")
    assert reader.stop is not None and reader.stop.exit_status == "abort"
    assert "Ctrl-C" in reader.stop.reason and reader.stop.shutdown == []
    assert len(reader.events) == reader.stop.events == 4  # reads: bg, discard, l1, discard, l2, bg(step 1), ...
    state = scanner.firmware.table_state()
    assert state.lasers_on == frozenset() and not state.motor_enabled


class StoppingCamera(InterruptingCamera):
    """Sets the runner's stop event (as another thread would) on its ``after``-th read."""

    def __init__(self, camera, *, after: int, stop: threading.Event) -> None:
        super().__init__(camera, after=after)
        self.stop_event = stop

    def read(self) -> Frame:
        self.reads += 1
        if self.reads == self.after:
            self.stop_event.set()
        return self.camera.read()


def test_stop_request_ends_the_scan_after_the_capture_with_lasers_and_motor_off(renderer: Renderer,
                                                                                tmp_path: Path) -> None:
    scanner = simulated_scanner(renderer=renderer)
    stop = threading.Event()
    camera = StoppingCamera(scanner.camera, after=7, stop=stop)
    runner = ScanRunner(PLAN, board=scanner.board, camera=camera, clock=scanner.clock,
                        recorder=SessionRecorder(tmp_path / "s"), stop=stop)
    result = runner.run()  # returned, not raised: the user asked for it
    assert result.stop.exit_status == "abort" and result.stop.reason == STOP_REASON
    reader = SessionReader(tmp_path / "s")
    assert reader.stop == result.stop and not reader.complete
    # reads: bg, discard, l1, discard, l2 (step 0), bg, discard (step 1): the 7th read is a discard
    # before laser 1 of step 1, whose capture is the last one taken
    assert len(reader.events) == result.stop.events == 5
    state = scanner.firmware.table_state()
    assert state.lasers_on == frozenset() and not state.motor_enabled


@pytest.mark.parametrize(("faults", "error"), [
    (Faults(drop=14), "BoardTimeoutError"),  # silence: the reply to a move never comes
    (Faults(reset=15), "BoardResetError"),  # the board reboots mid-scan
    (Faults(disconnect=16), "BoardDisconnectedError"),  # cable pulled while laser 1 is on
    (Faults(stuck=2), "MotorStuckError"),  # the table never reaches the second step
])
def test_board_faults_end_with_a_fail_stop_and_lasers_off(renderer: Renderer, tmp_path: Path, faults: Faults,
                                                          error: str) -> None:
    scanner, runner = _scan(renderer, tmp_path / "s", faults=faults)
    with pytest.raises(ScanError, match=error) as info:
        runner.run()
    reader = SessionReader(tmp_path / "s")
    assert reader.stop == info.value.result.stop
    assert reader.stop.exit_status == "fail" and reader.stop.reason.startswith(error)
    assert 0 < len(reader.events) < 12
    assert reader.stop.events == len(reader.events)
    firmware = scanner.firmware
    if faults.disconnect is None:
        assert firmware.table_state().lasers_on == frozenset()
        assert not firmware.table_state().motor_enabled
    else:
        # the link is gone: the lasers cannot be switched off, and the stop document says so;
        # the firmware's own timer switches them off
        assert firmware.table_state().lasers_on == frozenset({1})
        assert any("link is gone" in p for p in reader.stop.shutdown)
        later = scanner.clock.now() + LASER_AUTO_OFF
        assert firmware.table_state(later).lasers_on == frozenset()


def test_progress_bar_on_stderr_only_when_asked_or_a_terminal(renderer: Renderer, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    _, runner = _scan(renderer, tmp_path / "quiet")
    runner.run()  # stderr is not a terminal under pytest
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out == ""
    _, runner = _scan(renderer, tmp_path / "shown", progress=True)
    runner.run()
    captured = capsys.readouterr()
    assert "scan" in captured.err and "4/4" in captured.err and captured.out == ""


def test_frames_encoded_out_of_order_are_recorded_in_order_each_durable_first(
        renderer: Renderer, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Captures are encoded on several threads; the first one's encoding is slowed so that later
    ones finish before it: the recorder must still get every event in capture order, each with
    its frame already written in full and the journal holding exactly the events before it."""
    finished: list[str] = []
    threads: set[str] = set()
    calls = iter(range(1000))

    def slow_first(image: np.ndarray, *, compression: int) -> tuple[bytes, str]:
        if next(calls) == 0:
            time.sleep(0.5)
        threads.add(threading.current_thread().name)
        png, digest = encode_frame(image, compression=compression)
        finished.append(digest)
        return png, digest

    monkeypatch.setattr(runner_module, "encode_frame", slow_first)
    recorder = SessionRecorder(tmp_path / "s")
    recorded: list[int] = []

    def checking(doc: Document) -> None:
        if isinstance(doc, Event):
            journal = [line for line in (tmp_path / "s" / "session.jsonl").read_text().splitlines() if '"event"' in line]
            assert len(journal) == len(recorded) == doc.seq - 1  # every earlier capture, none later
            recorded.append(doc.seq)
        recorder(doc)
        if isinstance(doc, Event):
            assert hashlib.sha256((tmp_path / "s" / doc.frame).read_bytes()).hexdigest() == doc.sha256

    _, runner = _scan(renderer, None, recorder=checking, encode_threads=4)
    assert runner.run().stop.exit_status == "success"
    reader = SessionReader(tmp_path / "s")
    reader.verify()
    assert recorded == [e.seq for e in reader.events] == list(range(1, 13))
    assert finished != [e.sha256 for e in reader.events]  # the encodings did finish out of order
    assert len(threads) > 1 and all(name.startswith("scan-encode") for name in threads)


def test_background_consumer_keeps_order_and_bounds_its_queue() -> None:
    seen: list[int] = []
    consumer = BackgroundConsumer(lambda doc: seen.append(doc.events), maxsize=2)
    for n in range(50):
        consumer(Stop(time=0.0, exit_status="success", reason="", events=n))
    assert consumer.close() is None
    assert seen == list(range(50))
    with pytest.raises(ValueError, match="maxsize"):
        BackgroundConsumer(print, maxsize=0)
