"""STEP export of bicubic Bezier patches through OCCT (``cadquery-ocp``, the optional extra ``cad``).

Each patch becomes one ``B_SPLINE_SURFACE_WITH_KNOTS`` face (OCCT writes a ``Geom_BezierSurface``
as the equivalent single-span B-spline, knots ``0, 1`` of multiplicity 4 in both directions, so the
file's ``S(u, v)`` is the patch's ``Q(u, v)`` on ``[0, 1]^2``). The faces are sewn with
``BRepBuilderAPI_Sewing`` into shells (a compound of shells when the patches form several
disconnected pieces) and written as one product with one ``SHELL_BASED_SURFACE_MODEL`` per shell.

T-junctions. An adaptive quadtree fit has edges where one coarse patch meets two (or more) finer
ones. Sewing merges edges pairwise, so the coarse edge would stay free; with OCCT's *cutting* mode
(option 3 of the sewing constructor, on here) the coarse edge is split at the projections of its
neighbours' vertices before merging, and the pieces sew. Without it the bunny range grid's
fit before the cuts (7104 patches, one region) fell apart into 328 shells with 8956 free edges;
with it, one shell with 51 (docs/step-export.md). Patches of different regions are separate sheets,
so each region's pieces become their own shells.

Sewing tolerance. By default ``1e-6`` of the control points' bounding-box diagonal:

* patches of a fit share their boundary control points exactly, and a T-junction's short edges are
  de Casteljau halves of the long one, so true seams close to rounding (~1e-15 of scale): any
  tolerance far above that finds them;
* sewing snaps the edges it merges (a merged edge's tolerance may grow to the sewing tolerance), so
  the tolerance is the accuracy of the file's topology: it must not exceed the accuracy promised
  for the surface (1e-6 of scale, issue #10), and at 1e-6 it stays far below the gaps of any real
  crack (a sample spacing is ~1e-3 of scale);
* relative to the size, it is the same for a part in millimetres or in metres.

Units are written as the file's length unit (``SI_UNIT(.MILLI.,.METRE.)`` or ``SI_UNIT($,.METRE.)``)
with the coordinates unchanged.

OCP is imported inside the functions, so ``import lasersurf.fitting`` never needs it.
"""

from __future__ import annotations

import io
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.fitting.errors import FittingError

PathLike = str | os.PathLike[str]

#: Length units a STEP file may be written in: name -> (OCCT's unit name, size in millimetres).
STEP_UNITS: dict[str, tuple[str, float]] = {"mm": ("MM", 1.0), "m": ("M", 1000.0)}
#: Default sewing tolerance as a fraction of the control points' bounding-box diagonal.
RELATIVE_TOLERANCE = 1e-6
# Length unit names as OCCT's STEPControl_Reader.FileUnits gives them.
_FILE_UNITS = {"millimetre": "mm", "metre": "m"}
MISSING_OCP = "STEP export needs the optional extra 'cad': pip install 'lasersurf[cad]'"

# OCCT's translator settings (Interface_Static) and message printers are process-wide.
_OCCT_LOCK = threading.Lock()


class StepExportError(FittingError):
    """STEP export cannot run (extra ``cad`` missing) or was given a unit, tolerance or net it refuses."""


@dataclass(frozen=True)
class StepSummary:
    """What :func:`write_step` wrote.

    Attributes
    ----------
    path : Path
        The STEP file.
    faces : int
        Faces written: one per patch, less ``dropped_faces``.
    dropped_faces : int
        Patches left out because sewing found them degenerate (collapsed within the tolerance:
        a zero-area face is invalid in CAD).
    shells : int
        Connected pieces after sewing (a lone patch counts as a one-face shell).
    closed_shells : int
        Shells without boundary (every edge shared by two faces, degenerate pole edges aside),
        written as ``CLOSED_SHELL``; the others are ``OPEN_SHELL``.
    free_edges : int
        Edges bounding only one face after sewing, T-junction edges cut to their neighbours' pieces:
        the surface's open boundary, plus any seam that did not close within ``tolerance``.
    multiple_edges : int
        Edges shared by more than two faces (0 for a surface that is a 2-manifold).
    tolerance : float
        Sewing tolerance used, in ``units``.
    units : str
        Length unit of the file, ``"mm"`` or ``"m"``.
    size : int
        File size in bytes.
    """

    path: Path
    faces: int
    dropped_faces: int
    shells: int
    closed_shells: int
    free_edges: int
    multiple_edges: int
    tolerance: float
    units: str
    size: int


@dataclass(frozen=True, eq=False)
class StepContents:
    """A STEP file read back with OCCT (:func:`read_step`).

    Attributes
    ----------
    shape : OCP.TopoDS.TopoDS_Shape
        Everything the file holds.
    faces : list of OCP.TopoDS.TopoDS_Face
        Its faces, in file order.
    shells : int
        Number of shells.
    units : str
        Length unit of the coordinates returned (``"mm"`` or ``"m"``).
    """

    shape: Any
    faces: list
    shells: int
    units: str


def require_occt() -> None:
    """Raise the one-line :class:`StepExportError` naming the extra when OCP is missing (a check
    to make before a long fit whose result is to be written as STEP)."""
    _occt()


def _occt() -> SimpleNamespace:
    """Import the OCP modules used here, or raise the one-line error naming the extra."""
    try:
        from OCP.APIHeaderSection import APIHeaderSection_MakeHeader
        from OCP.BRep import BRep_Builder, BRep_Tool
        from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_Sewing
        from OCP.BRepTools import BRepTools
        from OCP.collections import Array2_gp_Pnt, Sequence_TCollection_AsciiString
        from OCP.Geom import Geom_BezierSurface
        from OCP.gp import gp_Pnt, gp_Vec
        from OCP.IFSelect import IFSelect_ReturnStatus
        from OCP.Interface import Interface_Static
        from OCP.Message import Message, Message_Gravity
        from OCP.Precision import Precision
        from OCP.STEPControl import STEPControl_Reader, STEPControl_StepModelType, STEPControl_Writer
        from OCP.TCollection import TCollection_HAsciiString
        from OCP.TopAbs import TopAbs_FACE, TopAbs_Orientation, TopAbs_ShapeEnum, TopAbs_SHELL
        from OCP.TopExp import TopExp_Explorer
        from OCP.TopoDS import TopoDS, TopoDS_Compound, TopoDS_Iterator, TopoDS_Shell
    except ModuleNotFoundError as exc:
        if exc.name is not None and exc.name.split(".")[0] == "OCP":
            raise StepExportError(MISSING_OCP) from None
        raise StepExportError(f"STEP export: OCP is installed but does not import ({exc})") from None
    except ImportError as exc:
        raise StepExportError(f"STEP export: OCP is installed but does not import ({exc})") from None
    return SimpleNamespace(**{k: v for k, v in locals().items() if k != "exc"})


@contextmanager
def _quiet(occ: SimpleNamespace) -> Iterator[None]:
    """Raise OCCT's message printers to failures only (the transfer statistics go to stdout)."""
    printers = occ.Message.DefaultMessenger_s().Printers()
    saved = [printers.Value(i) for i in range(1, printers.Length() + 1)]
    levels = [p.GetTraceLevel() for p in saved]
    for p in saved:
        p.SetTraceLevel(occ.Message_Gravity.Message_Fail)
    try:
        yield
    finally:
        for p, level in zip(saved, levels):
            p.SetTraceLevel(level)


@contextmanager
def _static(occ: SimpleNamespace, settings: dict[str, str | int]) -> Iterator[None]:
    """Set OCCT translator parameters for the block and restore them after."""
    saved: dict[str, str | int] = {}
    try:
        for key, value in settings.items():
            if not occ.Interface_Static.IsPresent_s(key):
                raise StepExportError(f"STEP export: this OCCT has no translator parameter {key!r}")
            if isinstance(value, int):
                saved[key] = occ.Interface_Static.IVal_s(key)
                occ.Interface_Static.SetIVal_s(key, value)
            else:
                saved[key] = occ.Interface_Static.CVal_s(key)
                occ.Interface_Static.SetCVal_s(key, value)
        yield
    finally:
        for key, value in saved.items():
            if isinstance(value, int):
                occ.Interface_Static.SetIVal_s(key, value)
            else:
                occ.Interface_Static.SetCVal_s(key, value)


def _check_nets(nets: np.ndarray) -> np.ndarray:
    try:
        arr = np.asarray(nets, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise StepExportError(f"control nets must be a (P, 4, 4, 3) float array: {exc}") from None
    if arr.ndim != 4 or arr.shape[1:] != (4, 4, 3) or len(arr) == 0:
        raise StepExportError(f"control nets must have shape (P, 4, 4, 3) with P >= 1, got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).any(axis=(1, 2, 3)).sum())
        raise StepExportError(f"{bad} of {len(arr)} control nets have NaN or infinite coordinates")
    return arr


def default_tolerance(nets: np.ndarray) -> float:
    """The default sewing tolerance: :data:`RELATIVE_TOLERANCE` of the nets' bounding-box diagonal.

    Parameters
    ----------
    nets : (P, 4, 4, 3) float
        Control nets; the bounding box of the control points contains the surface (convex hull).

    Returns
    -------
    float
        In the nets' length unit.
    """
    points = _check_nets(nets).reshape(-1, 3)
    return RELATIVE_TOLERANCE * float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def _make_faces(occ: SimpleNamespace, nets: np.ndarray) -> list:
    """One face per net on the whole ``[0, 1]^2`` of its ``Geom_BezierSurface`` (pole ``(a+1, b+1)``
    = ``net[a, b]``, so OCCT's ``U`` is the patch's ``u`` and the face normal is ``Q_u x Q_v``)."""
    faces = []
    confusion = occ.Precision.Confusion_s()
    for p, net in enumerate(nets.tolist()):
        poles = occ.Array2_gp_Pnt(1, 4, 1, 4)
        for a in range(4):
            for b in range(4):
                poles.SetValue(a + 1, b + 1, occ.gp_Pnt(*net[a][b]))
        maker = occ.BRepBuilderAPI_MakeFace(occ.Geom_BezierSurface(poles), confusion)
        if not maker.IsDone():
            raise StepExportError(f"OCCT cannot make a face of control net {p} (error {maker.Error()})")
        faces.append(maker.Face())
    return faces


def _as_shells(occ: SimpleNamespace, sewn: Any) -> tuple[Any, int, int]:
    """The sewn shape as a compound of shells (a face left alone becomes a one-face shell), the
    number of shells and how many of them are closed."""
    builder = occ.BRep_Builder()
    compound = occ.TopoDS_Compound()
    builder.MakeCompound(compound)
    count = closed = 0

    def add(shape: Any) -> None:
        nonlocal count, closed
        kind = shape.ShapeType()
        if kind == occ.TopAbs_ShapeEnum.TopAbs_SHELL:
            # The STEP writer writes CLOSED_SHELL by this flag, which sewing leaves unset.
            shape.Closed(bool(occ.BRep_Tool.IsClosed_s(shape)))
            closed += shape.Closed()
            builder.Add(compound, shape)
            count += 1
        elif kind == occ.TopAbs_ShapeEnum.TopAbs_FACE:
            shell = occ.TopoDS_Shell()
            builder.MakeShell(shell)
            builder.Add(shell, shape)
            builder.Add(compound, shell)
            count += 1
        elif kind == occ.TopAbs_ShapeEnum.TopAbs_COMPOUND:
            it = occ.TopoDS_Iterator(shape)
            while it.More():
                add(it.Value())
                it.Next()
        else:
            raise StepExportError(f"STEP export: sewing returned an unexpected {kind.name} (expected shells)")

    add(sewn)
    return (compound, count, closed)


def _count(occ: SimpleNamespace, shape: Any, kind: Any) -> int:
    """Number of sub-shapes of ``kind`` in ``shape``."""
    count = 0
    explorer = occ.TopExp_Explorer(shape, kind)
    while explorer.More():
        count += 1
        explorer.Next()
    return count


def _label(occ: SimpleNamespace, model: Any, *, file_name: str, product: str, stamp: str) -> None:
    """Name the file header and the product (after the transfer, which makes OCCT's defaults)."""
    text = occ.TCollection_HAsciiString
    header = occ.APIHeaderSection_MakeHeader(model)  # edits the model's own header entities
    header.SetName(text(file_name))
    header.SetTimeStamp(text(stamp))
    header.SetAuthorValue(1, text(""))
    header.SetOrganizationValue(1, text(""))
    header.SetOriginatingSystem(text("lasersurf"))
    header.SetDescriptionValue(1, text(product))
    for i in range(1, model.NbEntities() + 1):
        entity = model.Value(i)
        if entity.DynamicType().Name() == "StepBasic_Product":
            entity.SetId(text(product))
            entity.SetName(text(product))


def write_step(
    nets: np.ndarray,
    path: PathLike,
    *,
    units: str = "mm",
    tolerance: float | None = None,
    name: str = "lasersurf surface",
    timestamp: datetime | None = None,
) -> StepSummary:
    """Write bicubic Bezier patches as a sewn STEP surface model (AP214), atomically.

    Parameters
    ----------
    nets : (P, 4, 4, 3) float
        Control nets, ``net[a, b]`` = control point ``a`` along ``u``, ``b`` along ``v``, in
        ``units``. Each face's normal is ``Q_u x Q_v``: pass nets oriented outward.
    path : path-like
        The ``.step`` file; its folder must exist. Written to a temporary file beside it and renamed
        when complete, so no partial file ever carries this name.
    units : {"mm", "m"}
        Length unit of the coordinates, written as the file's unit (coordinates unchanged).
    tolerance : float, optional
        Sewing tolerance in ``units``; default :func:`default_tolerance` (1e-6 of the bounding-box
        diagonal; see the module notes for why).
    name : str
        Product name in the file (what a CAD program shows for the part).
    timestamp : datetime, optional
        The header's time stamp; default now (UTC). Give one for byte-identical files.

    Returns
    -------
    StepSummary

    Raises
    ------
    StepExportError
        OCP is not installed, a unit other than ``"mm"``/``"m"``, a non-positive tolerance, nets of
        the wrong shape or with NaN, or OCCT failed to transfer or write.
    """
    if units not in STEP_UNITS:
        raise StepExportError(
            f"STEP export supports units 'mm' or 'm', got {units!r}; convert the surface to one of them first"
        )
    arr = _check_nets(nets)
    if tolerance is None:
        tol = default_tolerance(arr)
        if tol <= 0.0:
            raise StepExportError("STEP export: every control point is the same point (the surface has no size)")
    else:
        tol = float(tolerance)
        if not np.isfinite(tol) or tol <= 0.0:
            raise StepExportError(f"STEP export: tolerance must be a positive length in {units}, got {tolerance!r}")
    if not isinstance(name, str):
        raise StepExportError(f"STEP export: name must be a string, got {name!r}")
    target = Path(path)
    if not target.parent.is_dir():
        raise StepExportError(f"{target}: cannot write: folder {target.parent} does not exist")
    stamp = (timestamp or datetime.now(timezone.utc)).strftime("%Y-%m-%dT%H:%M:%S")
    occ = _occt()
    unit_name, unit_mm = STEP_UNITS[units]

    faces = _make_faces(occ, arr)
    # option1 sewing, option2 analysis of degenerated shapes (pole patches), option3 cutting (T-junctions),
    # option4 non-manifold mode off: a fitted surface is a 2-manifold.
    sewing = occ.BRepBuilderAPI_Sewing(tol, True, True, True, False)
    for face in faces:
        sewing.Add(face)
    with _OCCT_LOCK, _quiet(occ):
        sewing.Perform()
        sewn = sewing.SewedShape()
        if sewn.IsNull():
            raise StepExportError("STEP export: OCCT sewing produced nothing")
        shape, shells, closed = _as_shells(occ, sewn)
        written = _count(occ, shape, occ.TopAbs_FACE)
        writer = occ.STEPControl_Writer()  # first: it registers the STEP translator parameters
        with _static(occ, {"write.step.unit": unit_name, "write.step.assembly": 0}):
            model = writer.Model()
            model.SetLocalLengthUnit(unit_mm)  # the shape's coordinates are in `units` ...
            model.SetWriteLengthUnit(unit_mm)  # ... and so is the file: no scaling
            status = writer.Transfer(shape, occ.STEPControl_StepModelType.STEPControl_ShellBasedSurfaceModel)
            if status != occ.IFSelect_ReturnStatus.IFSelect_RetDone:
                raise StepExportError(f"STEP export: OCCT could not translate the surface ({status.name})")
            _label(occ, model, file_name=target.name, product=name, stamp=stamp)
            buffer = io.BytesIO()
            status = writer.WriteStream(buffer)
            if status != occ.IFSelect_ReturnStatus.IFSelect_RetDone:
                raise StepExportError(f"STEP export: OCCT could not write the file ({status.name})")
    data = buffer.getvalue()
    try:
        with atomic_write(target) as fh:
            fh.write(data)
    except OSError as exc:
        raise StepExportError(f"{target}: cannot write: {exc.strerror or exc}") from None
    return StepSummary(
        path=target,
        faces=written,
        dropped_faces=len(faces) - written,
        shells=shells,
        closed_shells=closed,
        free_edges=int(sewing.NbFreeEdges()),
        multiple_edges=int(sewing.NbMultipleEdges()),
        tolerance=tol,
        units=units,
        size=len(data),
    )


def read_step(path: PathLike, *, units: str | None = None) -> StepContents:
    """Read a STEP file with OCCT.

    Parameters
    ----------
    path : path-like
    units : {"mm", "m"}, optional
        Unit to return coordinates in; default the file's own length unit.

    Returns
    -------
    StepContents

    Raises
    ------
    StepExportError
        OCP is not installed, the file cannot be read, or it holds no shape.
    """
    if units is not None and units not in STEP_UNITS:
        raise StepExportError(f"read_step: units must be 'mm' or 'm', got {units!r}")
    occ = _occt()
    path = Path(path)
    with _OCCT_LOCK, _quiet(occ):
        reader = occ.STEPControl_Reader()
        status = reader.ReadFile(str(path))
        if status != occ.IFSelect_ReturnStatus.IFSelect_RetDone:
            raise StepExportError(f"{path}: OCCT cannot read this STEP file ({status.name})")
        if units is None:
            lengths = occ.Sequence_TCollection_AsciiString()
            reader.FileUnits(lengths, occ.Sequence_TCollection_AsciiString(), occ.Sequence_TCollection_AsciiString())
            found = {lengths.Value(i).ToCString().lower() for i in range(1, lengths.Length() + 1)}
            known = {_FILE_UNITS[f] for f in found if f in _FILE_UNITS}
            if len(found) != 1 or len(known) != 1:
                raise StepExportError(
                    f"{path}: expected one length unit, millimetre or metre; the file has {sorted(found) or 'none'}"
                )
            units = known.pop()
        reader.SetSystemLengthUnit(STEP_UNITS[units][1])
        reader.TransferRoots()
        shape = reader.OneShape()
    if shape.IsNull():
        raise StepExportError(f"{path}: the STEP file holds no shape")
    faces = []
    explorer = occ.TopExp_Explorer(shape, occ.TopAbs_FACE)
    while explorer.More():
        faces.append(occ.TopoDS.Face(explorer.Current()))
        explorer.Next()
    return StepContents(shape=shape, faces=faces, shells=_count(occ, shape, occ.TopAbs_SHELL), units=units)


def face_parameter_bounds(face: Any) -> tuple[float, float, float, float]:
    """``(u_min, u_max, v_min, v_max)`` of a face's own parameter domain (its trimming wire)."""
    occ = _occt()
    u0, u1, v0, v1 = (float(x) for x in occ.BRepTools.UVBounds_s(face))
    return u0, u1, v0, v1


def evaluate_face(face: Any, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and unit normals of a face's surface at parameters ``(u, v)``, as OCCT computes them.

    Parameters
    ----------
    face : OCP.TopoDS.TopoDS_Face
    u, v : (N,) float
        Parameters of the face's surface.

    Returns
    -------
    points : (N, 3) float
    normals : (N, 3) float
        ``S_u x S_v`` normalised, reversed where the face is ``REVERSED`` in its shell: the side
        the face presents, as a CAD program sees it. NaN where ``S_u x S_v = 0`` (a pole).
    """
    occ = _occt()
    surface = occ.BRep_Tool.Surface_s(face)
    sign = -1.0 if face.Orientation() == occ.TopAbs_Orientation.TopAbs_REVERSED else 1.0
    u = np.asarray(u, dtype=np.float64).ravel()
    v = np.asarray(v, dtype=np.float64).ravel()
    points = np.empty((len(u), 3))
    normals = np.empty((len(u), 3))
    p, du, dv = occ.gp_Pnt(), occ.gp_Vec(), occ.gp_Vec()
    for i, (ui, vi) in enumerate(zip(u.tolist(), v.tolist())):
        surface.D1(ui, vi, p, du, dv)
        points[i] = (p.X(), p.Y(), p.Z())
        n = du.Crossed(dv)
        normals[i] = (n.X(), n.Y(), n.Z())
    size = np.linalg.norm(normals, axis=1, keepdims=True)
    defined = size > 0.0
    normals = np.where(defined, sign * normals / np.where(defined, size, 1.0), np.nan)
    return points, normals
