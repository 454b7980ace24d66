"""Tampered and damaged sessions (issue 13): each is refused by the reader with one line naming
the file, the field and the limit, through ``lasersurf info --verify`` (exit 2) and the reader."""

from __future__ import annotations

import os
import struct
import threading
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lasersurf.acquisition.documents import SessionFormatError, Start, Stop, to_line
from lasersurf.acquisition.limits import MAX_JOURNAL_BYTES, MAX_LINE_BYTES, max_png_bytes
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.acquisition.session import JOURNAL, SessionReader, SessionRecorder, encode_frame, frame_name
from lasersurf.cli import main
from lasersurf.acquisition.documents import Event

PLAN = ScanPlan(steps_per_revolution=4, lasers=(1,), settle_s=0.0, discard_frames=0)
WIDTH, HEIGHT = 8, 6


def _event(seq: int, step: int, laser: int, image: np.ndarray) -> Event:
    png, digest = encode_frame(image)
    angle = PLAN.angle(step)
    return Event(seq=seq, step=step, laser=laser, commanded_deg=angle, angle_deg=angle, frame=frame_name(step, laser),
                 sha256=digest, timestamp=0.1 * seq, camera={"lasers_on": [laser] if laser else []},
                 image=image, png=png)


def _documents(*, camera: dict | None = None) -> list:
    rng = np.random.default_rng(0)
    docs: list = [Start(uid="u1", time=1.0, plan=PLAN.to_dict(), board={"type": "test"},
                        camera={"type": "test", "width": WIDTH, "height": HEIGHT} if camera is None else camera)]
    for step in range(PLAN.step_count):
        for laser in PLAN.captures:
            docs.append(_event(len(docs), step, laser, rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)))
    docs.append(Stop(time=2.0, exit_status="success", reason="", events=len(docs) - 1))
    return docs


def _record(directory: Path, docs: list) -> Path:
    recorder = SessionRecorder(directory)
    for doc in docs:
        recorder(doc)
    return directory


def _edit(directory: Path, number: int, old: bytes, new: bytes) -> None:
    """Replace ``old`` by ``new`` in line ``number`` (1-based) of the journal."""
    journal = directory / JOURNAL
    lines = journal.read_bytes().split(b"\n")
    assert old in lines[number - 1]
    lines[number - 1] = lines[number - 1].replace(old, new, 1)
    journal.write_bytes(b"\n".join(lines))


def _refused(directory: Path, capsys: pytest.CaptureFixture[str], *, verify: bool = True) -> str:
    """The one error line of ``lasersurf info [--verify]`` (exit 2)."""
    code = main(["info", *(["--verify"] if verify else []), str(directory)])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2 and len(lines) == 1, captured.err
    assert str(directory) in lines[0]
    return lines[0]


# Each case: the tampering, then what the message must say (the file is always named).
TAMPERED = {
    # a 5000-digit integer in any field: ValueError from json.loads (int max str digits)
    "5000-digit integer": (lambda d: _edit(d, 2, b'"seq":1', b'"seq":' + b"9" * 5000),
                           "session.jsonl:2: field 'seq': a number of 5000 characters; the limit is 40"),
    "5000-digit float": (lambda d: _edit(d, 3, b'"timestamp":0.2', b'"timestamp":0.' + b"1" * 5000),
                         "session.jsonl:3: field 'timestamp': a number of 5002 characters; the limit is 40"),
    # 100 000 nested [: RecursionError
    "100000 nested arrays": (lambda d: _edit(d, 2, b'"camera":{', b'"camera":' + b"[" * 100_000 + b"{"),
                             "session.jsonl:2: arrays and objects nested 100004 deep; the limit is 32"),
    # "step_deg": 5e-324: OverflowError in plan.step_count; 1e-300 was accepted
    "step_deg 5e-324": (lambda d: _edit(d, 1, b'"steps_per_revolution":4', b'"step_deg":5e-324'),
                        "session.jsonl:1: start plan: step_deg: expected a number in [0.1125, 360], got 5e-324"),
    "step_deg 1e-300": (lambda d: _edit(d, 1, b'"steps_per_revolution":4', b'"step_deg":1e-300'),
                        "start plan: step_deg: expected a number in [0.1125, 360], got 1e-300"),
    # NaN and infinities in event fields (the format says none)
    "NaN angle": (lambda d: _edit(d, 2, b'"angle_deg":0.0', b'"angle_deg":NaN'),
                  "session.jsonl:2: field 'angle_deg': NaN is not allowed (the format has no NaN or infinities)"),
    "Infinity timestamp": (lambda d: _edit(d, 2, b'"timestamp":0.1', b'"timestamp":-Infinity'),
                           "field 'timestamp': -Infinity is not allowed"),
    "overflowing float": (lambda d: _edit(d, 2, b'"timestamp":0.1', b'"timestamp":1e999'),
                          "field 'timestamp': 1e999 is out of range (the format has finite numbers only)"),
    # format_version 0 or -1
    "format_version 0": (lambda d: _edit(d, 1, b'"format_version":1', b'"format_version":0'),
                         "session.jsonl:1: start field 'format_version': expected 1..1, got 0"),
    "format_version -1": (lambda d: _edit(d, 1, b'"format_version":1', b'"format_version":-1'),
                          "start field 'format_version': expected 1..1, got -1"),
    "key twice": (lambda d: _edit(d, 2, b'"seq":1,', b'"seq":1,"seq":2,'), "key 'seq' appears twice in one object"),
    "line over the limit": (lambda d: _edit(d, 2, b'"camera":{', b'"camera":{"pad":"' + b"x" * MAX_LINE_BYTES + b'",'),
                            f"bytes; the limit is {MAX_LINE_BYTES} bytes"),
    "another event's angle": (lambda d: _edit(d, 4, b'"angle_deg":90.0', b'"angle_deg":180.0'),
                              "session.jsonl:4: event field 'angle_deg': expected within half a motor step "
                              "(0.05625 deg) of commanded_deg 90.0, got 180.0"),
    "another step's frame": (lambda d: _edit(d, 4, b'step00001_laser0', b'step00002_laser0'),
                             "event field 'frame': expected 'frames/step00001_laser0.png' for step 1 laser 0"),
    "camera size out of range": (lambda d: _edit(d, 1, b'"width":8', b'"width":16000'),
                                 "start camera field 'width': expected an integer 1..10000 (pixels), got 16000"),
}


@pytest.mark.parametrize("case", TAMPERED)
def test_tampered_journals_are_refused_naming_file_field_and_limit(tmp_path: Path, capsys, case: str) -> None:
    tamper, message = TAMPERED[case]
    session = _record(tmp_path / "s", _documents())
    tamper(session)
    assert message in _refused(session, capsys, verify=False)
    with pytest.raises(SessionFormatError):
        SessionReader(session)


def test_a_capture_recorded_twice_is_refused(tmp_path: Path, capsys) -> None:
    # issue 13: a duplicated (step, laser) capture passed and changed the grid
    docs = _documents()
    twice = replace(docs[2], seq=3)  # step 0 laser 1 again
    docs = [*docs[:3], twice, *(replace(d, seq=d.seq + 1) for d in docs[3:-1]), replace(docs[-1], events=9)]
    session = _record(tmp_path / "s", docs)
    assert "session.jsonl:4: event 3: step 0 laser 1 is captured twice" in _refused(session, capsys)


def _png_header(width: int, height: int, body: bytes) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = lambda kind, data: (struct.pack(">I", len(data)) + kind + data  # noqa: E731
                                + struct.pack(">I", zlib.crc32(kind + data)))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", body) + chunk(b"IEND", b"")


def _png_bomb(side: int) -> bytes:
    """A valid PNG of side x side black pixels (decoded: 3 side^2 bytes), ~0.1 % of that on disk.

    The zlib stream is one compressed block of 64 zero rows ended by a full flush (which resets
    the compressor, so the block's bytes are the same wherever it stands) repeated, then an empty
    final block and the Adler-32 of the zeros ((count mod 65521) << 16 | 1).
    """
    rows = bytes(3 * side + 1) * 64
    packer = zlib.compressobj(9)
    block = packer.compress(rows) + packer.flush(zlib.Z_FULL_FLUSH)
    assert side % 64 == 0
    adler = ((len(rows) * (side // 64)) % 65521) << 16 | 1
    stream = block[:2] + block[2:] * (side // 64) + b"\x03\x00" + struct.pack(">I", adler)
    return _png_header(side, side, stream)


def _replace_frame(session: Path, docs: list, index: int, data: bytes) -> None:
    """Put ``data`` in place of event ``index``'s frame, and its hash into the journal."""
    event = docs[index]
    (session / event.frame).write_bytes(data)
    digest = __import__("hashlib").sha256(data).hexdigest()
    _edit(session, index + 1, event.sha256.encode(), digest.encode())


def test_a_frame_of_another_size_than_the_recorded_camera_is_refused(tmp_path: Path, capsys) -> None:
    # issue 13: a frame whose pixel size differs from start.camera passed --verify
    docs = _documents()
    session = _record(tmp_path / "s", docs)
    other, _ = encode_frame(np.zeros((HEIGHT + 2, WIDTH, 3), np.uint8))
    _replace_frame(session, docs, 3, other)
    assert "frame 'frames/step00001_laser0.png': 8 x 8 pixels; the start document's camera records 8 x 6" in \
        _refused(session, capsys)


@pytest.mark.parametrize("camera", [None, {"type": "test"}], ids=["camera recorded", "no size recorded"])
def test_a_png_bomb_is_refused_from_its_header_before_decoding(tmp_path: Path, capsys, camera) -> None:
    # issue 13: a 16000 x 16000 PNG (0.75 MB on disk) took 1.8 GB RSS in --verify
    docs = _documents(camera=camera)
    session = _record(tmp_path / "s", docs)
    bomb = _png_bomb(16_000)
    assert len(bomb) < 800_000
    inflated = zlib.decompressobj().decompress(bomb[41:-12], 1 << 16)  # the IDAT's stream starts decoding...
    assert inflated == bytes(1 << 16)  # ...into zero rows (cv2 would allocate all 768 MB of them)
    _replace_frame(session, docs, 1, bomb)  # the first frame: no other frame to compare with
    expected = ("16000 x 16000 pixels; the start document's camera records 8 x 6" if camera is None else
                "16000 x 16000 pixels; the limits are 10000 pixels a side and 50000000 pixels in all")
    assert expected in _refused(session, capsys)


def test_frames_larger_than_their_pixels_allow_are_refused_unread(tmp_path: Path, capsys) -> None:
    docs = _documents()
    session = _record(tmp_path / "s", docs)
    frame = session / docs[2].frame
    with open(frame, "r+b") as fh:
        fh.truncate(max_png_bytes(WIDTH, HEIGHT) + 1)  # sparse: the size alone refuses it
    assert f"{max_png_bytes(WIDTH, HEIGHT) + 1} bytes; the limit is {max_png_bytes(WIDTH, HEIGHT)} bytes" in \
        _refused(session, capsys)


def test_frames_that_are_symlinks_are_refused(tmp_path: Path, capsys) -> None:
    docs = _documents()
    session = _record(tmp_path / "s", docs)
    frame = session / docs[4].frame
    frame.unlink()
    frame.symlink_to(session / docs[2].frame)  # inside the session, but not what the recorder wrote
    assert "frame 'frames/step00001_laser1.png' is not a regular file" in _refused(session, capsys)


def _read_in_thread(session: Path) -> BaseException | None:
    """Open the session on a thread; fail the test instead of hanging if the reader blocks."""
    outcome: list[BaseException | None] = []

    def run() -> None:
        try:
            SessionReader(session)
            outcome.append(None)
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            outcome.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout=20)
    assert not thread.is_alive(), "the reader blocked on the journal"
    return outcome[0]


@pytest.mark.parametrize("kind", ["symlink to /dev/zero", "FIFO", "over the size limit", "torn line over the limit"])
def test_a_journal_that_is_not_a_bounded_regular_file_is_refused(tmp_path: Path, capsys, kind: str) -> None:
    # issue 13: the journal itself was read whatever it was: a symlink to /dev/zero took unbounded
    # memory, a FIFO hung the reader
    session = _record(tmp_path / "s", _documents())
    journal = session / JOURNAL
    if kind == "symlink to /dev/zero":
        journal.unlink()
        journal.symlink_to("/dev/zero")
        expected = "session.jsonl: a symlink; expected the regular file the recorder wrote"
    elif kind == "FIFO":
        journal.unlink()
        os.mkfifo(journal)
        expected = "session.jsonl: a FIFO; expected the regular file the recorder wrote"
    elif kind == "over the size limit":
        with open(journal, "r+b") as fh:
            fh.truncate(MAX_JOURNAL_BYTES + 1)
        expected = f"session.jsonl: {MAX_JOURNAL_BYTES + 1} bytes; the limit is {MAX_JOURNAL_BYTES} bytes"
    else:
        with open(journal, "ab") as fh:
            fh.write(b"x" * (MAX_LINE_BYTES + 1))
        expected = (f"session.jsonl:11: a last line of {MAX_LINE_BYTES + 1} bytes without its end; "
                    f"the limit of a line is {MAX_LINE_BYTES} bytes")
    error = _read_in_thread(session)
    assert isinstance(error, SessionFormatError) and expected in str(error)
    assert expected in _refused(session, capsys, verify=False)
