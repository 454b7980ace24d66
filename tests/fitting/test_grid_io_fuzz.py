"""Fuzzed grid files (issue 13, item 4): whatever the bytes, ``read_grid`` returns a valid grid or
raises one :class:`~lasersurf.fitting.errors.FittingError` naming the file, within bounded memory.

The inputs are mutations of small valid files (ASCII and binary range-grid PLY, compressed and
stored ``.npz``), which reach far deeper into the readers than random bytes: header numbers are
replaced by huge, negative or malformed ones, bytes are flipped, cut, repeated and appended; and
``.npz`` archives are built from arbitrary member names, dtypes and shapes. The default run draws
a few thousand examples per reader in seconds (derandomized: the same examples every run); the
``slow`` run draws ten times as many with a fresh seed.
"""

from __future__ import annotations

import io
import re
import tempfile
import tracemalloc
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lasersurf.fitting.errors import FittingError
from lasersurf.fitting.grid import Grid
from lasersurf.fitting.grid_io import read_grid, write_grid

MEMORY_LIMIT = 64 << 20
"""Bytes a read of these (< 4 kB) files may allocate, whatever their headers claim."""

QUICK = settings(max_examples=2000, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SLOW = settings(max_examples=20000, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def small_grid() -> Grid:
    rng = np.random.default_rng(3)
    points = rng.normal(size=(4, 5, 3)) * 10.0
    points[1, 2] = np.nan  # a hole
    return Grid(points=points, periodic=False)


def _seed_bytes() -> dict[str, bytes]:
    with tempfile.TemporaryDirectory() as tmp:
        seeds = {}
        for name, ascii in (("ascii.ply", True), ("binary.ply", False), ("compressed.npz", False)):
            write_grid(small_grid(), Path(tmp) / name, ascii=ascii)
            seeds[name] = (Path(tmp) / name).read_bytes()
    stored = io.BytesIO()
    grid = small_grid()
    np.savez(stored, points=grid.points, periodic=np.array(False), units=np.array("mm"))
    seeds["stored.npz"] = stored.getvalue()
    return seeds


SEEDS = _seed_bytes()
NUMBER = re.compile(rb"\d+")
NUMBERS = st.one_of(
    st.integers(-(2**70), 2**70).map(lambda n: str(n).encode()),
    st.integers(19, 5000).map(lambda n: b"9" * n),  # issue 13: 5000-digit counts were a ValueError
    st.sampled_from([b"", b"-1", b"0", b"1e9", b"nan", b"0x10", b"\xff", b"99999999999999999999", b"\xd9\xa3"]),
)


@st.composite
def mutated(draw: st.DrawFn, suffix: str) -> tuple[str, bytes]:
    """A seed file with that suffix, changed one to four times."""
    name = draw(st.sampled_from(sorted(n for n in SEEDS if n.endswith(suffix))))
    data = bytearray(SEEDS[name])
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["number", "flip", "cut", "insert", "repeat", "append"]))
        if kind == "number":  # a number of the header (PLY) or anywhere (npz: member headers, zip fields)
            end = data.find(b"end_header") if suffix == ".ply" else len(data)
            spans = [m.span() for m in NUMBER.finditer(bytes(data[: max(end, 0)]))]
            if spans:
                a, b = draw(st.sampled_from(spans))
                data[a:b] = draw(NUMBERS)
        elif kind == "flip" and data:
            at = draw(st.integers(0, len(data) - 1))
            data[at] = draw(st.integers(0, 255))
        elif kind == "cut" and data:
            a = draw(st.integers(0, len(data)))
            data[a: a + draw(st.integers(0, 64))] = b""
        elif kind == "insert":
            at = draw(st.integers(0, len(data)))
            data[at:at] = draw(st.binary(max_size=32))
        elif kind == "repeat" and data:
            a = draw(st.integers(0, len(data) - 1))
            data[a:a] = data[a: a + draw(st.integers(1, 64))] * draw(st.integers(1, 8))
        elif kind == "append":
            data += draw(st.one_of(st.binary(max_size=64), st.just(b"\0" * 4096)))
    return name, bytes(data)


DTYPES = st.sampled_from(["<f8", ">f8", "<f4", "<f2", "<i8", "|u1", "|b1", "<c16", "<U3", "<U300", "|S4", "|V8",
                          "<M8[s]", "O"])
SHAPES = st.lists(st.integers(0, 5), max_size=3).map(tuple)


@st.composite
def archives(draw: st.DrawFn) -> bytes:
    """A valid zip of ``.npy`` members with arbitrary names, dtypes, shapes and values."""
    names = draw(st.lists(st.sampled_from(["points", "periodic", "units", "angles", "heights", "viewpoints",
                                           "other", "points/../x"]), min_size=1, max_size=5, unique=True))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))) as archive:
        for name in names:
            dtype = np.dtype(draw(DTYPES))
            shape = draw(SHAPES) if name != "points" or draw(st.booleans()) else (draw(st.integers(0, 6)),
                                                                                  draw(st.integers(0, 6)), 3)
            size = int(np.prod(shape)) * dtype.itemsize
            if dtype.hasobject:
                array = np.empty(shape, dtype=object)
            else:  # arbitrary bytes: NaN, infinities, huge values, invalid dates and strings
                raw = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).bytes(size)
                array = np.frombuffer(raw, dtype=dtype).reshape(shape)
            member = io.BytesIO()
            np.lib.format.write_array(member, array, allow_pickle=True)
            archive.writestr(name + ".npy", member.getvalue())
    return out.getvalue()


@pytest.fixture(scope="module")
def folder() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as tmp:  # one folder for all examples (tmp_path is per test)
        yield Path(tmp)


def read_bounded(path: Path, data: bytes) -> None:
    """Read ``data`` as ``path``: a valid grid or one FittingError, in bounded memory."""
    path.write_bytes(data)
    tracemalloc.start()
    try:
        grid = read_grid(path)
    except FittingError as exc:
        message = str(exc)
        assert message.startswith(str(path)) and "\n" not in message, message
    else:
        assert grid.points.ndim == 3 and grid.points.shape[2] == 3 and grid.valid_count >= 1
        finite = np.isfinite(grid.points).all(axis=2)
        assert np.array_equal(finite, ~np.isnan(grid.points).any(axis=2))  # a sample is whole or missing
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < MEMORY_LIMIT, f"{peak} bytes allocated reading {len(data)} bytes"


def test_the_seeds_are_valid_grids(folder: Path) -> None:
    for name, data in SEEDS.items():
        (folder / name).write_bytes(data)
        np.testing.assert_array_equal(read_grid(folder / name).points, small_grid().points)


@QUICK
@given(mutated(".ply"))
def test_fuzzed_ply_files_read_or_give_one_line(folder: Path, case: tuple[str, bytes]) -> None:
    read_bounded(folder / "fuzz.ply", case[1])


@QUICK
@given(st.one_of(mutated(".npz"), archives().map(lambda data: ("built", data))))
def test_fuzzed_npz_files_read_or_give_one_line(folder: Path, case: tuple[str, bytes]) -> None:
    read_bounded(folder / "fuzz.npz", case[1])


@pytest.mark.slow
@SLOW
@given(mutated(".ply"))
def test_fuzzed_ply_files_many(folder: Path, case: tuple[str, bytes]) -> None:
    read_bounded(folder / "fuzz.ply", case[1])


@pytest.mark.slow
@SLOW
@given(st.one_of(mutated(".npz"), archives().map(lambda data: ("built", data))))
def test_fuzzed_npz_files_many(folder: Path, case: tuple[str, bytes]) -> None:
    read_bounded(folder / "fuzz.npz", case[1])


def test_a_zip_of_a_newer_version_is_one_line(folder: Path) -> None:
    # found by the fuzzer: an npz whose central directory asks for zip version 6.4 was a
    # NotImplementedError from zipfile
    data = bytearray(SEEDS["compressed.npz"])
    at = data.index(b"PK\x01\x02") + 6  # the central directory's "version needed to extract"
    data[at: at + 2] = (64).to_bytes(2, "little")
    path = folder / "newer.npz"
    path.write_bytes(bytes(data))
    with pytest.raises(FittingError, match=r"not a readable \.npz \(zip\) archive: zip file version 6\.4"):
        read_grid(path)
