"""The one strict loader: types from the annotations, limits from the metadata, one-line errors."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pytest

from lasersurf.loader import LoadError, check_fields, dump, limits, load


class OptionsError(ValueError):
    pass


@dataclass(frozen=True)
class Inner:
    depth: int = field(default=1, metadata=limits(0, 30))


@dataclass(frozen=True)
class Options:
    threshold: float = field(default=0.1, metadata=limits(0, 1e6, lo_open=True))
    plane: Literal["tls", "paper"] = "tls"
    initial: tuple[int, int] = field(default=(3, 6), metadata=limits(1, 1000))
    lasers: tuple[int, ...] = field(default=(1, 2), metadata=limits(1, 4, distinct=True))
    heights: int | None = field(default=None, metadata=limits(4, 100000))
    name: str = field(default="a", metadata=limits(choices=("a", "b")))
    flag: bool = True
    tags: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self) -> None:
        check_fields(self, error=OptionsError)
        if self.initial[0] > self.initial[1]:
            raise OptionsError(f"initial: expected rows <= columns, got {list(self.initial)}")


@dataclass(frozen=True)
class Required:
    uid: str
    seq: int


def test_a_table_loads_into_a_frozen_dataclass_with_normal_forms() -> None:
    opts = load(Options, {"threshold": 2, "initial": [2, 5], "lasers": [3], "heights": np.int64(50),
                          "tags": ["x"], "extra": {"k": [1]}, "inner": {"depth": 4}, "plane": "paper"})
    assert opts == Options(threshold=2.0, initial=(2, 5), lasers=(3,), heights=50, tags=["x"], extra={"k": [1]},
                           inner=Inner(4), plane="paper")
    assert type(opts.threshold) is float and type(opts.heights) is int and opts.initial == (2, 5)
    assert load(Options, dump(opts)) == opts
    assert dump(Options()) == {"threshold": 0.1, "plane": "tls", "initial": [3, 6], "lasers": [1, 2], "name": "a",
                               "flag": True, "tags": [], "extra": {}, "inner": {"depth": 1}}


@pytest.mark.parametrize(("data", "message"), [
    ({"threshhold": 1}, "f.toml: [fit] unknown key 'threshhold'; expected one of threshold, plane, initial"),
    ({"threshold": "a"}, "f.toml: [fit] threshold: expected a number in (0, 1000000], got 'a'"),
    ({"threshold": 0}, "f.toml: [fit] threshold: expected a number in (0, 1000000], got 0"),
    ({"threshold": float("nan")}, "threshold: expected a number in (0, 1000000], got nan"),
    ({"threshold": True}, "threshold: expected a number in (0, 1000000], got True"),
    ({"plane": "ransac"}, "[fit] plane: expected one of tls, paper, got 'ransac'"),
    ({"initial": [3]}, "[fit] initial: expected two integers in [1, 1000], got [3]"),
    ({"initial": [3, 0]}, "[fit] initial: expected two integers in [1, 1000], got [3, 0]"),
    ({"initial": [6, 3]}, "f.toml: [fit] initial: expected rows <= columns, got [6, 3]"),
    ({"lasers": [1, 1]}, "[fit] lasers: expected a list of distinct integers in [1, 4], got [1, 1]"),
    ({"lasers": "12"}, "[fit] lasers: expected a list of distinct integers in [1, 4], got '12'"),
    ({"heights": 2.5}, "[fit] heights: expected an integer in [4, 100000], got 2.5"),
    ({"name": "c"}, "[fit] name: expected one of a, b, got 'c'"),
    ({"flag": 1}, "[fit] flag: expected true or false, got 1"),
    ({"tags": ["x", 2]}, "[fit] tags: expected a list of strings, got ['x', 2]"),
    ({"extra": [1]}, "[fit] extra: expected a table, got [1]"),
    ({"inner": {"depth": 31}}, "f.toml: [fit] inner.depth: expected an integer in [0, 30], got 31"),
    ({"inner": {"deep": 1}}, "f.toml: [fit] unknown key 'inner.deep'; expected one of inner.depth"),
    ([1, 2], "f.toml: [fit] expected a table, got list"),
])
def test_mistakes_are_one_line_naming_source_section_and_key(data: Any, message: str) -> None:
    with pytest.raises(OptionsError) as info:
        load(Options, data, source="f.toml", section="[fit]", error=OptionsError)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_required_fields_and_the_default_error() -> None:
    with pytest.raises(LoadError, match=r"^s.jsonl:3: start seq: missing \(expected an integer\)$"):
        load(Required, {"uid": "x"}, source="s.jsonl:3", section="start")
    assert load(Required, {"uid": "x", "seq": 1}) == Required("x", 1)
    assert isinstance(LoadError("x"), ValueError)


def test_python_construction_is_checked_by_the_same_rules() -> None:
    assert Options(lasers=[4, 2]).lasers == (4, 2)  # type: ignore[arg-type]
    with pytest.raises(OptionsError, match=r"^lasers: expected a list of distinct integers in \[1, 4\], got \(5,\)$"):
        Options(lasers=(5,))


def test_skipped_fields_cannot_be_given() -> None:
    with pytest.raises(LoadError, match="unknown key 'tags'"):
        load(Options, {"tags": []}, skip=("tags",))
