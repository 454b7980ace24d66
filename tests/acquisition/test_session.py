"""Session recorder, reader and replay on synthetic frames (no rig needed)."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from lasersurf.acquisition.documents import (
    FORMAT_VERSION,
    Event,
    Resume,
    SessionFormatError,
    Start,
    Stop,
    to_dict,
    to_line,
)
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.acquisition.png_frames import decode_unfiltered
from lasersurf.acquisition.session import (
    JOURNAL,
    FrameHashError,
    MissingFrameError,
    RecorderError,
    SessionReader,
    SessionRecorder,
    UnsafePathError,
    encode_frame,
    frame_name,
    record_held_views,
    replay,
)

PLAN = ScanPlan(steps_per_revolution=4, lasers=(1,), settle_s=0.0, discard_frames=0)


def _start() -> Start:
    return Start(uid="u1", time=1.0, plan=PLAN.to_dict(), board={"type": "test"},
                 camera={"type": "test", "width": 8, "height": 6})


def _event(seq: int, step: int, laser: int, rng: np.random.Generator) -> Event:
    image = rng.integers(0, 256, size=(6, 8, 3), dtype=np.uint8)
    png, digest = encode_frame(image)
    angle = PLAN.angle(step)
    return Event(seq=seq, step=step, laser=laser, commanded_deg=angle, angle_deg=angle, frame=frame_name(step, laser),
                 sha256=digest, timestamp=0.1 * seq, camera={"lasers_on": [laser] if laser else []},
                 image=image, png=png)


def _documents(steps: int = 4, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    docs: list = [_start()]
    seq = 1
    for step in range(steps):
        for laser in PLAN.captures:
            docs.append(_event(seq, step, laser, rng))
            seq += 1
    docs.append(Stop(time=2.0, exit_status="success", reason="", events=seq - 1))
    return docs


def _record(directory: Path, docs: list) -> None:
    recorder = SessionRecorder(directory)
    for doc in docs:
        recorder(doc)


def test_recorded_session_reads_back_with_identical_frames(tmp_path: Path) -> None:
    docs = _documents()
    _record(tmp_path / "s", docs)
    reader = SessionReader(tmp_path / "s")
    assert reader.start == docs[0]
    assert reader.plan == PLAN
    assert reader.stop == docs[-1] and reader.complete
    assert [e.key() for e in reader.events] == [e.key() for e in docs[1:-1]]
    assert reader.completed_steps() == [0, 1, 2, 3] and reader.first_incomplete_step() == 4
    assert sorted(p.name for p in (tmp_path / "s" / "frames").iterdir()) == sorted(
        Path(e.frame).name for e in docs[1:-1])
    for live, recorded in zip(docs[1:-1], reader.events, strict=True):
        loaded = reader.load(recorded)
        assert np.array_equal(loaded.image, live.image) and loaded.image.dtype == np.uint8
        assert not loaded.image.flags.writeable
    lines = (tmp_path / "s" / JOURNAL).read_bytes().split(b"\n")
    assert lines[-1] == b"" and json.loads(lines[0])["name"] == "start"
    assert json.loads(lines[0])["doc"]["format_version"] == FORMAT_VERSION


def test_replay_feeds_the_same_documents_with_frames(tmp_path: Path) -> None:
    docs = _documents()
    _record(tmp_path / "s", docs)
    seen: list = []
    stop = replay(tmp_path / "s", [seen.append])
    assert stop == docs[-1]
    assert [to_dict(d) for d in seen] == [to_dict(d) for d in docs]
    for live, again in zip(docs, seen, strict=True):
        if isinstance(live, Event):
            assert np.array_equal(live.image, again.image) and live.png == again.png


def test_frames_recorded_with_filtered_rows_read_back_identical(tmp_path: Path) -> None:
    """Sessions recorded before the recorder wrote unfiltered rows: libpng's filters, OpenCV decodes."""
    docs = _documents()
    for i, doc in enumerate(docs[1:-1], 1):
        ok, buf = cv2.imencode(".png", doc.image, [cv2.IMWRITE_PNG_COMPRESSION, 1,
                                                   cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE])
        assert ok and decode_unfiltered(buf.tobytes()) is None  # not the fast decoder's kind
        docs[i] = replace(doc, png=buf.tobytes(), sha256=hashlib.sha256(buf.tobytes()).hexdigest())
    _record(tmp_path / "s", docs)
    seen: list = []
    replay(tmp_path / "s", [seen.append])
    for live, again in zip(docs[1:-1], seen[1:-1], strict=True):
        assert np.array_equal(again.image, live.image) and again.png == live.png


def test_torn_last_line_is_dropped_and_cut_before_appending(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    docs = _documents()
    _record(tmp_path / "s", docs[:-1])  # interrupted: no stop
    journal = tmp_path / "s" / JOURNAL
    whole = journal.read_bytes()
    last = to_line(docs[-2])
    journal.write_bytes(whole[: len(whole) - len(last) // 2])  # the last event line half written
    with caplog.at_level(logging.WARNING):
        reader = SessionReader(tmp_path / "s")
    assert reader.torn_bytes == len(last) - len(last) // 2
    assert "torn last line" in caplog.text
    assert len(reader.events) == len(docs) - 3 and reader.stop is None
    assert reader.first_incomplete_step() == 3  # step 3 lost its laser frame
    recorder = SessionRecorder(tmp_path / "s", append=True)
    recorder(Resume(time=3.0, from_step=3, next_seq=7, board={}, reason="test"))
    reread = SessionReader(tmp_path / "s")
    assert reread.torn_bytes == 0
    assert [e.step for e in reread.events] == [0, 0, 1, 1, 2, 2]


def test_resume_supersedes_the_events_of_restarted_steps(tmp_path: Path) -> None:
    docs = _documents()
    _record(tmp_path / "s", docs[:6])  # start + steps 0, 1 and the background of step 2
    recorder = SessionRecorder(tmp_path / "s", append=True)
    with pytest.raises(RecorderError, match="one start document"):
        recorder(docs[0])
    recorder(Resume(time=3.0, from_step=2, next_seq=5, board={"position": "kept"}, reason="killed"))
    for doc in docs[5:]:
        recorder(doc)
    reader = SessionReader(tmp_path / "s")
    assert [e.key() for e in reader.events] == [e.key() for e in docs[1:-1]]
    assert reader.complete and len(reader.resumes) == 1


def test_missing_frame_is_named(tmp_path: Path) -> None:
    docs = _documents()
    _record(tmp_path / "s", docs)
    (tmp_path / "s" / docs[3].frame).unlink()
    with pytest.raises(MissingFrameError,
                       match=r"event 3 \(step 1, laser 0\): frame 'frames/step00001_laser0.png' is missing"):
        SessionReader(tmp_path / "s")


def test_bad_hash_is_named(tmp_path: Path) -> None:
    docs = _documents()
    _record(tmp_path / "s", docs)
    path = tmp_path / "s" / docs[4].frame
    other, _ = encode_frame(np.zeros((6, 8, 3), np.uint8))
    path.write_bytes(other)
    reader = SessionReader(tmp_path / "s")  # presence is checked on opening, hashes on loading
    with pytest.raises(FrameHashError, match=r"frame 'frames/step00001_laser1.png' has sha256 [0-9a-f]{64}, the event "
                                             r"recorded [0-9a-f]{64}"):
        reader.verify()
    with pytest.raises(FrameHashError):
        list(reader.documents())


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_frames_loaded_ahead_come_in_order_and_a_bad_one_raises_in_its_place(tmp_path: Path, threads: int) -> None:
    docs = _documents(steps=4)
    _record(tmp_path / "s", docs)
    bad = 6  # the sixth event: step 2, laser 1
    other, _ = encode_frame(np.zeros((6, 8, 3), np.uint8))
    (tmp_path / "s" / docs[bad].frame).write_bytes(other)
    seen = []
    with pytest.raises(FrameHashError, match=f"event {bad} "):
        for doc in SessionReader(tmp_path / "s").documents(threads=threads):
            seen.append(doc)
    assert [d.seq for d in seen[1:]] == list(range(1, bad))
    for got, want in zip(seen[1:], docs[1:bad]):
        assert got.png == want.png and np.array_equal(got.image, want.image)


def test_a_replay_stopped_early_leaves_no_loading_thread(tmp_path: Path) -> None:
    docs = _documents(steps=4)
    _record(tmp_path / "s", docs)
    stream = SessionReader(tmp_path / "s").documents(threads=2)
    next(stream), next(stream)
    stream.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("frame-load")]


@pytest.mark.parametrize("name", ["../outside.png", "frames/../../outside.png", "/tmp/outside.png",
                                  "frames\\..\\..\\outside.png", "C:/outside.png", ""])
def test_names_leaving_the_directory_are_refused(tmp_path: Path, name: str) -> None:
    docs = _documents(steps=1)
    (tmp_path / "outside.png").write_bytes(docs[1].png)
    bad = replace(docs[1], frame=name)
    session = tmp_path / "s"
    session.mkdir()
    (session / JOURNAL).write_bytes(to_line(docs[0]) + to_line(bad))
    with pytest.raises(UnsafePathError, match="leaves the session directory"):
        SessionReader(session)
    recorder = SessionRecorder(tmp_path / "r")
    recorder(docs[0])
    with pytest.raises(UnsafePathError):
        recorder(bad)


@pytest.mark.parametrize("name", [rb"frames/step\ud800.png", rb"frames/a\nb.png"])  # the first found by the fuzz tests
def test_names_that_are_not_file_names_are_refused(tmp_path: Path, name: bytes) -> None:
    docs = _documents(steps=1)
    session = tmp_path / "s"
    session.mkdir()
    event = to_line(docs[1]).replace(json.dumps(docs[1].frame).encode(), b'"' + name + b'"')  # JSON escapes
    (session / JOURNAL).write_bytes(to_line(docs[0]) + event)
    with pytest.raises(UnsafePathError, match="is not a file name"):
        SessionReader(session)


def test_symlink_out_of_the_directory_is_refused(tmp_path: Path) -> None:
    docs = _documents(steps=1)
    _record(tmp_path / "s", docs)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "step00000_laser0.png").write_bytes(docs[1].png)
    frames = tmp_path / "s" / "frames"
    for p in frames.iterdir():
        (outside / p.name).write_bytes(p.read_bytes())
        p.unlink()
    frames.rmdir()
    frames.symlink_to(outside)
    with pytest.raises(UnsafePathError, match="outside the session directory"):
        SessionReader(tmp_path / "s")


@pytest.mark.parametrize(("edit", "message"), [
    (lambda lines: [lines[1]] + lines, "expected the start document first"),
    (lambda lines: lines[:1] + [b"{not json"] + lines[1:], r"s/session.jsonl:2: not a JSON document line"),
    (lambda lines: lines[:1] + lines[2:], "event seq: expected 1, got 2"),
    (lambda lines: lines + [lines[0]], "a second start document"),
    (lambda lines: lines + [lines[1]], "'event' after the stop document"),
    (lambda lines: [lines[0].replace(b'"format_version":1', b'"format_version":9')] + lines[1:],
     "format version 9 is newer"),
    (lambda lines: lines[:-1] + [lines[-1].replace(b'"events":8', b'"events":7')], "stop events: expected 8"),
    (lambda lines: lines[:1] + [lines[1].replace(b'"step":0', b'"step":9')] + lines[2:], "event step 9 laser 0"),
    (lambda lines: lines[:1] + [lines[1].replace(b'"seq":1', b'"seq":"1"')] + lines[2:], "event seq: expected an integer, got '1'"),
    (lambda lines: lines[:1] + [lines[1].replace(b'"seq":1', b'"sequence":1')] + lines[2:],
     "event unknown key 'sequence'"),
])
def test_malformed_journals_are_refused_with_file_and_line(tmp_path: Path, edit, message: str) -> None:
    _record(tmp_path / "s", _documents())
    journal = tmp_path / "s" / JOURNAL
    lines = journal.read_bytes().split(b"\n")[:-1]
    journal.write_bytes(b"".join(line + b"\n" for line in edit(lines)))
    with pytest.raises(SessionFormatError, match=message):
        SessionReader(tmp_path / "s")


def test_recorder_refuses_a_used_directory_and_misuse(tmp_path: Path) -> None:
    docs = _documents(steps=1)
    _record(tmp_path / "s", docs)
    with pytest.raises(RecorderError, match="new or empty directory"):
        SessionRecorder(tmp_path / "s")
    with pytest.raises(RecorderError, match="no session to append to"):
        SessionRecorder(tmp_path / "absent", append=True)
    recorder = SessionRecorder(tmp_path / "t")
    with pytest.raises(RecorderError, match="expected a start document first"):
        recorder(docs[1])
    recorder(docs[0])
    with pytest.raises(RecorderError, match="differs from the event's"):
        recorder(replace(docs[1], sha256="0" * 64))
    recorder(replace(docs[-1], events=0))
    with pytest.raises(RecorderError, match="closed"):
        recorder(docs[1])


def test_append_removes_stray_temporary_frames(tmp_path: Path) -> None:
    docs = _documents(steps=1)
    _record(tmp_path / "s", docs[:2])
    stray = tmp_path / "s" / "frames" / ".step00000_laser1.png.tmp"
    stray.write_bytes(b"half a frame")
    SessionRecorder(tmp_path / "s", append=True)
    assert not stray.exists()
    assert os.listdir(tmp_path / "s" / "frames") == ["step00000_laser0.png"]


def test_held_views_are_recorded_as_a_laser_off_session(tmp_path: Path) -> None:
    views = [np.full((6, 8, 3), 30 * i, np.uint8) for i in range(3)]
    times = iter([100.0, 107.5])
    record_held_views(views, tmp_path / "held", camera={"type": "photos"}, calibration={"procedure": "intrinsics"},
                      timestamps=[1.0, 2.0, 4.0], uid="u1", wall_time=lambda: next(times))
    reader = SessionReader(tmp_path / "held")
    assert reader.complete and reader.start.uid == "u1" and reader.start.time == 100.0 and reader.stop.time == 107.5
    assert reader.start.camera == {"width": 8, "height": 6, "type": "photos"}
    assert reader.plan.captures == (0,) and reader.plan.step_count == 3
    events = reader.events
    assert [(e.step, e.laser, e.timestamp, e.angle_deg) for e in events] == [(0, 0, 1.0, 0.0), (1, 0, 2.0, 0.0),
                                                                             (2, 0, 4.0, 0.0)]
    for event, view in zip(events, views):
        np.testing.assert_array_equal(reader.load(event).image, view)
    with pytest.raises(RecorderError, match="at least one held view"):
        record_held_views([], tmp_path / "none", camera={}, calibration={})
