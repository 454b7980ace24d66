"""Reading and writing grids: ``.npz`` archives and Stanford/Cyberware range-grid PLY files.

``.npz``
    Arrays ``points`` (R, C, 3) float (NaN where there is no sample) and ``periodic`` (0-d bool);
    optional ``units`` (0-d str), ``angles`` (C,), ``heights`` (R,) and ``viewpoints`` (C, 3).
    Read without pickles, with
    every member's declared size checked against the archive before anything is allocated.

Range-grid PLY (the Stanford 3D Scanning Repository's range images)
    ``obj_info num_cols C`` and ``obj_info num_rows R`` in the header, ``element vertex N``
    (``x y z`` plus any other scalar properties, which are skipped), then
    ``element range_grid R*C`` with one list property (``list uchar int vertex_indices``): in
    row-major order, each entry is empty (no sample) or one vertex index. ``ascii``,
    ``binary_little_endian`` and ``binary_big_endian`` are read; ASCII bodies are read as a token
    stream, as the PLY format allows.

    Orientation: row ``r`` of the file's range grid is row ``r`` of the grid, column ``c`` is column
    ``c``; nothing is flipped. In the Stanford scans row 0 is the bottom of the object (the rows'
    mean ``y``, the vertical axis of those scans, increases with the row index: bun000.ply goes
    from y = 0.036 m at its first non-empty row to 0.188 m at its last) and the column index
    increases with ``x``. So the rows run along the height, as the grid contract wants.

    Units: an ``obj_info units X`` or ``comment units X`` header line; else ``"m"`` for Cyberware
    data (``obj_info is_cyberware_data 1``: the Stanford range scans are in metres); else
    ``"mm"``. ``obj_info periodic 1`` (written by :func:`write_grid` for periodic grids, not part
    of the Stanford files) marks a periodic grid. Angles and heights are not stored in PLY.

Every malformed file raises :class:`~lasersurf.fitting.errors.GridFileError` naming the file and what was
expected. The limits of :mod:`lasersurf.fitting.limits` are enforced first: a regular file, header
counts of at most 18 digits, at most 16 M samples, a file no larger than its header's counts allow
(read only after that check), npz members no larger than a grid of that size, coordinates within
1e12 and samples spanning a real extent. Header counts are checked against the file's size
(binary) or number of values (ASCII) before anything is allocated; then every range_grid list
count must be 0 or 1, every index must
name an existing vertex, no vertex may sit in two grid cells, referenced vertices must be finite and
the body must end exactly after the last entry. A binary body carries no redundancy, so a header
that overstates the vertex count slightly can still parse into a consistent (wrong) grid; such a
lie is caught only when the shifted bytes break one of these rules, as they almost always do.
"""

from __future__ import annotations

import os
import stat
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.fitting.errors import GridError, GridFileError
from lasersurf.fitting.grid import Grid
from lasersurf.fitting.limits import (
    MAX_ASCII_TOKEN,
    MAX_ASCII_VALUE_BYTES,
    MAX_COORDINATE,
    MAX_COUNT_DIGITS,
    MAX_DEFLATE_RATIO,
    MAX_GRID_SAMPLES,
    MAX_PLY_HEADER,
    MAX_UNITS_CHARS,
    MIN_EXTENT,
    MIN_RELATIVE_EXTENT,
)

PathLike = str | os.PathLike[str]

#: Marks a stream position where no list count fits (the stream ends first).
NO_COUNT = -(1 << 62)

PLY_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def read_grid(path: PathLike, *, units: str | None = None) -> Grid:
    """Read a grid from a ``.npz`` archive or a range-grid ``.ply`` file (chosen by suffix).

    Parameters
    ----------
    path : path-like
        The file.
    units : str, optional
        Length unit of the points, overriding what the file says (or implies).

    Returns
    -------
    Grid

    Raises
    ------
    GridFileError
        Unknown suffix, unreadable, truncated or inconsistent file, or arrays that do not make a
        valid grid.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".ply"):
        raise GridFileError(f"{path}: unsupported grid file suffix {suffix!r}, expected '.npz' or '.ply'")
    if units is not None and (not isinstance(units, str) or not units):
        raise GridFileError(f"{path}: units must be a non-empty string, got {units!r}")
    try:
        info = path.stat()
    except OSError as exc:
        raise GridFileError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if not stat.S_ISREG(info.st_mode):
        raise GridFileError(f"{path}: not a regular file (a directory, FIFO or device); expected a grid file")
    try:
        if suffix == ".npz":
            return _read_npz(path, units)
        return _read_ply(path, info.st_size, units)
    except OSError as exc:
        raise GridFileError(f"{path}: cannot read: {exc.strerror or exc}") from exc


def write_grid(grid: Grid, path: PathLike, *, ascii: bool = False) -> None:
    """Write a grid to ``.npz`` or range-grid ``.ply`` (chosen by suffix), atomically.

    Parameters
    ----------
    grid : Grid
    path : path-like
        Target file; a temporary file in the same folder is renamed over it when complete.
    ascii : bool
        PLY only: write ``format ascii 1.0`` instead of ``binary_little_endian``.

    Raises
    ------
    GridFileError
        Unknown suffix, ``ascii`` with ``.npz``, or the folder cannot be written.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".ply"):
        raise GridFileError(f"{path}: unsupported grid file suffix {suffix!r}, expected '.npz' or '.ply'")
    if ascii and suffix == ".npz":
        raise GridFileError(f"{path}: ascii=True applies to .ply files only")
    try:
        if suffix == ".npz":
            _write_npz(grid, path)
        else:
            _write_ply(grid, path, ascii=ascii)
    except OSError as exc:
        raise GridFileError(f"{path}: cannot write: {exc.strerror or exc}") from exc


def _make_grid(path: Path, **kwargs) -> Grid:
    try:
        grid = Grid(**kwargs)
    except (GridError, TypeError, ValueError) as exc:
        raise GridFileError(f"{path}: not a valid grid: {exc}") from exc
    if len(grid.units) > MAX_UNITS_CHARS:
        raise GridFileError(f"{path}: units: {len(grid.units)} characters; the limit is {MAX_UNITS_CHARS}")
    pts = grid.points[grid.valid]
    big = float(np.abs(pts).max())
    if big > MAX_COORDINATE:
        raise GridFileError(f"{path}: points: a coordinate of {big:.3g} {grid.units}; the limit is {MAX_COORDINATE:g}")
    extent = grid.extent()
    least = max(MIN_EXTENT, MIN_RELATIVE_EXTENT * big)
    if not extent >= least:
        raise GridFileError(
            f"{path}: points: the samples span {extent:.3g} {grid.units} (bounding-box diagonal); the limit is at "
            f"least {least:.3g} (max({MIN_EXTENT:g}, {MIN_RELATIVE_EXTENT:g} x the largest coordinate)): "
            "nothing to fit"
        )
    return grid


# -- npz ---------------------------------------------------------------------------------------

NPZ_ARRAYS = ("points", "periodic", "units", "angles", "heights", "viewpoints")
_NPZ_ITEMS = {"points": 3 * MAX_GRID_SAMPLES, "angles": MAX_GRID_SAMPLES, "heights": MAX_GRID_SAMPLES,
              "viewpoints": 3 * MAX_GRID_SAMPLES}


def _read_npz(path: Path, units: str | None) -> Grid:
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, NotImplementedError) as exc:  # a zip version 6.4
        raise GridFileError(f"{path}: not a readable .npz (zip) archive: {exc}") from exc
    with archive:
        size = path.stat().st_size
        members = {info.filename[:-4]: info for info in archive.infolist() if info.filename.endswith(".npy")}
        for required in ("points", "periodic"):
            if required not in members:
                raise GridFileError(
                    f"{path}: missing array {required!r}; expected points (R, C, 3) and periodic (0-d bool), "
                    f"got {sorted(members)}"
                )
        arrays = {key: _read_npy_member(path, archive, members[key], size) for key in NPZ_ARRAYS if key in members}

    periodic = arrays["periodic"]
    if periodic.shape != () or not (
        periodic.dtype == np.bool_ or (periodic.dtype.kind in "iu" and int(periodic) in (0, 1))
    ):
        raise GridFileError(f"{path}: 'periodic' must be a 0-d bool, got shape {periodic.shape} dtype {periodic.dtype}")
    file_units = "mm"
    if "units" in arrays:
        value = arrays["units"]
        if value.shape != () or value.dtype.kind != "U" or not str(value):
            raise GridFileError(
                f"{path}: 'units' must be a non-empty 0-d string, "
                f"got shape {value.shape} dtype {value.dtype}"
            )
        file_units = str(value)
    points = arrays["points"]
    if points.dtype.kind not in "fiu":
        raise GridFileError(f"{path}: 'points' must be a real float array, got dtype {points.dtype}")
    return _make_grid(
        path,
        points=points,
        periodic=bool(periodic),
        units=units or file_units,
        angles=arrays.get("angles"),
        heights=arrays.get("heights"),
        viewpoints=arrays.get("viewpoints"),
    )


def _read_npy_member(path: Path, archive: zipfile.ZipFile, info: zipfile.ZipInfo, archive_size: int) -> np.ndarray:
    """Read one ``.npy`` member after checking its declared sizes against the archive."""
    name = info.filename
    plausible = info.compress_size <= archive_size and (
        info.file_size == info.compress_size
        if info.compress_type == zipfile.ZIP_STORED
        else info.file_size <= MAX_DEFLATE_RATIO * info.compress_size + 1024
    )
    if not plausible:
        raise GridFileError(
            f"{path}: member {name!r} declares {info.file_size} bytes ({info.compress_size} stored), "
            f"inconsistent with an archive of {archive_size} bytes"
        )
    try:
        with archive.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                raise GridFileError(f"{path}: member {name!r} has unsupported .npy version {version}")
            if dtype.hasobject:
                raise GridFileError(f"{path}: member {name!r} holds Python objects; only plain arrays are read")
            items = int(np.prod(shape, dtype=object))
            most = _NPZ_ITEMS.get(name[:-4], 1)
            if items > most or (dtype.kind == "U" and dtype.itemsize > 4 * MAX_UNITS_CHARS):
                raise GridFileError(
                    f"{path}: member {name!r} declares shape {shape} {dtype}; the limit is {most} items "
                    f"({MAX_GRID_SAMPLES} samples) of at most {MAX_UNITS_CHARS} characters"
                )
            declared = items * dtype.itemsize
            if declared > info.file_size:
                raise GridFileError(
                    f"{path}: member {name!r} declares shape {shape} {dtype} ({declared} bytes) "
                    f"but holds only {info.file_size} bytes"
                )
        with archive.open(info) as fh:
            return np.lib.format.read_array(fh, allow_pickle=False)
    except GridFileError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError) as exc:
        raise GridFileError(f"{path}: member {name!r} is not a readable array: {exc}") from exc


def _write_npz(grid: Grid, path: Path) -> None:
    arrays = {
        "points": np.asarray(grid.points, dtype=np.float64),
        "periodic": np.array(bool(grid.periodic)),
        "units": np.array(str(grid.units)),
    }
    if grid.angles is not None:
        arrays["angles"] = np.asarray(grid.angles, dtype=np.float64)
    if grid.heights is not None:
        arrays["heights"] = np.asarray(grid.heights, dtype=np.float64)
    if grid.viewpoints is not None:
        arrays["viewpoints"] = np.asarray(grid.viewpoints, dtype=np.float64)
    with atomic_write(path) as fh:
        np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds as its allow_pickle


# -- PLY: header -------------------------------------------------------------------------------


@dataclass
class _Property:
    name: str
    dtype: str  # numpy type code without byte order, e.g. "f4"
    count_dtype: str | None = None  # set for list properties


@dataclass
class _Element:
    name: str
    count: int
    properties: list[_Property] = field(default_factory=list)


@dataclass
class _Header:
    format: str
    elements: list[_Element]
    obj_info: dict[str, str]
    comments: list[str]
    body_offset: int


def _parse_ply_header(path: Path, data: bytes) -> _Header:
    def fail(msg: str) -> GridFileError:
        return GridFileError(f"{path}: {msg}")

    if not (data.startswith(b"ply\n") or data.startswith(b"ply\r\n")):
        raise fail("not a PLY file: expected 'ply' on the first line")
    fmt: str | None = None
    elements: list[_Element] = []
    obj_info: dict[str, str] = {}
    comments: list[str] = []
    offset = data.index(b"\n") + 1
    lineno = 1
    while True:
        nl = data.find(b"\n", offset, MAX_PLY_HEADER)
        if nl < 0:
            if len(data) < MAX_PLY_HEADER:
                raise fail("truncated header: no 'end_header' line")
            raise fail(f"no 'end_header' line within the first {MAX_PLY_HEADER} bytes")
        raw, offset = data[offset:nl], nl + 1
        lineno += 1
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise fail(f"header line {lineno} is not ASCII text") from None
        words = line.split()
        if not words:
            continue
        key = words[0]
        if key == "end_header":
            break
        if key == "format":
            if len(words) != 3 or words[1] not in PLY_FORMATS or words[2] != "1.0":
                raise fail(
                    f"header line {lineno}: expected 'format ascii|binary_little_endian|binary_big_endian "
                    f"1.0', got {line!r}"
                )
            fmt = words[1]
        elif key == "comment":
            comments.append(line[len("comment") :].strip())
        elif key == "obj_info":
            rest = line[len("obj_info") :].strip().split(None, 1)
            if rest:
                obj_info[rest[0]] = rest[1].strip() if len(rest) > 1 else ""
        elif key == "element":
            count = _count(words[2]) if len(words) == 3 else None
            if count is None:
                shown = line if len(line) <= 80 else line[:77] + "..."
                raise fail(f"header line {lineno}: expected 'element <name> <count>' with a count of at most "
                           f"{MAX_COUNT_DIGITS} digits, got {shown!r}")
            elements.append(_Element(words[1], count))
        elif key == "property":
            if not elements:
                raise fail(f"header line {lineno}: 'property' before any 'element'")
            if len(words) == 5 and words[1] == "list":
                if words[2] not in PLY_TYPES or words[3] not in PLY_TYPES:
                    raise fail(f"header line {lineno}: unknown list property types in {line!r}")
                prop = _Property(words[4], PLY_TYPES[words[3]], PLY_TYPES[words[2]])
            elif len(words) == 3 and words[1] in PLY_TYPES:
                prop = _Property(words[2], PLY_TYPES[words[1]])
            else:
                raise fail(
                    f"header line {lineno}: expected 'property <type> <name>' "
                    f"or 'property list <type> <type> <name>', got {line!r}"
                )
            if any(p.name == prop.name for p in elements[-1].properties):
                raise fail(f"header line {lineno}: duplicate property {prop.name!r} in element {elements[-1].name!r}")
            elements[-1].properties.append(prop)
        else:
            raise fail(f"header line {lineno}: unknown keyword {key!r}")
    if fmt is None:
        raise fail("header has no 'format' line")
    return _Header(fmt, elements, obj_info, comments, offset)


def _count(text: str) -> int | None:
    """A header count: ASCII digits, at most :data:`MAX_COUNT_DIGITS` of them (None otherwise)."""
    if not (text.isascii() and text.isdigit()) or len(text) > MAX_COUNT_DIGITS:
        return None
    return int(text)


def _header_int(path: Path, header: _Header, key: str) -> int:
    value = header.obj_info.get(key)
    if value is None:
        raise GridFileError(
            f"{path}: header has no 'obj_info {key}' line; "
            f"a range-grid PLY needs num_rows and num_cols"
        )
    count = _count(value)
    if count is None or count < 1:
        raise GridFileError(
            f"{path}: 'obj_info {key}' must be a positive integer of at most {MAX_COUNT_DIGITS} digits, "
            f"got {value[:40]!r}{'...' if len(value) > 40 else ''}"
        )
    return count


def _check_ply_size(path: Path, header: _Header, size: int) -> None:
    """The grid size and the file size within what the header's counts allow (before reading the body)."""
    counts = {e.name: e.count for e in header.elements}
    rows, cols = (_header_int(path, header, key) for key in ("num_rows", "num_cols"))
    if rows * cols > MAX_GRID_SAMPLES:
        raise GridFileError(f"{path}: obj_info num_rows x num_cols = {rows} x {cols} = {rows * cols} samples; "
                            f"the limit is {MAX_GRID_SAMPLES}")
    for name, count in counts.items():
        if count > MAX_GRID_SAMPLES:
            raise GridFileError(f"{path}: element {name} {count}: the limit is {MAX_GRID_SAMPLES}")
    values = sum(e.count * len(e.properties) for e in header.elements)
    lists = sum(e.count for e in header.elements for p in e.properties if p.count_dtype is not None)
    if header.format == "ascii":  # a list entry holds its count and (in a range grid) at most one index
        most = (values + lists) * MAX_ASCII_VALUE_BYTES + 1024
        why = f"{values + lists} values of at most {MAX_ASCII_VALUE_BYTES} bytes each"
    else:
        item = {p.name: np.dtype(p.dtype).itemsize + (np.dtype(p.count_dtype).itemsize if p.count_dtype else 0)
                for e in header.elements for p in e.properties}
        most = sum(e.count * sum(item[p.name] for p in e.properties) for e in header.elements)
        why = "its elements with every list of length one"
    body = size - header.body_offset
    if body > most:
        raise GridFileError(f"{path}: {body} bytes after the header; its counts allow at most {most} ({why}): "
                            "the header declares fewer than the file holds")


def _ply_units(header: _Header) -> str:
    if header.obj_info.get("units"):
        return header.obj_info["units"].split()[0]
    for comment in header.comments:
        words = comment.split()
        if len(words) >= 2 and words[0] == "units":
            return words[1]
    if header.obj_info.get("is_cyberware_data", "0").strip() == "1":
        return "m"
    return "mm"


# -- PLY: body ---------------------------------------------------------------------------------


def _walk_lists(counts: np.ndarray, head: int, item: int, entries: int) -> tuple[np.ndarray, int]:
    """Start positions of ``entries`` consecutive list entries in a stream, without a Python loop.

    An entry starting at position ``p`` holds its count ``counts[p]`` and then that many items, so
    it ends at ``p + head + counts[p] * item``. The chain of starts is followed by pointer doubling:
    ``log2(entries)`` vectorised passes over the stream.

    Parameters
    ----------
    counts : (n,) int
        Count that an entry starting at each position would have; :data:`NO_COUNT` where no count
        fits before the end of the stream. Counts outside 0..1 are followed as 2 (the caller
        reports them as errors).
    head, item : int
        Size of a count and of an item, in stream units.
    entries : int
        Number of entries to follow.

    Returns
    -------
    starts : (entries,) int
        Start of each entry; ``>= n`` where the stream ran out.
    end : int
        Position just after the last entry (``> n`` if it overflowed).
    """
    n = len(counts)
    itype = np.int32 if n + 2 < np.iinfo(np.int32).max // max(head + item, 2) else np.int64
    raw = np.arange(n, dtype=np.int64) + head + np.where((counts >= 0) & (counts <= 1), counts, 2) * item
    raw[counts == NO_COUNT] = n + 1
    nxt: npt.NDArray[np.signedinteger[Any]] = np.empty(n + 2, dtype=itype)
    nxt[:n] = np.minimum(raw, n + 1)
    nxt[n:] = n + 1  # a start at n (stream exhausted) or beyond leads nowhere
    starts: npt.NDArray[np.signedinteger[Any]] = np.zeros(1, dtype=itype)
    jump = nxt  # jump == nxt applied len(starts) times
    while len(starts) < entries:
        take = min(len(starts), entries - len(starts))
        starts = np.concatenate([starts, jump[starts[:take]]])
        if len(starts) < entries:
            jump = jump[jump]
    return starts.astype(np.int64), int(nxt[starts[-1]])


def _read_ply(path: Path, size: int, units: str | None) -> Grid:
    def fail(msg: str) -> GridFileError:
        return GridFileError(f"{path}: {msg}")

    with open(path, "rb") as fh:
        data = fh.read(MAX_PLY_HEADER)
        header = _parse_ply_header(path, data)
        rows, cols = _check_ply_header(path, header)
        _check_ply_size(path, header, size)  # before the body is read: its size follows from the header
        data += fh.read()

    vertex, grid_el = header.elements
    vprops, gprop = vertex.properties, grid_el.properties[0]
    periodic_flag = header.obj_info.get("periodic", "0").strip()
    nvert, entries = vertex.count, grid_el.count
    order = PLY_FORMATS[header.format]
    if header.format == "ascii":
        xyz, index = _read_ascii_body(path, data[header.body_offset :], vprops, nvert, entries)
    else:
        xyz, index = _read_binary_body(path, data, header.body_offset, vprops, gprop, order, nvert, entries)
    return _ply_grid(path, header, xyz, index, rows, cols, units)


def _check_ply_header(path: Path, header: _Header) -> tuple[int, int]:
    """A range-grid PLY's elements and properties; returns (rows, cols)."""

    def fail(msg: str) -> GridFileError:
        return GridFileError(f"{path}: {msg}")

    names = [e.name for e in header.elements]
    if names != ["vertex", "range_grid"]:
        raise fail(f"expected elements 'vertex' then 'range_grid' (in that order, nothing else), got {names}")
    vertex, grid_el = header.elements
    vprops = vertex.properties
    if any(p.count_dtype is not None for p in vprops):
        raise fail("list properties in element 'vertex' are not supported; expected scalar properties")
    pnames = [p.name for p in vprops]
    if not {"x", "y", "z"} <= set(pnames):
        raise fail(f"element 'vertex' must have properties x, y and z, got {pnames}")
    if len(grid_el.properties) != 1 or grid_el.properties[0].count_dtype is None:
        raise fail("element 'range_grid' must have exactly one list property (list uchar int vertex_indices)")
    gprop = grid_el.properties[0]
    assert gprop.count_dtype is not None
    if gprop.count_dtype[0] not in "iu" or gprop.dtype[0] not in "iu":
        raise fail(
            f"range_grid list must have integer count and index "
            f"types, got {gprop.count_dtype} and {gprop.dtype}"
        )
    rows = _header_int(path, header, "num_rows")
    cols = _header_int(path, header, "num_cols")
    if grid_el.count != rows * cols:
        raise fail(
            f"element range_grid has {grid_el.count} entries, expected "
            f"num_rows x num_cols = {rows} x {cols} = {rows * cols}"
        )
    periodic_flag = header.obj_info.get("periodic", "0").strip()
    if periodic_flag not in ("0", "1"):
        raise fail(f"'obj_info periodic' must be 0 or 1, got {periodic_flag!r}")
    return rows, cols


def _ply_grid(path: Path, header: _Header, xyz: np.ndarray, index: np.ndarray, rows: int, cols: int,
              units: str | None) -> Grid:
    """The grid of a range-grid PLY's vertices and entries, after checking the indices."""

    def fail(msg: str) -> GridFileError:
        return GridFileError(f"{path}: {msg}")

    nvert, entries = header.elements[0].count, header.elements[1].count
    periodic_flag = header.obj_info.get("periodic", "0").strip()
    valid = index >= 0
    bad = valid & (index >= nvert)
    if bad.any() or (index < -1).any():
        k = int(np.flatnonzero(bad | (index < -1))[0])
        raise fail(
            f"range_grid entry {k} (row {k // cols}, column {k % cols}) "
            f"refers to vertex {int(index[k])}, expected 0..{nvert - 1}"
        )
    used = np.sort(index[valid])
    repeated = used[1:][used[1:] == used[:-1]]
    if len(repeated):
        cells = np.flatnonzero(index == repeated[0])
        raise fail(
            f"vertex {int(repeated[0])} is referenced by range_grid entries {int(cells[0])} and {int(cells[1])}; "
            "expected each vertex in at most one grid cell"
        )
    points = np.full((entries, 3), np.nan)
    points[valid] = xyz[index[valid]]
    finite = np.isfinite(points[valid]).all(axis=1)
    if not finite.all():
        k = int(np.flatnonzero(valid)[np.flatnonzero(~finite)[0]])
        raise fail(f"vertex {int(index[k])} (range_grid row {k // cols}, column {k % cols}) has non-finite coordinates")
    return _make_grid(
        path,
        points=points.reshape(rows, cols, 3),
        periodic=periodic_flag == "1",
        units=units or _ply_units(header),
    )


def _read_ascii_body(
    path: Path, body: bytes, vprops: list[_Property], nvert: int, entries: int
) -> tuple[np.ndarray, np.ndarray]:
    tokens = body.split()
    longest = max(map(len, tokens), default=0)
    if longest > MAX_ASCII_TOKEN:
        k = next(i for i, t in enumerate(tokens) if len(t) == longest)
        raise GridFileError(f"{path}: body value {k} has {longest} characters; the limit is {MAX_ASCII_TOKEN}")
    nprop = len(vprops)
    nvalues = nvert * nprop
    if len(tokens) < nvalues + entries:
        raise GridFileError(
            f"{path}: truncated body or lying header: {nvert} vertices x {nprop} properties and {entries} range_grid "
            f"entries need at least {nvalues + entries} values, the file has {len(tokens)}"
        )
    try:
        values = np.array(tokens[:nvalues]).astype(np.float64).reshape(nvert, nprop)
    except ValueError:
        k = next(i for i, t in enumerate(tokens[:nvalues]) if not _is_float(t))
        raise GridFileError(
            f"{path}: vertex {k // nprop} property {vprops[k % nprop].name!r}: "
            f"expected a number, got {tokens[k][:40]!r}"
        ) from None
    pnames = [p.name for p in vprops]
    xyz = values[:, [pnames.index("x"), pnames.index("y"), pnames.index("z")]]

    rest = tokens[nvalues : nvalues + 2 * entries]  # an entry is at most "1 <index>"
    try:
        ints = np.array(rest).astype(np.int64)
    except (ValueError, OverflowError):
        k = next(i for i, t in enumerate(rest) if not _is_int(t))
        raise GridFileError(
            f"{path}: range_grid value {rest[k][:40]!r} (token "
            f"{nvalues + k} of the body) is not an integer of at most 64 bits"
        ) from None
    starts, end = _walk_lists(ints, 1, 1, entries)
    index = _entries_to_index(path, starts, ints, len(rest), lambda at: ints[at], head=1, item=1)
    trailing = len(tokens) - (nvalues + end)
    if trailing:
        raise GridFileError(
            f"{path}: {trailing} values after the last range_grid entry; "
            f"the header declares fewer than the file holds"
        )
    return xyz, index


def _read_binary_body(
    path: Path,
    data: bytes,
    offset: int,
    vprops: list[_Property],
    gprop: _Property,
    order: str,
    nvert: int,
    entries: int,
) -> tuple[np.ndarray, np.ndarray]:
    vdtype = np.dtype([(p.name, order + p.dtype) for p in vprops])
    assert gprop.count_dtype is not None  # a list property
    head, item = np.dtype(gprop.count_dtype).itemsize, np.dtype(gprop.dtype).itemsize
    available = len(data) - offset
    need = nvert * vdtype.itemsize + entries * head
    if available < need:
        raise GridFileError(
            f"{path}: truncated body or lying header: {nvert} vertices of {vdtype.itemsize} bytes and {entries} "
            f"range_grid entries need at least {need} bytes after the header, the file has {available}"
        )
    vertices = np.frombuffer(data, dtype=vdtype, count=nvert, offset=offset)
    xyz = np.stack([vertices["x"], vertices["y"], vertices["z"]], axis=1).astype(np.float64)
    start = offset + nvert * vdtype.itemsize
    n = len(data) - start
    # the count an entry starting at each byte would have (overlapping, unaligned reads)
    counts = np.full(n, NO_COUNT, dtype=np.int64)
    if n >= head:
        cview = np.ndarray((n - head + 1,), dtype=order + gprop.count_dtype, buffer=data, offset=start, strides=(1,))
        counts[: n - head + 1] = cview
    stream = np.frombuffer(data, dtype=np.uint8, offset=start)
    itype = np.dtype(order + gprop.dtype)

    def items_at(at: np.ndarray) -> np.ndarray:
        raw = stream[at[:, None] + np.arange(item)]
        return np.ascontiguousarray(raw).view(itype).ravel().astype(np.int64)

    starts, end = _walk_lists(counts, head, item, entries)
    index = _entries_to_index(path, starts, counts, n, items_at, head=head, item=item)
    if end != n:
        raise GridFileError(
            f"{path}: {n - end} bytes after the last range_grid entry; "
            f"the header declares fewer than the file holds"
        )
    return xyz, index


def _entries_to_index(
    path: Path, starts: np.ndarray, counts: np.ndarray, n: int, items_at, *, head: int, item: int
) -> np.ndarray:
    """Vertex index of each range_grid entry (-1 when empty), after checking every entry.

    ``counts`` holds the raw list count an entry starting at each stream position would have, and
    :data:`NO_COUNT` where no count fits before the end of the stream.
    """
    out_of_data = starts >= n
    if n:
        count = np.where(out_of_data, NO_COUNT, counts[np.minimum(starts, n - 1)])
    else:
        count = np.full(len(starts), NO_COUNT)
    out_of_data |= count == NO_COUNT
    wrong = out_of_data | (count < 0) | (count > 1)
    if wrong.any():
        k = int(np.flatnonzero(wrong)[0])
        if out_of_data[k]:
            raise GridFileError(f"{path}: truncated body: the data ends at range_grid entry {k} of {len(starts)}")
        raise GridFileError(
            f"{path}: range_grid entry {k} has list count {int(count[k])}; "
            "expected 0 (no sample) or 1 (one vertex index)"
        )
    index = np.full(len(starts), -1, dtype=np.int64)
    one = count == 1
    if one.any():
        at = starts[one] + head
        short = at + item > n
        if short.any():
            k = int(np.flatnonzero(one)[np.flatnonzero(short)[0]])
            raise GridFileError(f"{path}: truncated body: the data ends inside range_grid entry {k}")
        index[one] = items_at(at)
    return index


def _is_float(token: bytes) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _is_int(token: bytes) -> bool:
    """An integer that fits an int64 (as ``astype(np.int64)`` needs)."""
    try:
        value = int(token)
    except ValueError:
        return False
    return -(1 << 63) <= value < (1 << 63)


# -- PLY: writing ------------------------------------------------------------------------------


def _write_ply(grid: Grid, path: Path, *, ascii: bool) -> None:
    rows, cols = grid.shape
    valid = grid.valid.ravel()
    xyz = grid.points.reshape(-1, 3)[valid]
    nvert = len(xyz)
    header = "\n".join(
        [
            "ply",
            f"format {'ascii' if ascii else 'binary_little_endian'} 1.0",
            "comment written by lasersurf (fitting.grid_io)",
            f"obj_info num_cols {cols}",
            f"obj_info num_rows {rows}",
            f"obj_info units {grid.units}",
            f"obj_info periodic {int(grid.periodic)}",
            f"element vertex {nvert}",
            "property double x",
            "property double y",
            "property double z",
            f"element range_grid {rows * cols}",
            "property list uchar int vertex_indices",
            "end_header",
            "",
        ]
    ).encode("ascii")
    with atomic_write(path) as fh:
        fh.write(header)
        if ascii:
            vtext = "\n".join(" ".join(repr(float(c)) for c in p) for p in xyz.tolist())
            fh.write(vtext.encode("ascii"))
            if nvert:
                fh.write(b"\n")
            entries = np.full(rows * cols, "0", dtype=f"<U{len(str(nvert)) + 2}")
            entries[valid] = np.char.add("1 ", np.arange(nvert).astype(str))
            fh.write(("\n".join(entries.tolist()) + "\n").encode("ascii"))
        else:
            fh.write(xyz.astype("<f8").tobytes())
            sizes = np.where(valid, 5, 1)
            offsets = np.cumsum(sizes) - sizes
            buf = np.zeros(int(sizes.sum()), dtype=np.uint8)
            buf[offsets] = valid
            idx_bytes = np.arange(nvert, dtype="<i4").view(np.uint8).reshape(nvert, 4)
            buf[offsets[valid][:, None] + 1 + np.arange(4)] = idx_bytes
            fh.write(buf.tobytes())
