"""The session documents a scan emits (start, event, resume, stop) and their JSON lines.

In the spirit of bluesky's event model: a scan is a ``Start``, one ``Event`` per capture, and a
``Stop``; a resumed scan adds a ``Resume`` where it was continued. Consumers are callables that
receive these documents in that order; :class:`DocumentRouter` is their base, dispatching each
document by its name. An in-memory ``Event`` carries its frame
(``image``); on disk the frame is a PNG named by the event and checked by its SHA-256.

On disk each document is one line ``{"name": "<kind>", "doc": {...}}`` of ``session.jsonl``
(UTF-8, no NaN/Infinity, no key twice in an object, terminated by ``\\n``), within the limits of
:mod:`lasersurf.acquisition.limits` (line length, nesting, characters of a number).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from lasersurf.acquisition.errors import AcquisitionError
from lasersurf.acquisition.limits import MAX_JSON_DEPTH, MAX_LINE_BYTES, MAX_NUMBER_CHARS
from lasersurf.loader import check_fields, limits, load

FORMAT_VERSION = 1
"""Version of the session format; a reader refuses sessions written with a newer one."""

EXIT_STATUSES = ("success", "abort", "fail")
SOFTWARE = "lasersurf"
"""The program that records sessions (the start document's ``software`` name)."""


class SessionError(AcquisitionError):
    """Root of the session (recording, reading, replay, resume) failures."""


class SessionFormatError(SessionError, ValueError):
    """A session file holds something the format does not allow (names file and line)."""


def software_version() -> str:
    """Installed version of lasersurf ("unknown" when run from an uninstalled checkout)."""
    from importlib import metadata  # here: it loads the email parser, ~0.02 s of every --help

    try:
        return metadata.version(SOFTWARE)
    except metadata.PackageNotFoundError:
        return "unknown"


def json_ready(value: Any) -> Any:
    """JSON-ready copy of metadata: tuples/sets to lists, numpy scalars to Python, others to str."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, frozenset, set)):
        items = sorted(value) if isinstance(value, (frozenset, set)) else value
        return [json_ready(v) for v in items]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


@dataclass(frozen=True)
class Start:
    """The first document: what was scanned, with what, how.

    Attributes
    ----------
    uid : str
        Identifier of the scan.
    time : float
        Wall-clock time (Unix seconds) the scan started.
    plan : dict
        :meth:`lasersurf.acquisition.plan.ScanPlan.to_dict`.
    board, camera : dict
        Descriptions of the devices (port, firmware hello, resolution, exposure...).
    rig : dict or None
        The rig model (``triangulation.rig.RigModel.to_dict()``) if known.
    calibration : dict or None
        Calibration facts (source file, residuals) if known.
    processing : dict or None
        How the program processes the captures (detection, crop, fit options), so a replay can
        redo exactly what the live scan did.
    software : dict
        ``{"name": ..., "version": ...}`` of the program that recorded the scan.
    format_version : int
        :data:`FORMAT_VERSION` at recording time.
    """

    name: ClassVar[str] = "start"
    uid: str
    time: float
    plan: dict[str, Any]
    board: dict[str, Any]
    camera: dict[str, Any]
    rig: dict[str, Any] | None = None
    calibration: dict[str, Any] | None = None
    processing: dict[str, Any] | None = None
    software: dict[str, Any] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION


@dataclass(frozen=True)
class Event:
    """One capture.

    Attributes
    ----------
    seq : int
        Sequence number of the capture in the session, from 1, without gaps.
    step : int
        Step index (0-based) of the plan.
    laser : int
        0 for the laser-off background, else the laser index (1..4) that was on, alone.
    commanded_deg : float
        Angle sent to the board, degrees, running total from the session's origin.
    angle_deg : float
        Table angle the board confirmed (Idle there), in whole motor steps, degrees.
    frame : str
        PNG file, relative to the session directory (``frames/step00003_laser1.png``).
    sha256 : str
        Hex SHA-256 of the PNG file's bytes.
    timestamp : float
        Clock time the frame was complete (the camera's timestamp), seconds.
    camera : dict
        The camera's metadata for the frame (a simulated camera says whether the table moved).
    image : (H, W, 3) uint8 or None
        The frame itself, read-only (in memory only; None for events read without their frames).
    png : bytes or None
        The frame's PNG file bytes, whose hash is ``sha256`` (in memory only).
    """

    name: ClassVar[str] = "event"
    seq: int
    step: int
    laser: int
    commanded_deg: float
    angle_deg: float
    frame: str
    sha256: str
    timestamp: float
    camera: dict[str, Any] = field(default_factory=dict)
    image: np.ndarray | None = field(default=None, compare=False, repr=False)
    png: bytes | None = field(default=None, compare=False, repr=False)

    def key(self) -> tuple[int, int, float, float, str, str]:
        """What two recordings of the same capture share: (step, laser, angles, frame, hash)."""
        return (self.step, self.laser, self.commanded_deg, self.angle_deg, self.frame, self.sha256)


@dataclass(frozen=True)
class Resume:
    """An interrupted scan continues here; events of steps >= ``from_step`` recorded before it
    are superseded (their steps are captured again).

    Attributes
    ----------
    time : float
        Wall-clock time of the resume, Unix seconds.
    from_step : int
        First step captured again.
    next_seq : int
        Sequence number of the next event.
    board : dict
        How the board's position was re-established (``position``: ``kept`` or ``reset``, the
        position found, whether the user confirmed).
    reason : str
        Why the scan was resumed (the previous stop's reason or "no stop document").
    """

    name: ClassVar[str] = "resume"
    time: float
    from_step: int
    next_seq: int
    board: dict[str, Any] = field(default_factory=dict)
    reason: str = ""


@dataclass(frozen=True)
class Stop:
    """The last document.

    Attributes
    ----------
    time : float
        Wall-clock time, Unix seconds.
    exit_status : str
        ``success``, ``abort`` (Ctrl-C) or ``fail`` (an error).
    reason : str
        Why the scan ended ("" on success).
    events : int
        Events in the session (superseded ones not counted).
    shutdown : list of str
        Problems while switching lasers and motor off (empty when both were confirmed off).
    """

    name: ClassVar[str] = "stop"
    time: float
    exit_status: str = field(metadata=limits(choices=EXIT_STATUSES))
    reason: str
    events: int
    shutdown: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        check_fields(self, error=SessionFormatError)


_IN_MEMORY = ("image", "png")
Document = Start | Event | Resume | Stop
Consumer = Callable[[Document], None]
KINDS: dict[str, type[Start] | type[Event] | type[Resume] | type[Stop]] = {
    cls.name: cls for cls in (Start, Event, Resume, Stop)}


class DocumentRouter:
    """Base of document consumers: a call dispatches by the document's name to the method of that
    name (:meth:`start`, :meth:`event`, :meth:`resume`, :meth:`stop`), as event-model's
    ``DocumentRouter`` does; each does nothing unless a subclass overrides it.

    A consumer is any callable taking a document; subclassing this one replaces ``isinstance``
    chains by one method per kind of document.
    """

    def __call__(self, doc: Document) -> None:
        method = getattr(self, doc.name, None) if doc.name in KINDS else None
        if not callable(method):
            raise SessionFormatError(f"document name: expected one of {sorted(KINDS)}, got {doc.name!r}")
        method(doc)

    def start(self, doc: Start) -> None:
        """The first document of a session."""

    def event(self, doc: Event) -> None:
        """One capture."""

    def resume(self, doc: Resume) -> None:
        """An interrupted scan continues (its steps from ``doc.from_step`` are captured again)."""

    def stop(self, doc: Stop) -> None:
        """The last document."""


def to_dict(doc: Document) -> dict[str, Any]:
    """The document's fields as JSON types (an event's ``image`` and ``png`` are left out)."""
    return {f.name: json_ready(getattr(doc, f.name)) for f in fields(doc) if f.name not in _IN_MEMORY}


def to_line(doc: Document) -> bytes:
    """One JSON line ``{"name": ..., "doc": {...}}\\n`` (UTF-8)."""
    text = json.dumps({"name": doc.name, "doc": to_dict(doc)}, allow_nan=False, ensure_ascii=False,
                      separators=(",", ":"))
    return text.encode("utf-8") + b"\n"


def from_dict(kind: str, data: Mapping[str, Any], *, where: str = "<document>") -> Document:
    """Rebuild a document of ``kind`` from its JSON fields, checking names, types and values.

    Parameters
    ----------
    kind : str
        ``start``, ``event``, ``resume`` or ``stop``.
    data : mapping
        The ``doc`` object of a line.
    where : str
        File and line, for messages.
    """
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise SessionFormatError(f"{where}: document name: expected one of {sorted(KINDS)}, got {kind!r}")
    return load(cls, data, source=where, section=kind, error=SessionFormatError, skip=_IN_MEMORY)


class _Refused(Exception):
    """Internal: a JSON value beyond the format's limits (raised from the parser's hooks)."""

    def __init__(self, message: str, text: str = "") -> None:
        super().__init__(message)
        self.text = text


_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')
_OPEN, _CLOSE = np.frombuffer(b"[{", np.uint8), np.frombuffer(b"]}", np.uint8)


def json_depth(line: bytes) -> int:
    """Deepest nesting of arrays and objects in a JSON text (brackets inside strings ignored)."""
    bare = np.frombuffer(_STRING.sub(b'""', line), np.uint8)
    steps = np.isin(bare, _OPEN).astype(np.int32) - np.isin(bare, _CLOSE)
    return int(np.cumsum(steps).max(initial=0))


def _number(text: str) -> str:
    if len(text) > MAX_NUMBER_CHARS:
        raise _Refused(f"a number of {len(text)} characters; the limit is {MAX_NUMBER_CHARS}", text)
    return text


def _parse_int(text: str) -> int:
    return int(_number(text))


def _parse_float(text: str) -> float:
    value = float(_number(text))
    if not math.isfinite(value):
        raise _Refused(f"{text} is out of range (the format has finite numbers only)", text)
    return value


def _parse_constant(text: str) -> None:
    raise _Refused(f"{text} is not allowed (the format has no NaN or infinities)", text)


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise _Refused(f"key {key!r} appears twice in one object")
            seen.add(key)
    return out


def _field_of(line: bytes, text: str) -> str:
    """The key whose value is the JSON text ``text`` in ``line`` (for messages)."""
    found = re.search(rb'"((?:[^"\\]|\\.){1,64})"\s*:\s*' + re.escape(text[:60].encode()), line)
    return f"field {found.group(1).decode(errors='replace')!r}" if found else "an array item"


def from_line(line: bytes, *, where: str = "<line>") -> Document:
    """Parse one JSON line of ``session.jsonl``, within the limits of :mod:`.limits`.

    Raises
    ------
    SessionFormatError
        Not JSON, longer or deeper than the limits, a number too long or not finite, a key twice
        in one object, or not a document.
    """
    if len(line) > MAX_LINE_BYTES:
        raise SessionFormatError(f"{where}: a line of {len(line)} bytes; the limit is {MAX_LINE_BYTES} bytes")
    depth = json_depth(line)
    if depth > MAX_JSON_DEPTH:
        raise SessionFormatError(f"{where}: arrays and objects nested {depth} deep; the limit is {MAX_JSON_DEPTH}")
    try:
        obj = json.loads(line, parse_int=_parse_int, parse_float=_parse_float, parse_constant=_parse_constant,
                         object_pairs_hook=_unique_keys)
    except _Refused as exc:
        what = f"{_field_of(line, exc.text)}: " if exc.text else ""
        raise SessionFormatError(f"{where}: {what}{exc}") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError
        raise SessionFormatError(f"{where}: not a JSON document line ({exc})") from None
    if not isinstance(obj, dict) or set(obj) != {"name", "doc"}:
        raise SessionFormatError(f"{where}: expected an object with keys 'name' and 'doc', got {line[:80]!r}")
    return from_dict(obj["name"], obj["doc"], where=where)
