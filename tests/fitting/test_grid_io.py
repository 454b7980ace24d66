"""Grid files: npz and range-grid PLY round trips, the real Stanford bunny, every malformed case."""

from __future__ import annotations

import os
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from lasersurf.fitting.errors import GridFileError
from lasersurf.fitting.grid import Grid
from lasersurf.fitting.grid_io import read_grid, write_grid
from lasersurf.fitting.limits import MAX_GRID_SAMPLES

BUNNY = "stanford-bunny-range/bun000.ply"


def small_grid(*, periodic: bool = True, seed: int = 3) -> Grid:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(6, 7, 3)) * 10.0
    pts[1, 2] = np.nan
    pts[4, 0] = np.nan
    pts[5, 6] = np.nan
    return Grid(pts, periodic=periodic, units="mm", angles=np.arange(7) * 360 / 7, heights=np.arange(6) * 2.5)


def ply_bytes(
    *,
    fmt: str = "ascii",
    vertices: np.ndarray,
    entries: list[list[int]],
    rows: int,
    cols: int,
    extra_props: tuple[tuple[str, str], ...] = (),
    header_lines: tuple[str, ...] = ("obj_info is_cyberware_data 1",),
    nvert: int | None = None,
    nentries: int | None = None,
) -> bytes:
    """Build a range-grid PLY independently of the module under test.

    ``extra_props`` are (ply type, name) scalar properties written before x y z, filled with
    junk values that a correct reader must skip.
    """
    props = list(extra_props) + [("float", "x"), ("float", "y"), ("float", "z")]
    head = ["ply", f"format {fmt} 1.0", *header_lines, f"obj_info num_cols {cols}", f"obj_info num_rows {rows}"]
    head.append(f"element vertex {len(vertices) if nvert is None else nvert}")
    head += [f"property {t} {n}" for t, n in props]
    head.append(f"element range_grid {len(entries) if nentries is None else nentries}")
    head += ["property list uchar int vertex_indices", "end_header", ""]
    out = "\n".join(head).encode()
    types = {"float": "f4", "double": "f8", "uchar": "u1", "int": "i4", "short": "i2"}
    if fmt == "ascii":
        lines = []
        for i, v in enumerate(vertices):
            lines.append(" ".join([str(7 + i % 5)] * len(extra_props) + [repr(float(c)) for c in v]))
        lines += [" ".join(str(x) for x in [len(e), *e]) for e in entries]
        return out + ("\n".join(lines) + "\n").encode()
    order = "<" if fmt == "binary_little_endian" else ">"
    dt = np.dtype([(n, order + types[t]) for t, n in props])
    arr = np.zeros(len(vertices), dtype=dt)
    for _, n in extra_props:
        arr[n] = 7
    for k, n in enumerate("xyz"):
        arr[n] = vertices[:, k]
    body = bytearray(arr.tobytes())
    for e in entries:
        body += np.uint8(len(e)).tobytes() + np.array(e, dtype=order + "i4").tobytes()
    return out + bytes(body)


def tiny_ply(fmt: str = "ascii", **kw) -> bytes:
    """A 4 x 4 grid with 14 samples (two holes), vertices stored in reverse order."""
    rows, cols = 4, 4
    rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    full = np.stack([cc * 1.0, rr * 2.0, 0.25 * rr * cc], axis=-1).reshape(-1, 3)
    holes = {5, 10}
    order = [k for k in range(rows * cols) if k not in holes][::-1]
    vertices = full[order].astype(np.float32).astype(np.float64)
    where = {k: i for i, k in enumerate(order)}
    entries = [[] if k in holes else [where[k]] for k in range(rows * cols)]
    return ply_bytes(fmt=fmt, vertices=vertices, entries=entries, rows=rows, cols=cols, **kw)


def tiny_expected() -> np.ndarray:
    rr, cc = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    pts = np.stack([cc * 1.0, rr * 2.0, 0.25 * rr * cc], axis=-1).reshape(-1, 3).astype(np.float32).astype(np.float64)
    pts[[5, 10]] = np.nan
    return pts.reshape(4, 4, 3)


def write(tmp_path: Path, data: bytes, name: str = "g.ply") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


# -- round trips --------------------------------------------------------------------------------


@pytest.mark.parametrize("name,ascii", [("g.npz", False), ("g.ply", False), ("g.ply", True), ("G.PLY", False)])
@pytest.mark.parametrize("periodic", [False, True])
def test_round_trip_is_exact(tmp_path: Path, name: str, ascii: bool, periodic: bool) -> None:
    grid = small_grid(periodic=periodic)
    path = tmp_path / name
    write_grid(grid, path, ascii=ascii)
    back = read_grid(path)
    np.testing.assert_array_equal(back.points, grid.points)  # NaN positions equal too
    assert back.periodic is periodic
    assert back.units == "mm"
    if name.endswith("npz"):
        np.testing.assert_array_equal(back.angles, grid.angles)
        np.testing.assert_array_equal(back.heights, grid.heights)
    else:
        assert back.angles is None and back.heights is None
    assert [p.name for p in tmp_path.iterdir()] == [name], "no temporary file left behind"


def test_units_survive_and_can_be_overridden(tmp_path: Path) -> None:
    grid = Grid(small_grid().points, units="cm")
    for name in ("g.npz", "g.ply"):
        write_grid(grid, tmp_path / name)
        assert read_grid(tmp_path / name).units == "cm"
        assert read_grid(tmp_path / name, units="in").units == "in"


def test_write_replaces_atomically_and_keeps_old_file_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "g.npz"
    write_grid(small_grid(seed=1), path)
    first = path.read_bytes()
    write_grid(small_grid(seed=2), path)
    assert path.read_bytes() != first
    with pytest.raises(GridFileError, match="ascii"):
        write_grid(small_grid(), path, ascii=True)
    with pytest.raises(GridFileError, match="cannot write"):
        write_grid(small_grid(), tmp_path / "missing-dir" / "g.ply")


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("extra", [(), (("uchar", "intensity"), ("double", "confidence"), ("short", "flags"))])
def test_reads_every_ply_format_and_skips_other_properties(tmp_path: Path, fmt: str, extra) -> None:
    grid = read_grid(write(tmp_path, tiny_ply(fmt, extra_props=extra)))
    np.testing.assert_array_equal(grid.points, tiny_expected())
    assert grid.units == "m" and not grid.periodic


@pytest.mark.parametrize(
    "lines,expected",
    [
        (("obj_info is_cyberware_data 1",), "m"),
        (("obj_info is_cyberware_data 0",), "mm"),
        ((), "mm"),
        (("comment units cm", "obj_info is_cyberware_data 1"), "cm"),
        (("obj_info units in",), "in"),
    ],
)
def test_ply_units_rule(tmp_path: Path, lines, expected: str) -> None:
    assert read_grid(write(tmp_path, tiny_ply(header_lines=lines))).units == expected


# -- the real bunny ----------------------------------------------------------------------------


def test_stanford_bunny_range_grid(data_dir: Path) -> None:
    path = data_dir / BUNNY
    grid = read_grid(path)
    assert grid.shape == (400, 512)
    assert grid.valid_count == 40256
    assert grid.units == "m"
    assert not grid.periodic
    # independent reading: the file lists its vertices in grid order, so the valid samples in
    # row-major order are exactly the vertex lines; the non-empty entries are the "1 k" lines
    text = path.read_text().split("end_header\n", 1)[1].splitlines()
    vertices = np.loadtxt(text[:40256])
    np.testing.assert_array_equal(grid.points[grid.valid], vertices)
    nonempty = np.array([line.startswith("1 ") for line in text[40256:]])
    np.testing.assert_array_equal(grid.valid.ravel(), nonempty)
    # documented orientation: rows go up (mean y grows with the row index), columns go along +x
    rows = np.flatnonzero(grid.valid.any(axis=1))
    mean_y = np.array([grid.points[r, grid.valid[r], 1].mean() for r in rows])
    assert np.all(np.diff(mean_y) > 0)
    cols = np.flatnonzero(grid.valid.any(axis=0))
    mean_x = np.array([grid.points[grid.valid[:, c], c, 0].mean() for c in cols])
    assert np.all(np.diff(mean_x) > 0)


def test_bunny_round_trips_through_binary_ply(data_dir: Path, tmp_path: Path) -> None:
    grid = read_grid(data_dir / BUNNY)
    write_grid(grid, tmp_path / "b.ply")
    back = read_grid(tmp_path / "b.ply")
    np.testing.assert_array_equal(back.points, grid.points)
    assert back.units == "m"


# -- malformed PLY -----------------------------------------------------------------------------


def expect_error(path: Path, match: str) -> GridFileError:
    with pytest.raises(GridFileError, match=match) as info:
        read_grid(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    return info.value


def replace_header(data: bytes, old: str, new: str) -> bytes:
    head, body = data.split(b"end_header\n", 1)
    assert old.encode() in head
    return head.replace(old.encode(), new.encode(), 1) + b"end_header\n" + body


@pytest.mark.parametrize(
    "old,new,match",
    [
        ("ply\n", "plx\n", "not a PLY file"),
        ("format ascii 1.0", "format binary_middle_endian 1.0", "expected 'format"),
        ("format ascii 1.0", "format ascii 2.0", "expected 'format"),
        ("format ascii 1.0\n", "", "no 'format' line"),
        ("obj_info num_rows 4\n", "", "no 'obj_info num_rows'"),
        ("obj_info num_cols 4", "obj_info num_cols four", "num_cols' must be a positive integer"),
        ("obj_info num_cols 4", "obj_info num_cols 5", "range_grid has 16 entries, expected"),
        ("element range_grid 16", "element range_grid 15", "range_grid has 15 entries"),
        ("property float z\n", "", "must have properties x, y and z"),
        ("property float y", "property list uchar float y", "list properties in element 'vertex'"),
        ("property list uchar int vertex_indices", "property int vertex_indices", "exactly one list property"),
        ("list uchar int vertex_indices", "list uchar float vertex_indices", "integer count and index"),
        ("property float x", "property quad x", "expected 'property"),
        ("property float x", "property float x\nproperty float x", "duplicate property"),
        ("element vertex 14", "element vertex many", "expected 'element <name> <count>'"),
        ("obj_info is_cyberware_data 1", "bogus line", "unknown keyword 'bogus'"),
        ("obj_info is_cyberware_data 1", "obj_info periodic 2", "'obj_info periodic' must be 0 or 1"),
        ("element vertex 14", "element face 0\nelement vertex 14", "expected elements 'vertex' then 'range_grid'"),
    ],
)
def test_malformed_header(tmp_path: Path, old: str, new: str, match: str) -> None:
    expect_error(write(tmp_path, replace_header(tiny_ply(), old, new)), match)


def test_wrong_element_order(tmp_path: Path) -> None:
    data = tiny_ply()
    head, body = data.split(b"end_header\n")
    lines = head.decode().split("\n")
    v = lines.index("element vertex 14")
    g = lines.index("element range_grid 16")
    swapped = lines[:v] + lines[g : g + 2] + lines[v:g] + lines[g + 2 :]
    expect_error(write(tmp_path, "\n".join(swapped).encode() + b"end_header\n" + body), "'vertex' then 'range_grid'")


def test_header_without_end(tmp_path: Path) -> None:
    expect_error(write(tmp_path, tiny_ply().split(b"end_header")[0]), "no 'end_header'")
    expect_error(write(tmp_path, b"ply\nformat ascii 1.0\ncomment \xff\xfe\nend_header\n"), "not ASCII")


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_truncated_body(tmp_path: Path, fmt: str) -> None:
    data = tiny_ply(fmt)
    assert data.endswith(b"1 0\n") if fmt == "ascii" else True  # cut 1 would only drop the newline
    for cut in (2, 3, 6, 40) if fmt == "ascii" else (1, 3, 6, 40):
        expect_error(write(tmp_path, data[:-cut]), "truncated")


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_huge_lying_vertex_count_fails_fast_without_allocating(tmp_path: Path, fmt: str) -> None:
    path = write(tmp_path, replace_header(tiny_ply(fmt), "element vertex 14", f"element vertex {10**12}"))
    tracemalloc.start()
    try:  # refused by the sample limit before the body is read (was: by the body's size)
        expect_error(path, r"element vertex 1000000000000: the limit is 16000000")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 5_000_000


def test_huge_lying_grid_size_fails_fast(tmp_path: Path) -> None:
    data = tiny_ply("binary_little_endian")
    data = replace_header(data, "obj_info num_cols 4", "obj_info num_cols 1000000")
    data = replace_header(data, "obj_info num_rows 4", "obj_info num_rows 1000000")
    data = replace_header(data, "element range_grid 16", f"element range_grid {10**12}")
    expect_error(write(tmp_path, data), r"1000000 x 1000000 = 1000000000000 samples; the limit is 16000000")


@pytest.mark.parametrize(
    "fmt,declared,match",
    [
        ("ascii", 13, r"range_grid value b'0.0' \(token 39 of the body\) is not an integer"),
        ("ascii", 15, "range_grid entry 0 has list count 12"),
        # refused from the file size before the body is read (was: 52 bytes after the last entry)
        ("binary_little_endian", 13, "240 bytes after the header; its counts allow at most 236"),
    ],
)
def test_header_with_wrong_vertex_count(tmp_path: Path, fmt: str, declared: int, match: str) -> None:
    # 14 vertices present: the miscount shifts the range grid, which no longer parses cleanly
    path = write(tmp_path, replace_header(tiny_ply(fmt), "element vertex 14", f"element vertex {declared}"))
    expect_error(path, match)


def test_vertex_referenced_twice(tmp_path: Path) -> None:
    vertices, entries = build_entries([7])
    path = write(tmp_path, ply_bytes(vertices=vertices, entries=entries, rows=4, cols=4))
    expect_error(path, "vertex 7 is referenced by range_grid entries 3 and 7")


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_trailing_data(tmp_path: Path, fmt: str) -> None:
    extra = b"0\n" if fmt == "ascii" else b"\x00"
    expect_error(write(tmp_path, tiny_ply(fmt) + extra), "after the last range_grid entry")


def build_entries(bad: list[int]) -> tuple[np.ndarray, list[list[int]]]:
    vertices = tiny_expected().reshape(-1, 3)
    vertices = vertices[~np.isnan(vertices[:, 0])]
    entries: list[list[int]] = [[i] for i in range(14)] + [[], []]
    entries[3] = bad
    return vertices, entries


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize(
    "bad,match",
    [([1, 2], "list count 2"), ([14], "refers to vertex 14, expected 0..13"), ([-3], "refers to vertex -3")],
)
def test_bad_range_grid_entries(tmp_path: Path, fmt: str, bad: list[int], match: str) -> None:
    vertices, entries = build_entries(bad)
    data = ply_bytes(fmt=fmt, vertices=vertices, entries=entries, rows=4, cols=4)
    expect_error(write(tmp_path, data), match)


@pytest.mark.parametrize(
    "old,new,match",
    [
        (b"\n1 3\n", b"\n1 3.5\n", "is not an integer"),
        (b"\n1 3\n", b"\n-1 3\n", "list count -1"),
        (b" 0.75\n", b" abc\n", "vertex 2 property 'z': expected a number, got b'abc'"),
    ],
)
def test_bad_ascii_tokens(tmp_path: Path, old: bytes, new: bytes, match: str) -> None:
    head, body = tiny_ply().split(b"end_header\n")
    assert old in body
    expect_error(write(tmp_path, head + b"end_header\n" + body.replace(old, new, 1)), match)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_vertex(tmp_path: Path, value: float) -> None:
    vertices, entries = build_entries([3])
    vertices[5, 1] = value
    path = write(tmp_path, ply_bytes(vertices=vertices, entries=entries, rows=4, cols=4))
    expect_error(path, "vertex 5 .*non-finite")
    # an unreferenced non-finite vertex is harmless
    vertices, entries = build_entries([])
    vertices[3, 0] = value
    grid = read_grid(write(tmp_path, ply_bytes(vertices=vertices, entries=entries, rows=4, cols=4), "ok.ply"))
    assert grid.valid_count == 13


def test_all_empty_range_grid(tmp_path: Path) -> None:
    data = ply_bytes(vertices=np.zeros((0, 3)), entries=[[]] * 16, rows=4, cols=4)
    expect_error(write(tmp_path, data), "not a valid grid: the grid has no valid sample")


def test_too_small_range_grid(tmp_path: Path) -> None:
    data = ply_bytes(vertices=np.zeros((1, 3)), entries=[[0]] + [[]] * 8, rows=3, cols=3)
    expect_error(write(tmp_path, data), "at least 4 x 4")


def test_suffix_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(GridFileError, match="unsupported grid file suffix '.xyz'"):
        read_grid(tmp_path / "g.xyz")
    with pytest.raises(GridFileError, match="unsupported grid file suffix ''"):
        write_grid(small_grid(), tmp_path / "g")
    with pytest.raises(GridFileError, match="cannot read"):
        read_grid(tmp_path / "absent.ply")
    with pytest.raises(GridFileError, match="absent.npz: cannot read: No such file"):  # as for .ply (was: not a
        read_grid(tmp_path / "absent.npz")  # readable .npz archive)


# -- malformed npz -----------------------------------------------------------------------------


def npz(tmp_path: Path, **arrays) -> Path:
    path = tmp_path / "g.npz"
    np.savez(path, **arrays)
    return path


def good_arrays() -> dict:
    return {"points": small_grid().points, "periodic": np.array(True)}


@pytest.mark.parametrize(
    "change,match",
    [
        ({"points": None}, "missing array 'points'"),
        ({"periodic": None}, "missing array 'periodic'"),
        ({"periodic": np.array([True])}, "'periodic' must be a 0-d bool"),
        ({"periodic": np.array(2)}, "'periodic' must be a 0-d bool"),
        ({"units": np.array(5)}, "'units' must be a non-empty 0-d string"),
        ({"points": np.zeros((5, 5, 2))}, r"shape \(rows, cols, 3\)"),
        ({"points": np.zeros((5, 5))}, r"shape \(rows, cols, 3\)"),
        ({"points": np.full((5, 5, 3), np.nan)}, "no valid sample"),
        ({"points": np.zeros((3, 5, 3))}, "at least 4 x 4"),
        ({"points": np.array([[["a"] * 3] * 4] * 4)}, "real float array"),
        ({"angles": np.zeros(3)}, r"angles must be finite numbers of shape \(7,\)"),
    ],
)
def test_malformed_npz(tmp_path: Path, change: dict, match: str) -> None:
    arrays = good_arrays() | change
    path = npz(tmp_path, **{k: v for k, v in arrays.items() if v is not None})
    expect_error(path, match)


def test_npz_inf_and_partial_nan(tmp_path: Path) -> None:
    pts = small_grid().points.copy()
    pts[0, 0, 0] = np.inf
    expect_error(npz(tmp_path, points=pts, periodic=np.array(False)), "infinite")
    pts = small_grid().points.copy()
    pts[0, 0, 1] = np.nan
    expect_error(npz(tmp_path, points=pts, periodic=np.array(False)), "some but not all coordinates NaN")


def test_npz_refuses_pickles(tmp_path: Path) -> None:
    obj = np.empty((), dtype=object)
    obj[()] = {"evil": 1}
    expect_error(npz(tmp_path, points=small_grid().points, periodic=obj), "Python objects")


def test_npz_not_a_zip_and_truncated(tmp_path: Path) -> None:
    expect_error(write(tmp_path, b"this is not a zip archive", "g.npz"), "not a readable .npz")
    path = tmp_path / "full.npz"
    write_grid(small_grid(), path)
    data = path.read_bytes()
    expect_error(write(tmp_path, data[: len(data) // 2], "g.npz"), "g.npz")


def test_npz_lying_array_header(tmp_path: Path) -> None:
    # a stored member whose .npy header claims a huge shape: refused before allocating
    path = tmp_path / "g.npz"
    np.savez(path, points=small_grid().points, periodic=np.array(True))
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    raw = members["points.npy"]
    hlen = int.from_bytes(raw[8:10], "little")
    header = raw[10 : 10 + hlen].replace(b"(6, 7, 3)", b"(9999999999, 7, 3)").rstrip(b" \n")
    members["points.npy"] = raw[:10] + header.ljust(hlen - 1) + b"\n" + raw[10 + hlen :]
    with zipfile.ZipFile(path, "w") as zf:
        for name, blob in members.items():
            zf.writestr(name, blob)
    tracemalloc.start()
    try:
        expect_error(path, "declares shape")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 5_000_000


# -- limits (issue 13): every failing input of the issue, refused with one line naming the file, --
# -- the field and the limit, before anything the file asks for is allocated ----------------------


def test_5000_digit_counts_in_a_ply_header_are_refused(tmp_path: Path) -> None:
    # issue 13: ValueError (int max str digits) from 'element vertex' and 'obj_info num_rows'
    huge = "9" * 5000
    expect_error(write(tmp_path, replace_header(tiny_ply(), "element vertex 14", f"element vertex {huge}")),
                 r"header line 6: expected 'element <name> <count>' with a count of at most 18 digits, "
                 r"got 'element vertex 9999")
    expect_error(write(tmp_path, replace_header(tiny_ply(), "obj_info num_rows 4", f"obj_info num_rows {huge}")),
                 r"'obj_info num_rows' must be a positive integer of at most 18 digits, got '9999")


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_a_grid_larger_than_the_sample_limit_is_refused_from_its_header(tmp_path: Path, fmt: str) -> None:
    side = 4001  # 16 008 001 samples
    data = replace_header(tiny_ply(fmt), "obj_info num_rows 4", f"obj_info num_rows {side}")
    data = replace_header(data, "obj_info num_cols 4", f"obj_info num_cols {side}")
    data = replace_header(data, "element range_grid 16", f"element range_grid {side * side}")
    expect_error(write(tmp_path, data), f"{side} x {side} = {side * side} samples; the limit is {MAX_GRID_SAMPLES}")


def test_a_huge_range_grid_index_is_refused(tmp_path: Path) -> None:
    # issue 13: an ASCII index of 99999999999999999999 ended in StopIteration
    data = tiny_ply().replace(b"\n1 0\n", b"\n1 99999999999999999999\n", 1)
    expect_error(write(tmp_path, data),
                 r"range_grid value b'99999999999999999999' \(token \d+ of the body\) is not an integer of at most 64")


def test_an_overlong_ascii_value_is_refused(tmp_path: Path) -> None:
    data = tiny_ply().replace(b"\n1 0\n", b"\n1 " + b"0" * 65 + b"\n", 1)
    expect_error(write(tmp_path, data), r"body value \d+ has 65 characters; the limit is 64")


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_a_valid_ply_followed_by_100_mb_is_refused_unread(tmp_path: Path, fmt: str) -> None:
    # issue 13: 100 MB of zeros after a valid PLY peaked at 3 GB RSS before the refusal
    path = write(tmp_path, tiny_ply(fmt))
    size = path.stat().st_size
    with open(path, "r+b") as fh:
        fh.truncate(size + 100_000_000)  # sparse zeros
    tracemalloc.start()
    try:
        expect_error(path, r"100000\d\d\d bytes after the header; its counts allow at most \d+")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4_000_000  # the 1 MiB header read and little else


def _corrupt_npz(tmp_path: Path) -> Path:
    path = tmp_path / "g.npz"
    write_grid(small_grid(), path)
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("points.npy")
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data = bytearray(path.read_bytes())
    for k in range(start + 40, start + 80):  # inside the deflate stream of 'points'
        data[k] ^= 0x5A
    path.write_bytes(bytes(data))
    return path


def test_a_corrupted_npz_is_refused(tmp_path: Path) -> None:
    # issue 13: zlib.error from a damaged deflate stream
    expect_error(_corrupt_npz(tmp_path), r"member 'points.npy' is not a readable array")


def test_an_npz_member_declaring_more_than_a_grid_is_refused(tmp_path: Path) -> None:
    # within the deflate ratio, but more samples than the limit: refused before it is inflated
    path = tmp_path / "g.npz"
    np.savez_compressed(path, points=np.zeros((4100, 4100, 3), np.float32), periodic=np.array(False))
    expect_error(path, r"member 'points.npy' declares shape \(4100, 4100, 3\) float32; the limit is 48000000 items")


def _npz(tmp_path: Path, points: np.ndarray) -> Path:
    path = tmp_path / "g.npz"
    np.savez(path, points=points, periodic=np.array(False))
    return path


def test_a_grid_of_identical_points_is_refused(tmp_path: Path) -> None:
    # issue 13: fit ended in the preview with a NaN turned to int
    expect_error(_npz(tmp_path, np.full((6, 7, 3), 12.5)),
                 r"points: the samples span 0 mm \(bounding-box diagonal\); the limit is at least 1.25e-08")


def test_coordinates_beyond_the_limit_are_refused(tmp_path: Path) -> None:
    # issue 13: the grid x 1e305 ended in LinAlgError
    expect_error(_npz(tmp_path, small_grid().points * 1e305), r"points: a coordinate of .*e\+306 mm; the limit is 1e\+12")


def test_a_tiny_object_far_from_the_origin_is_refused(tmp_path: Path) -> None:
    points = small_grid().points * 1e-6 + 1e5  # a 90 nm object 100 m away: float64 keeps 6 digits of it
    expect_error(_npz(tmp_path, points), r"the samples span 9.04e-05 mm .*the limit is at least 0.0001 ")


def test_the_limits_leave_real_grids_alone(tmp_path: Path, data_dir: Path) -> None:
    bunny = read_grid(data_dir / "stanford-bunny-range" / "bun000.ply")
    assert bunny.units == "m" and 0.1 < bunny.extent() < 0.3
    path = tmp_path / "far.npz"
    write_grid(Grid(small_grid().points * 1e-3 + 1e3), path)  # a 50 um object 1 m away: fine
    assert read_grid(path).extent() > 0


@pytest.mark.parametrize("kind", ["directory", "FIFO"])
def test_a_grid_file_that_is_not_a_regular_file_is_refused(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "g.ply"
    if kind == "directory":
        path.mkdir()
    else:
        os.mkfifo(path)  # reading it would block
    with pytest.raises(GridFileError, match="not a regular file"):
        read_grid(path)
