"""Session directories: a crash-safe recorder, a verifying reader, replay, and a replay camera.

A session is a directory::

    session.jsonl       one document per line (see :mod:`lasersurf.acquisition.documents`)
    frames/             one lossless PNG per capture, named by step and laser

Durability (the recorder): ``session.jsonl`` comes into being with its start line (written to a
temporary file, fsynced, linked to its name), so a journal never exists without one. A frame is
encoded, written to a temporary name in ``frames/``, fsynced, renamed to its final name and the
directory fsynced *before* its event line is appended to ``session.jsonl`` (one ``write``), which
is then fsynced. A process killed at any point therefore leaves either no journal (nothing was
recorded: a new recorder takes the directory over) or complete lines whose frames exist, plus at
most one torn last line and stray temporary files, both of which the reader ignores (and a
recorder continuing the session cleans).

The reader refuses what cannot be trusted, naming it: a journal or frame that is not a regular
file (a symlink, FIFO or device) or larger than its limit, a malformed line other than a torn
last one, a line beyond the limits of :mod:`lasersurf.acquisition.limits` (length, nesting,
numbers, NaN), a format version it does not know, an event whose frame is missing or whose
SHA-256 differs, a (step, laser) captured twice, an event whose frame name is not the one its
step and laser give or whose table angle is not where it was sent, a frame name that leaves the session directory, a frame whose PNG
header gives another pixel size than the recorded camera (checked before it is decoded).
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import stat
import struct
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path, PurePosixPath
from types import MappingProxyType
from typing import Any

import cv2
import numpy as np

from lasersurf.acquisition.board import STEPS_PER_REV
from lasersurf.acquisition.calibration_plan import held_views_plan
from lasersurf.acquisition.camera import CameraSettings, CameraStateError, Frame, NoFrameError, TableSource
from lasersurf.acquisition.clock import Clock
from lasersurf.acquisition.documents import (
    FORMAT_VERSION,
    SOFTWARE,
    Consumer,
    Document,
    DocumentRouter,
    Event,
    Resume,
    SessionError,
    SessionFormatError,
    Start,
    Stop,
    from_line,
    software_version,
    to_line,
)
from lasersurf.acquisition.limits import (
    MAX_FRAME_PIXELS,
    MAX_FRAME_SIDE,
    MAX_JOURNAL_BYTES,
    MAX_LINE_BYTES,
    max_png_bytes,
)
from lasersurf.acquisition.plan import PlanError, ScanPlan
from lasersurf.acquisition.png_frames import decode_unfiltered

log = logging.getLogger(__name__)

JOURNAL = "session.jsonl"
FRAMES = "frames"
TMP_SUFFIX = ".tmp"
PNG_COMPRESSION = 1  # zlib level: fast; PNG stays lossless at any level
# zlib's run-length strategy: on the demo's noisy 960 x 1280 frames 17 % smaller than the default
# strategy and ~15 % less CPU to encode and to decode; on noiseless frames smaller still (0.06 against
# 0.09 MB), where Huffman-only (as small on noise) is 5x larger (benchmarks/frames_bench.py)
PNG_STRATEGY = cv2.IMWRITE_PNG_STRATEGY_RLE
# every row unfiltered: on noisy frames 1-3 % larger than with libpng's per-row choice, encoded in
# ~half its CPU time, and decoded by png_frames.decode_unfiltered in ~a third of OpenCV's
PNG_FILTER = cv2.IMWRITE_PNG_FILTER_NONE
LOAD_THREADS = 2  # frames read, hash-checked and decoded ahead of the consumer (both release the GIL)
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
NOTHING_RECORDED = ("{directory}: no scan was recorded here (it stopped before its start document); start the scan "
                    "again: a new scan takes this folder over")


class MissingFrameError(SessionError):
    """An event's frame file does not exist."""


class FrameHashError(SessionError):
    """An event's frame file does not have the SHA-256 the event recorded."""


class UnsafePathError(SessionError, ValueError):
    """A frame name that would leave the session directory (absolute, ``..``, symlink out)."""


class RecorderError(SessionError):
    """The recorder cannot write (directory exists, disk full, misuse); the scan must stop."""


def frame_name(step: int, laser: int) -> str:
    """The frame file of a capture, relative to the session directory."""
    return f"{FRAMES}/step{step:05d}_laser{laser}.png"


def encode_frame(image: np.ndarray, *, compression: int = PNG_COMPRESSION) -> tuple[bytes, str]:
    """Lossless PNG bytes of a frame and their hex SHA-256.

    Parameters
    ----------
    image : (H, W, 3) uint8
        BGR frame.
    compression : int
        zlib level 0..9 (speed against size; the pixels are the same), with :data:`PNG_STRATEGY` and
        :data:`PNG_FILTER`.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise RecorderError(f"frame: expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, int(compression),
                                           cv2.IMWRITE_PNG_STRATEGY, PNG_STRATEGY, cv2.IMWRITE_PNG_FILTER, PNG_FILTER])
    if not ok:
        raise RecorderError(f"frame: cv2.imencode could not encode a {image.shape} image as PNG")
    data = buf.tobytes()
    return data, hashlib.sha256(data).hexdigest()


def safe_path(directory: Path, name: str, *, where: str) -> Path:
    """``directory / name`` if ``name`` is a plain relative path that stays inside ``directory``.

    Raises
    ------
    UnsafePathError
        Absolute names, ``..`` components, backslashes, or a symlink that leads outside.
    """
    if not name.isprintable():  # control characters, unpaired surrogates (JSON allows "\\ud800")
        raise UnsafePathError(f"{where}: frame name {name!r} is not a file name (control characters or "
                              "unpaired surrogates; expected a relative path like 'frames/step00000_laser0.png')")
    pure = PurePosixPath(name)
    if (not name or "\\" in name or "\x00" in name or pure.is_absolute() or ".." in pure.parts
            or (len(name) > 1 and name[1] == ":")):
        raise UnsafePathError(f"{where}: frame name {name!r} leaves the session directory {directory} "
                              "(expected a relative path like 'frames/step00000_laser0.png')")
    path = directory / pure
    root = directory.resolve()
    if not path.resolve().is_relative_to(root):
        raise UnsafePathError(f"{where}: frame name {name!r} resolves to {path.resolve()}, outside the "
                              f"session directory {root}")
    return path


def unstarted(directory: Path) -> bool:
    """True for a directory that records no scan: empty, or left by a recorder stopped before its start
    line was written (an empty ``frames/``, temporary files, a journal without one complete line)."""
    if not directory.is_dir() or directory.is_symlink():
        return False
    for entry in directory.iterdir():
        if entry.name == FRAMES and entry.is_dir() and not entry.is_symlink():
            if any(not p.name.endswith(TMP_SUFFIX) for p in entry.iterdir()):
                return False
        elif entry.name.startswith(f".{JOURNAL}") and entry.name.endswith(TMP_SUFFIX):
            continue
        elif entry.name == JOURNAL and entry.is_file() and not entry.is_symlink():
            with open(entry, "rb") as fh:
                if b"\n" in fh.read(1 << 20):  # at least one complete line: a session
                    return False
        else:
            return False
    return True


_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def read_regular(path: Path, *, limit: int, what: str) -> bytes:
    """The bytes of ``path`` if it is a regular file (not a symlink, FIFO, device) of at most ``limit`` bytes.

    Raises
    ------
    FileNotFoundError
        There is no such file.
    SessionFormatError
        A symlink, a file of another kind, or one larger than ``limit``; ``what`` names it.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise SessionFormatError(f"{what}: a symlink; expected the regular file the recorder wrote") from None
        if exc.errno == errno.ENOENT:
            raise
        raise SessionFormatError(f"{what}: cannot be read: {exc.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = next((name for test, name in _KINDS if test(info.st_mode)), "not a regular file")
            raise SessionFormatError(f"{what}: {kind}; expected the regular file the recorder wrote")
        if info.st_size > limit:
            raise SessionFormatError(f"{what}: {info.st_size} bytes; the limit is {limit} bytes")
        chunks, total = [], 0
        while total <= limit:
            chunk = os.read(fd, min(limit + 1 - total, 1 << 24))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > limit:  # grew while read
            raise SessionFormatError(f"{what}: more than {limit} bytes; the limit is {limit} bytes")
        return b"".join(chunks)
    finally:
        os.close(fd)


def png_size(data: bytes, *, what: str) -> tuple[int, int]:
    """(width, height) of an 8-bit RGB PNG from its header, before anything is decoded."""
    if len(data) < 26 or data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise SessionFormatError(f"{what}: not a PNG file (no PNG signature and IHDR header)")
    width, height = struct.unpack(">II", data[16:24])
    if (data[24], data[25]) != (8, 2):
        raise SessionFormatError(f"{what}: PNG of bit depth {data[24]}, colour type {data[25]}; expected an 8-bit "
                                 "RGB frame (bit depth 8, colour type 2)")
    return width, height


def session_uid(directory: Path) -> str | None:
    """The uid of the scan recorded in ``directory`` (its start line only); None if nothing was recorded.

    Raises
    ------
    SessionError
        Not a session, or its start line cannot be read.
    """
    journal = Path(directory) / JOURNAL
    if unstarted(Path(directory)):
        return None
    try:
        fd = os.open(journal, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as exc:
        raise SessionError(f"{directory}: not a session (no readable {JOURNAL}: {exc.strerror})") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise SessionFormatError(f"{journal}: not a regular file")
        head = os.read(fd, MAX_LINE_BYTES + 1)
    finally:
        os.close(fd)
    if b"\n" not in head:
        raise SessionFormatError(f"{journal}:1: no complete start line")
    doc = from_line(head[: head.index(b"\n")], where=f"{journal}:1")
    if not isinstance(doc, Start):
        raise SessionFormatError(f"{journal}:1: expected the start document first, got {doc.name!r}")
    return doc.uid


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


class SessionRecorder(DocumentRouter):
    """A consumer that writes the documents it receives to a session directory, durably.

    Parameters
    ----------
    directory : str or Path
        The session directory. A new recorder creates it (it must be absent or empty).
    append : bool
        Continue an existing session (for a resume): its torn last line, if any, is cut off and
        stray temporary frame files are removed; a ``Start`` is then refused.
    compression : int
        PNG zlib level for frames that arrive without their PNG bytes.
    """

    def __init__(self, directory: str | Path, *, append: bool = False, compression: int = PNG_COMPRESSION) -> None:
        self.directory = Path(directory)
        self.frames = self.directory / FRAMES
        self.journal = self.directory / JOURNAL
        self.compression = compression
        self._closed = False
        self._fd: int | None = None
        if append:
            if not self.journal.is_file():
                raise RecorderError(f"{self.journal}: no session to append to")
            self._cut_torn_tail()
            self.frames.mkdir(exist_ok=True)
            for stray in self.frames.glob(f".*{TMP_SUFFIX}"):
                stray.unlink()
            self._fd = os.open(self.journal, os.O_WRONLY | os.O_APPEND)
            self._started = True
        else:
            if self.directory.exists() and not unstarted(self.directory):
                raise RecorderError(f"{self.directory}: expected a new or empty directory for the session "
                                    "(resume an interrupted one instead)")
            leftovers = [self.journal, *self.directory.glob(f".{JOURNAL}*{TMP_SUFFIX}"),
                         *self.frames.glob(f".*{TMP_SUFFIX}")]
            for leftover in leftovers:
                leftover.unlink(missing_ok=True)  # a journal without a complete start line records nothing
            self.frames.mkdir(parents=True, exist_ok=True)
            self._started = False
        self.events_written = 0

    def _create_journal(self, line: bytes) -> None:
        """``session.jsonl`` with its start line, or nothing: a journal never lacks its start."""
        tmp = self.directory / f".{JOURNAL}{TMP_SUFFIX}"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            _write_all(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            os.link(tmp, self.journal)  # unlike a rename, never replaces a journal another recorder made
        except FileExistsError:
            raise RecorderError(f"{self.journal}: another recorder created the session meanwhile") from None
        finally:
            tmp.unlink()
        _fsync_dir(self.directory)
        self._fd = os.open(self.journal, os.O_WRONLY | os.O_APPEND)

    def _cut_torn_tail(self) -> None:
        data = self.journal.read_bytes()
        keep = data.rfind(b"\n") + 1
        if keep < len(data):
            log.warning("%s: cutting a torn last line of %d bytes", self.journal, len(data) - keep)
            with open(self.journal, "r+b") as f:
                f.truncate(keep)
                f.flush()
                os.fsync(f.fileno())

    def __call__(self, doc: Document) -> None:
        """Write one document (an event's frame first); returns once it is on disk."""
        if self._closed:
            raise RecorderError(f"{self.journal}: recorder is closed (after a stop document)")
        if not self._started and doc.name != Start.name:
            raise RecorderError(f"{self.journal}: expected a start document first, got {doc.name!r}")
        super().__call__(doc)

    def start(self, doc: Start) -> None:
        if self._started:
            raise RecorderError(f"{self.journal}: a session has one start document, got a second")
        self._started = True
        self._write_line(doc)

    def event(self, doc: Event) -> None:
        self._write_frame(doc)
        self._write_line(doc)
        self.events_written += 1

    def resume(self, doc: Resume) -> None:
        self._write_line(doc)

    def stop(self, doc: Stop) -> None:
        self._write_line(doc)
        self.close()

    def _write_line(self, doc: Document) -> None:
        if self._fd is None:
            self._create_journal(to_line(doc))
        else:
            _write_all(self._fd, to_line(doc))
            os.fsync(self._fd)

    def _write_frame(self, event: Event) -> None:
        final = safe_path(self.directory, event.frame, where=f"{self.journal} event {event.seq}")
        if event.png is not None:
            data = event.png
            digest = hashlib.sha256(data).hexdigest()
        elif event.image is not None:
            data, digest = encode_frame(event.image, compression=self.compression)
        else:
            raise RecorderError(f"event {event.seq}: expected a frame (image or PNG bytes), got none")
        if digest != event.sha256:
            raise RecorderError(f"event {event.seq}: frame sha256 {digest} differs from the event's {event.sha256}")
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.with_name(f".{final.name}{TMP_SUFFIX}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, final)
        _fsync_dir(final.parent)

    def close(self) -> None:
        """Close the journal (idempotent); later documents are refused."""
        if not self._closed:
            self._closed = True
            if self._fd is not None:
                os.close(self._fd)


class SessionReader:
    """A recorded session, checked as it is opened.

    On opening: every complete line is parsed and checked (order of documents, sequence
    numbers, steps and lasers against the plan, frame names inside the directory, frame files
    present); a torn last line is dropped (``torn_bytes`` says how much). Frame hashes are
    checked whenever a frame is loaded and by :meth:`verify`.

    Parameters
    ----------
    directory : str or Path
        The session directory.

    Attributes
    ----------
    start : Start
    plan : ScanPlan
    frame_size : (int, int) or None
        (width, height) of the frames, pixels, as the start document's camera records it (a
        camera turned by 90 degrees delivers height x width); None when it records none. Every
        frame of a session has the same size, within :mod:`lasersurf.acquisition.limits`.
    events : tuple of Event
        The session's events in sequence order, without frames; events superseded by a resume
        are left out.
    resumes : tuple of Resume
    stop : Stop or None
        The final stop document (None if the scan was interrupted or resumed after its stop).
    torn_bytes : int
        Length of the dropped torn last line (0 if none).
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.journal = self.directory / JOURNAL
        self._size_seen: tuple[int, int] | None = None
        try:
            data = read_regular(self.journal, limit=MAX_JOURNAL_BYTES, what=str(self.journal))
        except FileNotFoundError:
            if unstarted(self.directory):
                raise SessionError(NOTHING_RECORDED.format(directory=self.directory)) from None
            raise SessionError(f"{self.directory}: not a session (no {JOURNAL})") from None
        lines = data.split(b"\n")
        tail = lines.pop()  # b"" when the file ends with a newline
        if len(tail) > MAX_LINE_BYTES:
            raise SessionFormatError(f"{self.journal}:{len(lines) + 1}: a last line of {len(tail)} bytes without "
                                     f"its end; the limit of a line is {MAX_LINE_BYTES} bytes")
        self.torn_bytes = len(tail)
        if tail:
            log.warning("%s: dropped a torn last line (%d bytes, the recording was interrupted)",
                        self.journal, len(tail))
        start: Start | None = None
        plan: ScanPlan | None = None
        half_step = 0.0
        kept: list[Event] = []
        captured: set[tuple[int, int]] = set()
        resumes: list[Resume] = []
        stop: Stop | None = None
        for number, line in enumerate(lines, 1):
            where = f"{self.journal}:{number}"
            doc = from_line(line, where=where)
            if start is None:
                if not isinstance(doc, Start):
                    raise SessionFormatError(f"{where}: expected the start document first, got {doc.name!r}")
                if doc.format_version > FORMAT_VERSION:
                    raise SessionFormatError(f"{where}: session format version {doc.format_version} is newer "
                                             f"than this reader's {FORMAT_VERSION}; upgrade lasersurf")
                if doc.format_version < 1:
                    raise SessionFormatError(f"{where}: start field 'format_version': expected 1..{FORMAT_VERSION}, "
                                             f"got {doc.format_version}")
                start = doc
                try:
                    plan = ScanPlan.from_dict(doc.plan)
                except PlanError as exc:
                    raise SessionFormatError(f"{where}: start plan: {exc}") from None
                self.frame_size = _recorded_size(doc.camera, where=where)
                half_step = 180.0 / _recorded_steps_per_rev(doc.board, where=where)
                continue
            assert plan is not None
            if isinstance(doc, Start):
                raise SessionFormatError(f"{where}: a second start document")
            if stop is not None and not isinstance(doc, Resume):
                raise SessionFormatError(f"{where}: {doc.name!r} after the stop document (only a resume may follow)")
            if isinstance(doc, Event):
                if doc.seq != len(kept) + 1:
                    raise SessionFormatError(f"{where}: event seq: expected {len(kept) + 1}, got {doc.seq}")
                if not 0 <= doc.step < plan.step_count or doc.laser not in plan.captures:
                    raise SessionFormatError(f"{where}: event step {doc.step} laser {doc.laser}: expected a step "
                                             f"0..{plan.step_count - 1} and a capture of {list(plan.captures)}")
                if (doc.step, doc.laser) in captured:
                    raise SessionFormatError(f"{where}: event {doc.seq}: step {doc.step} laser {doc.laser} is "
                                             "captured twice (expected one capture per step and laser)")
                path = safe_path(self.directory, doc.frame, where=where)
                _check_event(doc, half_step, where=where)
                try:
                    info = path.lstat()
                except FileNotFoundError:
                    raise MissingFrameError(f"{where}: event {doc.seq} (step {doc.step}, laser {doc.laser}): "
                                            f"frame {doc.frame!r} is missing from {self.directory}") from None
                if not stat.S_ISREG(info.st_mode):
                    raise SessionFormatError(f"{where}: frame {doc.frame!r} is not a regular file (a symlink or "
                                             "special file); expected the PNG file the recorder wrote")
                captured.add((doc.step, doc.laser))
                kept.append(doc)
            elif isinstance(doc, Resume):
                if not 0 <= doc.from_step < plan.step_count:
                    raise SessionFormatError(f"{where}: resume field 'from_step': expected 0..{plan.step_count - 1}, "
                                             f"got {doc.from_step}")
                kept = [e for e in kept if e.step < doc.from_step]
                captured = {(e.step, e.laser) for e in kept}
                if doc.next_seq != len(kept) + 1:
                    raise SessionFormatError(f"{where}: resume next_seq: expected {len(kept) + 1}, got {doc.next_seq}")
                resumes.append(doc)
                stop = None
            else:
                if doc.events != len(kept):
                    raise SessionFormatError(f"{where}: stop events: expected {len(kept)} (events recorded), "
                                             f"got {doc.events}")
                stop = doc
        if start is None or plan is None:
            self.frame_size = None
            if unstarted(self.directory):
                raise SessionFormatError(NOTHING_RECORDED.format(directory=self.directory))
            raise SessionFormatError(f"{self.journal}: no complete start document")
        self.start = start
        self.plan = plan
        self.events = tuple(kept)
        self.resumes = tuple(resumes)
        self.stop = stop

    @property
    def complete(self) -> bool:
        """True when the scan finished successfully."""
        return self.stop is not None and self.stop.exit_status == "success"

    def completed_steps(self) -> list[int]:
        """Steps with every capture of the plan recorded, ascending."""
        want = set(self.plan.captures)
        have: dict[int, set[int]] = {}
        for e in self.events:
            have.setdefault(e.step, set()).add(e.laser)
        return sorted(step for step, lasers in have.items() if lasers >= want)

    def first_incomplete_step(self) -> int:
        """The first step (0-based) not fully recorded; ``plan.step_count`` if all are."""
        done = set(self.completed_steps())
        step = 0
        while step in done:
            step += 1
        return step

    def load(self, event: Event) -> Event:
        """The event with its frame (``image``, read-only, and ``png``), hash-checked.

        Raises
        ------
        MissingFrameError, FrameHashError, SessionFormatError
            The file is gone, differs from the recorded hash, or is not a 3-channel 8-bit PNG.
        """
        where = f"{self.journal} event {event.seq} (step {event.step}, laser {event.laser})"
        path = safe_path(self.directory, event.frame, where=where)
        what = f"{where}: frame {event.frame!r}"
        width, height = self.frame_size or (MAX_FRAME_SIDE, MAX_FRAME_PIXELS // MAX_FRAME_SIDE)
        try:
            data = read_regular(path, limit=max_png_bytes(width, height), what=what)
        except FileNotFoundError:
            raise MissingFrameError(f"{where}: frame {event.frame!r} is missing from {self.directory}") from None
        digest = hashlib.sha256(data).hexdigest()
        if digest != event.sha256:
            raise FrameHashError(f"{where}: frame {event.frame!r} has sha256 {digest}, the event recorded "
                                 f"{event.sha256} (file corrupt or replaced)")
        size = png_size(data, what=what)
        recorded = self.frame_size
        if recorded is not None and size not in (recorded, recorded[::-1]):  # a camera turned by 90 deg swaps them
            raise SessionFormatError(f"{what}: {size[0]} x {size[1]} pixels; the start document's camera records "
                                     f"{recorded[0]} x {recorded[1]}")
        if self._size_seen is not None and size != self._size_seen:
            raise SessionFormatError(f"{what}: {size[0]} x {size[1]} pixels; the session's other frames have "
                                     f"{self._size_seen[0]} x {self._size_seen[1]}")
        _check_frame_size(size, what=what)
        self._size_seen = size
        image = decode_unfiltered(data)  # the recorder's unfiltered PNG, fast; else OpenCV decodes or refuses
        if image is None:
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            got = "undecodable bytes" if image is None else f"{image.shape} {image.dtype}"
            raise SessionFormatError(f"{where}: frame {event.frame!r}: expected a 3-channel 8-bit PNG, got {got}")
        if image.shape[:2] != (size[1], size[0]):
            raise SessionFormatError(f"{what}: decodes to {image.shape[1]} x {image.shape[0]} pixels, its header says "
                                     f"{size[0]} x {size[1]}")
        image.setflags(write=False)
        return replace(event, image=image, png=data)

    def verify(self) -> None:
        """Check every event's frame hash (raises on the first bad one)."""
        for event in self.events:
            self.load(event)

    def documents(self, *, threads: int = LOAD_THREADS) -> Iterator[Document]:
        """The session as a live scan emitted it: start, events with frames, stop (if any).

        ``threads`` threads load the next frames (:meth:`load`) while the consumer handles the
        current one; they come in order, and a frame that fails to load raises where it is.
        """
        yield self.start
        pool = ThreadPoolExecutor(max(threads, 1), thread_name_prefix="frame-load")
        ahead: deque[Future[Event]] = deque()
        try:
            for event in self.events:
                ahead.append(pool.submit(self.load, event))
                if len(ahead) > 2 * threads:
                    yield ahead.popleft().result()
            while ahead:
                yield ahead.popleft().result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        if self.stop is not None:
            yield self.stop


def _check_frame_size(size: tuple[int, int], *, what: str) -> None:
    width, height = size
    if not (1 <= width <= MAX_FRAME_SIDE and 1 <= height <= MAX_FRAME_SIDE) or width * height > MAX_FRAME_PIXELS:
        raise SessionFormatError(f"{what}: {width} x {height} pixels; the limits are {MAX_FRAME_SIDE} pixels a side "
                                 f"and {MAX_FRAME_PIXELS} pixels in all")


def _recorded_size(camera: dict, *, where: str) -> tuple[int, int] | None:
    """(width, height) the start document's camera records, checked against the limits; None if not recorded."""
    width, height = camera.get("width"), camera.get("height")
    if width is None and height is None:
        return None
    for key, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_FRAME_SIDE:
            raise SessionFormatError(f"{where}: start camera field {key!r}: expected an integer 1..{MAX_FRAME_SIDE} "
                                     f"(pixels), got {value!r}")
    assert isinstance(width, int) and isinstance(height, int)  # checked above (for mypy)
    _check_frame_size((width, height), what=f"{where}: start camera")
    return width, height


def _recorded_steps_per_rev(board: dict, *, where: str) -> int:
    steps = board.get("steps_per_rev", STEPS_PER_REV)
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= 1_000_000:
        raise SessionFormatError(f"{where}: start board field 'steps_per_rev': expected an integer 1..1000000, "
                                 f"got {steps!r}")
    return steps


def _check_event(event: Event, half_step: float, *, where: str) -> None:
    """An event's frame name is the one the recorder gives its step and laser; the table stood
    where it was sent (held calibration views send every step to 0, so the plan is not asked)."""
    if event.frame != frame_name(event.step, event.laser):
        raise SessionFormatError(f"{where}: event field 'frame': expected {frame_name(event.step, event.laser)!r} "
                                 f"for step {event.step} laser {event.laser}, got {event.frame!r}")
    if not abs(event.angle_deg - event.commanded_deg) <= half_step + 1e-9:
        raise SessionFormatError(f"{where}: event field 'angle_deg': expected within half a motor step "
                                 f"({half_step:g} deg) of commanded_deg {event.commanded_deg!r}, "
                                 f"got {event.angle_deg!r}")


def replay(session: str | Path | SessionReader, consumers: Iterable[Consumer]) -> Stop | None:
    """Feed a recorded session's documents, frames included, to consumers, in order.

    Parameters
    ----------
    session : str, Path or SessionReader
        The session directory (or an opened reader).
    consumers : iterable of callables
        Each receives every document, as during the live scan.

    Returns
    -------
    Stop or None
        The session's stop document (None for an interrupted session: consumers then see no stop).
    """
    reader = session if isinstance(session, SessionReader) else SessionReader(session)
    targets: Sequence[Consumer] = list(consumers)
    for doc in reader.documents():
        for consumer in targets:
            consumer(doc)
    return reader.stop


class ReplayCamera:
    """A camera (:class:`lasersurf.acquisition.camera.Camera`) whose frames come from a recording.

    Each :meth:`read` waits the exposure on the table's clock, then returns the recorded frame of
    the table's current angle (whole motor steps) and laser (the one laser on, or 0 for none), so
    the scan runner itself can run against a recording with a mock board.

    Parameters
    ----------
    session : str, Path or SessionReader
        The recording.
    table : TableSource
        The board whose state picks the frame (``port.firmware`` of a mock board).
    preload : bool
        Decode (and hash-check) every frame when opened, so a read costs no disk or decoding time.
    steps_per_rev : int
        Motor steps per turn (angles are matched to the nearest step).
    """

    def __init__(self, session: str | Path | SessionReader, table: TableSource, *, preload: bool = False,
                 steps_per_rev: int = STEPS_PER_REV) -> None:
        self.reader = session if isinstance(session, SessionReader) else SessionReader(session)
        self.table = table
        self.preload = preload
        self.step = 360.0 / steps_per_rev
        cam = self.reader.start.camera
        exposure = cam.get("exposure") or 1.0 / 30.0
        self._settings = CameraSettings(width=cam.get("width"), height=cam.get("height"), exposure=float(exposure))
        self._index = {(round(e.angle_deg / self.step), e.laser): e for e in self.reader.events}
        self._cache: dict[int, Event] = {}
        self._open = False
        self.frames_read = 0

    @property
    def clock(self) -> Clock:
        return self.table.clock

    def open(self) -> None:
        if self.preload and not self._cache:
            self._cache = {e.seq: self.reader.load(e) for e in self.reader.events}
        self._open = True

    def close(self) -> None:
        self._open = False

    def __enter__(self) -> ReplayCamera:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _need(self) -> None:
        if not self._open:
            raise CameraStateError("replay camera: not open (call open() first)")

    def configure(self, settings: CameraSettings) -> CameraSettings:
        """Exposure is applied; the resolution is the recording's."""
        self._need()
        for key in ("width", "height"):
            want, have = getattr(settings, key), getattr(self._settings, key)
            if want is not None and have is not None and want != have:
                raise CameraStateError(f"replay camera: {key} is the recording's {have} px, got a request for {want}")
        if settings.exposure is not None:
            self._settings = replace(self._settings, exposure=float(settings.exposure))
        return self._settings

    def settings(self) -> CameraSettings:
        return self._settings

    def flush(self) -> None:
        """Nothing is buffered."""
        self._need()

    def read(self) -> Frame:
        """Expose (wait on the clock), then the recorded frame of the table's state now."""
        self._need()
        self.clock.sleep(float(self._settings.exposure or 0.0))
        state = self.table.table_state()
        if state.moving:
            raise NoFrameError(f"replay camera: the table is moving at {state.angle_deg:.4f} deg; "
                               "a recording holds only frames of a table at rest")
        lasers = sorted(state.lasers_on)
        if len(lasers) > 1:
            raise NoFrameError(f"replay camera: lasers {lasers} are on together; a recording holds one laser per frame")
        laser = lasers[0] if lasers else 0
        event = self._index.get((round(state.angle_deg / self.step), laser))
        if event is None:
            raise NoFrameError(f"replay camera: the recording has no frame at {state.angle_deg:.4f} deg with "
                               f"laser {laser} ({self.reader.directory})")
        loaded = self._cache.get(event.seq) or self.reader.load(event)
        assert loaded.image is not None
        self.frames_read += 1
        meta = dict(event.camera)
        meta["replayed_seq"] = event.seq
        return Frame(loaded.image, self.clock.now(), MappingProxyType(meta))


def record_held_views(frames: Sequence[np.ndarray], directory: str | Path, *, camera: Mapping[str, Any],
                      calibration: Mapping[str, Any], timestamps: Sequence[float] | None = None,
                      uid: str | None = None, wall_time: Callable[[], float] = time.time) -> Path:
    """Record views of a held calibration pattern as a session: a start, one laser-off event per view
    (view ``i`` is step ``i`` of :func:`~lasersurf.acquisition.calibration_plan.held_views_plan`,
    commanded angle 0), a stop.

    Parameters
    ----------
    frames : sequence of (H, W, 3) uint8
        BGR views, at least one.
    directory : str or Path
        The new session directory.
    camera : mapping
        Description of the camera for the start document (its frame size is added).
    calibration : mapping
        The start document's ``calibration`` facts (procedure, pattern).
    timestamps : sequence of float, optional
        Capture time of each view (default 0, 1, 2, ...).
    uid : str, optional
        The session's identifier (default a random UUID).
    wall_time : callable
        Unix time for the start and stop documents.

    Returns
    -------
    Path
        ``directory``.
    """
    if not frames:
        raise RecorderError(f"{directory}: expected at least one held view, got none")
    recorder = SessionRecorder(directory)
    h, w = frames[0].shape[:2]
    recorder(Start(uid=uid or uuid.uuid4().hex, time=wall_time(), plan=held_views_plan(len(frames)).to_dict(),
                   board={"name": "none (held views, the table does not move)"},
                   camera={"width": int(w), "height": int(h), **camera}, calibration=dict(calibration),
                   software={"name": SOFTWARE, "version": software_version()}))
    for i, frame in enumerate(frames):
        png, digest = encode_frame(np.ascontiguousarray(frame))
        stamp = float(timestamps[i]) if timestamps is not None else float(i)
        recorder(Event(seq=i + 1, step=i, laser=0, commanded_deg=0.0, angle_deg=0.0, frame=frame_name(i, 0),
                       sha256=digest, timestamp=stamp, camera={"view": i}, image=frame, png=png))
    recorder(Stop(time=wall_time(), exit_status="success", reason="", events=len(frames)))
    return Path(directory)
