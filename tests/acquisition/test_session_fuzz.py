"""Fuzzed sessions (issue 13, item 4): whatever the journal holds, ``SessionReader`` opens a
consistent session or raises one :class:`~lasersurf.acquisition.AcquisitionError` line, within
bounded memory; a session it opens replays and verifies.

Examples are mutations of a real recording (a 2-step scan of the simulated rig): a value anywhere
in a document replaced by an extreme one (5000-digit integers, 5e-324, NaN, deep nesting, wrong
types), lines dropped, repeated, swapped or torn, bytes flipped. Single lines go to ``from_line``
too. Derandomized in the default run (a few thousand examples, seconds); ``slow`` draws ten times
as many with a fresh seed.
"""

from __future__ import annotations

import json
import math
import shutil
import tracemalloc
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lasersurf.acquisition import AcquisitionError
from lasersurf.acquisition.documents import from_line
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.acquisition.runner import ScanRunner
from lasersurf.acquisition.session import JOURNAL, SessionReader, SessionRecorder
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.rig_session import simulated_scanner
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import ciclop

MEMORY_LIMIT = 64 << 20
"""Bytes opening a fuzzed session of a few kB may allocate."""

QUICK = settings(max_examples=2000, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SLOW = settings(max_examples=20000, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real 2-step, one-laser session of the simulated rig (4 frames)."""
    directory = tmp_path_factory.mktemp("recorded") / "session"
    scanner = simulated_scanner(renderer=Renderer(Scene(object=make_object("sphere", 50.0)), ciclop(0.25)))
    plan = ScanPlan(steps_per_revolution=2, lasers=(1,), settle_s=0.05, discard_frames=0)
    ScanRunner(plan, board=scanner.board, camera=scanner.camera, clock=scanner.clock,
               recorder=SessionRecorder(directory), rig=scanner.rig_dict()).run()
    assert SessionReader(directory).complete
    return directory


@pytest.fixture(scope="module")
def lines(recorded: Path) -> list[bytes]:
    return (recorded / JOURNAL).read_bytes().splitlines(keepends=True)


@pytest.fixture(scope="module")
def session(recorded: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy whose journal each example replaces (the frames stay)."""
    copy = tmp_path_factory.mktemp("fuzzed") / "session"
    shutil.copytree(recorded, copy)
    return copy


EXTREMES = st.one_of(
    st.integers(-(2**70), 2**70),
    st.sampled_from([5e-324, 1e-300, -0.0, 1e308, math.nan, math.inf, -math.inf, True, None, "", "../x", "/etc",
                     "frames/../../x.png", [], {}, [[[[]]]], -1, 0, 2**63, 2**64 + 1]),
    st.text(max_size=8),
)
RAW = st.sampled_from([b"9" * 5000, b"[" * 100_000, b"5e-324", b"NaN", b"Infinity", b"1e999", b"-0", b'"\\ud800"'])


def paths(value: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path into a JSON value."""
    found = [prefix]
    if isinstance(value, dict):
        for key, item in value.items():
            found += paths(item, (*prefix, key))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            found += paths(item, (*prefix, i))
    return found


def replace(value: Any, path: tuple, new: Any) -> Any:
    if not path:
        return new
    value[path[0]] = replace(value[path[0]], path[1:], new)
    return value


@st.composite
def journals(draw: st.DrawFn, lines: list[bytes]) -> bytes:
    """The recorded journal, changed one to three times."""
    out = list(lines)
    for _ in range(draw(st.integers(1, 3))):
        if not out:
            break
        i = draw(st.integers(0, len(out) - 1))
        kind = draw(st.sampled_from(["value", "value", "value", "raw", "drop", "repeat", "swap", "tear", "flip"]))
        if kind in ("value", "raw"):
            try:
                doc = json.loads(out[i])  # an earlier change may have broken the line
            except (ValueError, RecursionError):
                continue
            path = draw(st.sampled_from(paths(doc)))
            if kind == "value":
                out[i] = json.dumps(replace(doc, path, draw(EXTREMES))).encode() + b"\n"
            else:  # a token JSON cannot make: huge integers, deep nesting, non-standard constants
                marker = "\u0000MARK\u0000"
                text = json.dumps(replace(doc, path, marker)).encode()
                out[i] = text.replace(json.dumps(marker).encode(), draw(RAW)) + b"\n"
        elif kind == "drop":
            del out[i]
        elif kind == "repeat":
            out.insert(i, out[i])
        elif kind == "swap":
            j = draw(st.integers(0, len(out) - 1))
            out[i], out[j] = out[j], out[i]
        elif kind == "tear":
            out[i] = out[i][: draw(st.integers(0, len(out[i])))]
            del out[i + 1:]
        elif out[i]:  # flip a byte (a line torn to nothing has none)
            line = bytearray(out[i])
            line[draw(st.integers(0, len(line) - 1))] = draw(st.integers(0, 255))
            out[i] = bytes(line)
    return b"".join(out)


def open_bounded(session: Path, journal: bytes) -> None:
    (session / JOURNAL).write_bytes(journal)
    tracemalloc.start()
    try:
        reader = SessionReader(session)
        docs = list(reader.documents())
        reader.verify()
    except AcquisitionError as exc:
        message = str(exc)
        assert "\n" not in message and str(session) in message, message
    else:
        assert docs[0].name == "start" and (reader.stop is None or docs[-1].name == "stop")
        assert len({(e.step, e.laser) for e in reader.events}) == len(reader.events)  # each capture once
        assert all(0 <= e.step < reader.plan.step_count for e in reader.events)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < MEMORY_LIMIT, f"{peak} bytes allocated opening a {len(journal)}-byte journal"


def test_the_recording_opens(session: Path, lines: list[bytes]) -> None:
    open_bounded(session, b"".join(lines))
    assert SessionReader(session).complete


@QUICK
@given(data=st.data())
def test_fuzzed_journals_open_or_give_one_line(session: Path, lines: list[bytes], data: st.DataObject) -> None:
    open_bounded(session, data.draw(journals(lines)))


@QUICK
@given(data=st.data())
def test_fuzzed_lines_parse_or_give_one_line(lines: list[bytes], data: st.DataObject) -> None:
    line = data.draw(st.one_of(journals(lines[:1]), journals(lines[1:2]), st.binary(max_size=200)))
    try:
        from_line(line.rstrip(b"\n"), where="fuzz:1")
    except AcquisitionError as exc:
        assert str(exc).startswith("fuzz:1") and "\n" not in str(exc), str(exc)


@pytest.mark.slow
@SLOW
@given(data=st.data())
def test_fuzzed_journals_many(session: Path, lines: list[bytes], data: st.DataObject) -> None:
    open_bounded(session, data.draw(journals(lines)))
