"""Fuzzed configuration files (issue 13, item 4): whatever the bytes, ``load_config`` returns a
configuration within the stated limits or raises one :class:`~lasersurf.config.ConfigError` line
naming the file, within bounded memory.

Examples are the shipped configurations with values replaced by extreme TOML ones (5000-digit
integers, 5e-324, nan, inf, deep arrays, wrong types), keys and tables added, lines dropped, bytes
flipped and byte-order marks put in front. Derandomized in the default run (a few thousand
examples, seconds); ``slow`` draws ten times as many with a fresh seed.
"""

from __future__ import annotations

import math
import re
import tempfile
import tracemalloc
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lasersurf.config import ConfigError, load_config

CONFIGS = sorted((Path(__file__).resolve().parents[2] / "configs").glob("*.toml"))
TEXTS = {path.name: path.read_bytes() for path in CONFIGS}
MEMORY_LIMIT = 64 << 20
MAX_STEPS = 3200
"""A plan never has more steps than the motor has (360 / step_deg within whole motor steps)."""

QUICK = settings(max_examples=2000, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SLOW = settings(max_examples=20000, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

VALUES = st.one_of(
    st.integers(-(2**70), 2**70).map(str),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.sampled_from(["9" * 5000, "5e-324", "1e-300", "0.001", "1e308", "nan", "inf", "-inf", "+nan", "-0.0", "0",
                     "-1", "true", '""', '"../x"', '"/dev/zero"', "[]", "{}", "[" * 100_000 + "]" * 100_000,
                     "[1, 2, 3]", "[[1], [2]]", '{ a = 1 }', '"\\ud800"', "1979-05-27", "0x10", "1_000"]),
    st.text(alphabet=st.characters(codec="utf-8"), max_size=12).map(lambda t: '"' + t.replace("\\", "").replace('"', "")
                                                                     + '"'),
)
ASSIGNMENT = re.compile(rb"^([A-Za-z_][A-Za-z0-9_]*\s*=\s*)(.*)$", re.M)


@st.composite
def configs(draw: st.DrawFn) -> bytes:
    """A shipped configuration, changed one to four times."""
    data = TEXTS[draw(st.sampled_from(sorted(TEXTS)))]
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["value", "value", "value", "key", "table", "drop", "flip", "bom"]))
        spans = [m.span(2) for m in ASSIGNMENT.finditer(data)]
        if kind == "value" and spans:
            a, b = draw(st.sampled_from(spans))
            data = data[:a] + draw(VALUES).encode("utf-8", "surrogatepass") + data[b:]
        elif kind == "key":
            at = draw(st.sampled_from([m.start() for m in ASSIGNMENT.finditer(data)] or [len(data)]))
            key = draw(st.sampled_from(["steps_per_revolution", "step_deg", "threshold", "extra", "lasers", "seed"]))
            data = data[:at] + f"{key} = {draw(VALUES)}\n".encode("utf-8", "surrogatepass") + data[at:]
        elif kind == "table":
            name = draw(st.sampled_from(["plan", "fit", "board", "camera", "simulation", "output", "nope", "plan.x"]))
            data += f"\n[{name}]\nsteps_per_revolution = {draw(VALUES)}\n".encode("utf-8", "surrogatepass")
        elif kind == "drop":
            lines = data.split(b"\n")
            del lines[draw(st.integers(0, len(lines) - 1))]
            data = b"\n".join(lines)
        elif kind == "flip" and data:
            at = draw(st.integers(0, len(data) - 1))
            data = data[:at] + bytes([draw(st.integers(0, 255))]) + data[at + 1:]
        elif kind == "bom":
            data = draw(st.sampled_from([b"\xef\xbb\xbf", b"\xff\xfe", b"\xfe\xff", b"\xff\xfe\x00\x00"])) + data
    return data


@pytest.fixture(scope="module")
def folder() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as tmp:
        yield Path(tmp)


def load_bounded(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    tracemalloc.start()
    try:
        config = load_config(path)
    except ConfigError as exc:
        message = str(exc)
        assert message.startswith(str(path)) and "\n" not in message, message
    else:
        plan = config.plan
        assert 1 <= plan.step_count <= MAX_STEPS, plan
        assert all(math.isfinite(v) for v in (plan.step_angle, plan.settle_s))
        assert math.isfinite(config.fit.threshold) and config.fit.threshold > 0
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < MEMORY_LIMIT, f"{peak} bytes allocated loading {len(data)} bytes"


def test_the_shipped_configurations_load(folder: Path) -> None:
    assert len(TEXTS) >= 2
    for name, data in TEXTS.items():
        load_bounded(folder / name, data)
        load_config(folder / name)


@QUICK
@given(configs())
def test_fuzzed_configurations_load_or_give_one_line(folder: Path, data: bytes) -> None:
    load_bounded(folder / "fuzz.toml", data)


@pytest.mark.slow
@SLOW
@given(configs())
def test_fuzzed_configurations_many(folder: Path, data: bytes) -> None:
    load_bounded(folder / "fuzz.toml", data)
