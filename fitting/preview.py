"""``preview.png``: what a fit did, drawn with numpy and OpenCV (no plotting library).

Panels, left to right:

1. **Control mosaic** (the seed paper's Fig. 6/7, left): every emitted patch's cell in grid-index
   space (columns across, row 0 at the bottom), coloured by subdivision depth, over the grid's
   samples; squares left above the threshold are outlined in red, rejected samples and cut edges
   marked.
2. **Deviation**: every sample's distance to the surface as a heat map, from 0 to twice the
   threshold, as the report counts it (``FitResult.error_bounds``): the exact closest-point
   distance wherever the sample's upper bound (its distance at its own grid parameter) reaches
   the threshold, that bound below it (so a sample is drawn at most as far as it may be, and
   never over the threshold unless it is); samples beyond the threshold in magenta. Every
   sample's exact distance (``FitResult.errors``) would cost about as much again as the fit.
3. **Shaded surface**: the emitted surface tessellated (about :data:`SHADED_QUADS` quads), drawn
   with a z-buffer (all triangles at once in numpy) and smooth-shaded from the surface's own
   normals (Lambert from both sides, two lights), turned so the grid's rows go up and seen from
   its front.
4. **Cloud** (when given): a random subsample of the scanned points from the same view.
"""

from __future__ import annotations

import os
from typing import Any

import cv2
import numpy as np

from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.fitting.errors import FittingError

PathLike = str | os.PathLike[str]

PANEL = 480
HEADER = 34
#: Quads drawn in the shaded panel.
SHADED_QUADS = 12_000
CLOUD_POINTS = 60_000
DEPTH_COLOURS = cv2.COLORMAP_VIRIDIS
RED = (40, 40, 230)
MAGENTA = (220, 60, 220)


class PreviewError(FittingError, ValueError):
    """The preview cannot be drawn (nothing to show, or a write failure)."""


def write_preview(result: Any, path: PathLike, *, cloud: np.ndarray | None = None, title: str = "", rng: Any = 0) -> None:
    """Draw a fit's preview into a PNG file (written atomically).

    Parameters
    ----------
    result : FitResult
    path : path-like
    cloud : (N, 3) float, optional
        Scanned points for the fourth panel.
    title : str
        Shown above the panels.
    rng : None, int or numpy.random.Generator
        Picks the cloud's subsample (seeded: the same preview every time).
    """
    panels = [_mosaic(result), _deviation(result), _shaded(result)]
    if cloud is not None:
        panels.append(_cloud(result, np.asarray(cloud, dtype=np.float64).reshape(-1, 3), np.random.default_rng(rng)))
    body = np.concatenate(panels, axis=1)
    head = np.full((HEADER, body.shape[1], 3), 255, np.uint8)
    _text(head, title or "lasersurf fit", (8, 23), scale=0.6)
    image = np.concatenate([head, body], axis=0)
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise PreviewError(f"{path}: OpenCV could not encode the preview")
    with atomic_write(path) as fh:
        fh.write(png.tobytes())


# -- panels --------------------------------------------------------------------------------------


def _canvas(caption: str) -> np.ndarray:
    img = np.full((PANEL, PANEL, 3), 255, np.uint8)
    _text(img, caption, (6, PANEL - 8), scale=0.45)
    return img


def _grid_frame(shape: tuple[int, int]) -> tuple[float, float, float]:
    """Scale and offsets mapping grid (column, row) to panel pixels, rows upwards."""
    rows, cols = shape
    inner = PANEL - 40
    s = inner / max(rows, cols)
    return s, (PANEL - cols * s) / 2, 10 + (inner - rows * s) / 2


def _to_px(col: np.ndarray, row: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    s, ox, oy = _grid_frame(shape)
    rows = shape[0]
    return ox + np.asarray(col) * s, oy + (rows - 1 - np.asarray(row)) * s


def _mosaic(result: Any) -> np.ndarray:
    surface = result.surface
    shape = surface.grid_shape
    img = _canvas(f"control mosaic: {surface.patch_count} patches, depth 0-{int(surface.levels.max(initial=0))}")
    _samples_layer(img, result.grid.valid, shape, (225, 225, 225))
    if surface.patch_count:
        top = max(int(surface.levels.max()), 1)
        colours = cv2.applyColorMap(np.linspace(0, 230, top + 1).astype(np.uint8)[:, None], DEPTH_COLOURS)[:, 0]
        boxes, source = _cell_boxes(surface.cells, shape, surface.periodic)
        fill = _box_fill(boxes, surface.levels[source])
        overlay = img.copy()
        overlay[fill >= 0] = colours[fill[fill >= 0]]
        img[:] = cv2.addWeighted(overlay, 0.55, img, 0.45, 0)
        img[_box_outlines(boxes)] = (60, 60, 60)
        flagged = result.leaf_cells[result.status == 2]
        for x0, y0, x1, y1 in _cell_boxes(flagged, shape, surface.periodic)[0]:
            cv2.rectangle(img, (x0, y0), (x1, y1), RED, 2)
        for k in range(top + 1):
            y = 16 + 14 * k
            cv2.rectangle(img, (PANEL - 80, y - 9), (PANEL - 70, y), tuple(int(c) for c in colours[k]), -1)
            _text(img, f"depth {k}", (PANEL - 66, y), scale=0.35)
    seg = result.segmentation
    rr, cc = np.nonzero(seg.rejected)
    _dots(img, cc, rr, shape, RED)
    return img


def _deviation(result: Any) -> np.ndarray:
    threshold = result.options.threshold
    err = result.error_bounds  # exact wherever it reaches the threshold, an upper bound below it
    fitted = result.fitted
    final = err[fitted]
    over = int((final > threshold).sum())
    img = _canvas(
        f"deviation 0-{2 * threshold:g} {result.grid.units} (a bound; exact from {threshold:g}): {over} samples over"
    )
    shape = err.shape
    level = np.clip(np.nan_to_num(err / (2 * threshold), nan=0.0), 0.0, 1.0)
    colours = cv2.applyColorMap((level * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
    s, ox, oy = _grid_frame(shape)
    h, w = max(int(round(shape[0] * s)), 1), max(int(round(shape[1] * s)), 1)
    big = cv2.resize(colours[::-1], (w, h), interpolation=cv2.INTER_NEAREST)
    mask = cv2.resize(fitted[::-1].astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    x0, y0 = int(round(ox)), int(round(oy))
    region = img[y0:y0 + h, x0:x0 + w]
    region[mask[: region.shape[0], : region.shape[1]]] = big[: region.shape[0], : region.shape[1]][
        mask[: region.shape[0], : region.shape[1]]
    ]
    rr, cc = np.nonzero(fitted & (err > threshold))
    _dots(img, cc, rr, shape, MAGENTA)
    bar = cv2.applyColorMap(np.linspace(0, 255, 160).astype(np.uint8)[None, :].repeat(8, axis=0), cv2.COLORMAP_INFERNO)
    img[PANEL - 40:PANEL - 32, PANEL - 170:PANEL - 10] = bar
    _text(img, "0", (PANEL - 172, PANEL - 44), scale=0.35)
    _text(img, f"{2 * threshold:g}", (PANEL - 40, PANEL - 44), scale=0.35)
    return img


def _shaded(result: Any) -> np.ndarray:
    surface = result.surface
    img = _canvas("shaded surface (grid rows upwards)")
    if surface.patch_count == 0:
        return img
    vertices, tangent_normals, triangles = _coarse_mesh(surface)
    view = _view(surface.control_nets, surface.orientation)
    x, y, depth = _project(vertices, view)
    turned = _turn(vertices, view)
    a, b, c = (turned[triangles[:, k]] for k in range(3))
    face = _unit(np.cross(b - a, c - a))  # wound outwards: towards the viewer when front-facing
    # smooth shading: the surface's own normal at each vertex (Q_u x Q_v), the faces' mean where
    # that vanishes (a pole, a collapsed edge)
    normal = _unit(_turn(tangent_normals, view))
    flat = np.flatnonzero(~normal.any(axis=1))
    if len(flat):
        tri, corner = np.nonzero(np.isin(triangles, flat))
        mean = np.zeros_like(vertices)
        np.add.at(mean, triangles[tri, corner], face[tri])
        normal[flat] = _unit(mean[flat])
    light = _unit(np.array([[-0.4, 0.5, 0.77], [0.5, -0.2, 0.84]]))
    lit = 0.15 + _turn(np.abs(_turn(normal, light)), np.array([[0.6, 0.25]]))[:, 0]  # key and fill light, both sides
    front = face[:, 2] >= 0  # a back face shows bluish
    colour = np.where(front[:, None], [[222.0, 196.0, 176.0]], [[150.0, 150.0, 210.0]])
    _rasterise(img[: PANEL - 22], x, y, depth, triangles, lit, colour)
    return img


def cloud_subsample(count: int, gen: np.random.Generator) -> np.ndarray:
    """Indices of at most :data:`CLOUD_POINTS` of ``count`` points, drawn at random (a stride
    through a cloud stored column after column would keep some columns and drop others)."""
    if count <= CLOUD_POINTS:
        return np.arange(count)
    return np.sort(gen.choice(count, size=CLOUD_POINTS, replace=False))


def _coarse_mesh(surface: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """About :data:`SHADED_QUADS` quads over the patches, more on bigger ones (not watertight:
    enough to look at): vertices, the surface's normal ``Q_u x Q_v`` at each (not unit) and
    triangles."""
    r0, r1, c0, c1 = surface.cells.T
    size = np.maximum(r1 - r0, c1 - c0).astype(np.float64)
    per = np.clip(np.round(size * np.sqrt(SHADED_QUADS / max(float((size**2).sum()), 1.0))), 1, 8).astype(np.int64)
    vertices, normals, triangles, base = [], [], [], 0
    for k in np.unique(per):
        patch = np.flatnonzero(per == k)
        t = np.linspace(0.0, 1.0, k + 1)
        uu, vv = (a.ravel() for a in np.meshgrid(t, t, indexing="ij"))
        pid = np.repeat(patch, len(uu))
        q, qu, qv = surface.evaluate(pid, np.tile(uu, len(patch)), np.tile(vv, len(patch)), order=1)
        vertices.append(q)
        normals.append(np.cross(qu, qv))
        idx = np.arange((k + 1) ** 2).reshape(k + 1, k + 1)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        along = np.concatenate([np.stack([a, c, b], axis=1), np.stack([a, d, c], axis=1)])  # X_col x X_row
        other = np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])
        quad = np.where((surface.orientation[patch] == 1)[:, None, None], along[None], other[None])
        offsets = base + np.arange(len(patch))[:, None, None] * len(uu)
        triangles.append((quad + offsets).reshape(-1, 3))
        base += len(patch) * len(uu)
    return np.concatenate(vertices), np.concatenate(normals), np.concatenate(triangles)


def _cloud(result: Any, cloud: np.ndarray, gen: np.random.Generator) -> np.ndarray:
    img = _canvas(f"scanned cloud: {len(cloud)} points")
    if len(cloud) == 0:
        return img
    pts = cloud[cloud_subsample(len(cloud), gen)]
    view = _view(result.surface.control_nets, result.surface.orientation) if result.surface.patch_count else np.eye(3)
    x, y, depth = _project(pts, view, reference=result.surface.control_nets.reshape(-1, 3) if result.surface.patch_count else None)
    span = np.ptp(depth) if len(depth) > 1 else 1.0
    level = np.clip((depth - depth.min()) / (span if span > 0 else 1.0), 0, 1)
    colour = cv2.applyColorMap((255 * (1 - level)).astype(np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[:, 0]
    _splat(img, x, y, depth, colour, radius=0)
    return img


# -- drawing helpers ----------------------------------------------------------------------------
def _turn(points: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``points @ rows.T`` without BLAS: on (N, 3) x (3, k) its threads spin for nothing, and
    on a loaded machine cost more than the product."""
    return np.einsum("nj,kj->nk", points, rows)


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows scaled to length 1 (zero rows stay zero)."""
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v, dtype=np.float64), where=length > 0)


def _box_fill(boxes: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Each panel pixel's value from the box holding it (-1 outside all), boxes ``(x0, y0, x1,
    y1)`` taken half-open: they tile the panel when their cells tile the grid (the right and
    bottom edges, where neighbours meet, are left to :func:`_box_outlines`). A 2-D difference
    array, summed along both axes."""
    x0, y0, x1, y1 = (np.clip(boxes[:, k], 0, PANEL) for k in range(4))
    v = np.asarray(values, dtype=np.int64) + 1
    d = np.zeros((PANEL + 1, PANEL + 1), np.int64)
    np.add.at(d, (y0, x0), v)
    np.add.at(d, (y0, x1), -v)
    np.add.at(d, (y1, x0), -v)
    np.add.at(d, (y1, x1), v)
    return d.cumsum(axis=0).cumsum(axis=1)[:PANEL, :PANEL] - 1


def _box_outlines(boxes: np.ndarray) -> np.ndarray:
    """Pixels on the boxes' borders, as ``cv2.rectangle(..., thickness=1)`` draws them: rows
    ``y0`` and ``y1`` from ``x0`` to ``x1``, columns ``x0`` and ``x1`` from ``y0`` to ``y1``."""
    x0, y0, x1, y1 = (np.clip(boxes[:, k], 0, PANEL - 1) for k in range(4))
    rows = np.zeros((PANEL, PANEL + 1), np.int64)
    cols = np.zeros((PANEL, PANEL + 1), np.int64)
    for y in (y0, y1):
        np.add.at(rows, (y, x0), 1)
        np.add.at(rows, (y, x1 + 1), -1)
    for x in (x0, x1):
        np.add.at(cols, (x, y0), 1)
        np.add.at(cols, (x, y1 + 1), -1)
    return (rows.cumsum(axis=1)[:, :PANEL] > 0) | (cols.cumsum(axis=1)[:, :PANEL] > 0).T


def _rasterise(target: np.ndarray, x: np.ndarray, y: np.ndarray, depth: np.ndarray, triangles: np.ndarray,
               shade: np.ndarray, colour: np.ndarray) -> None:
    """Draw triangles into ``target`` with a z-buffer (nearest wins per pixel, larger depth is
    nearer), every triangle at once.

    Each triangle's pixels are the pixel centres (integer ``x, y``) inside it or on its edges,
    found among those of its bounding box by their barycentric coordinates; depth and ``shade``
    are interpolated linearly across it (Gouraud), its pixels coloured ``colour * shade``.

    Parameters
    ----------
    target : (H, W, 3) uint8
    x, y, depth, shade : (V,) float
        Pixel coordinates, depth and brightness of the vertices.
    triangles : (T, 3) int
    colour : (T, 3) float
        Each triangle's colour at brightness 1.
    """
    h, w = target.shape[:2]
    tx, ty = x[triangles], y[triangles]
    x0 = np.ceil(tx.min(axis=1)).clip(0, w).astype(np.int64)
    x1 = np.floor(tx.max(axis=1)).clip(-1, w - 1).astype(np.int64)
    y0 = np.ceil(ty.min(axis=1)).clip(0, h).astype(np.int64)
    y1 = np.floor(ty.max(axis=1)).clip(-1, h - 1).astype(np.int64)
    nx, ny = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
    ex, ey = tx[:, 1:] - tx[:, :1], ty[:, 1:] - ty[:, :1]  # B - A, C - A
    area = ex[:, 0] * ey[:, 1] - ey[:, 0] * ex[:, 1]
    drawn = np.flatnonzero((nx * ny > 0) & (area != 0))
    count = (nx * ny)[drawn]
    t = np.repeat(drawn, count)
    k = np.arange(len(t)) - np.repeat(np.cumsum(count) - count, count)
    px, py = x0[t] + k % nx[t], y0[t] + k // nx[t]
    dx, dy = px - tx[t, 0], py - ty[t, 0]
    lb = (dx * ey[t, 1] - dy * ex[t, 1]) / area[t]  # P = A + lb (B - A) + lc (C - A)
    lc = (ex[t, 0] * dy - ey[t, 0] * dx) / area[t]
    la = 1.0 - lb - lc
    inside = (la >= -1e-9) & (lb >= -1e-9) & (lc >= -1e-9)
    t, px, py, la, lb, lc = t[inside], px[inside], py[inside], la[inside], lb[inside], lc[inside]
    corner = triangles[t]
    z = la * depth[corner[:, 0]] + lb * depth[corner[:, 1]] + lc * depth[corner[:, 2]]
    s = la * shade[corner[:, 0]] + lb * shade[corner[:, 1]] + lc * shade[corner[:, 2]]
    key = py * w + px
    order = np.lexsort((-z, key))  # per pixel, the nearest first
    pick = order[np.r_[True, key[order][1:] != key[order][:-1]]] if len(order) else order
    target[py[pick], px[pick]] = np.clip(np.rint(colour[t[pick]] * s[pick, None]), 0, 255).astype(np.uint8)



def _text(img: np.ndarray, text: str, origin: tuple[int, int], *, scale: float) -> None:
    cv2.putText(img, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (30, 30, 30), 1, cv2.LINE_AA)


def _samples_layer(img: np.ndarray, valid: np.ndarray, shape: tuple[int, int], colour: tuple[int, int, int]) -> None:
    s, ox, oy = _grid_frame(shape)
    h, w = max(int(round(shape[0] * s)), 1), max(int(round(shape[1] * s)), 1)
    mask = cv2.resize(valid[::-1].astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    x0, y0 = int(round(ox)), int(round(oy))
    region = img[y0:y0 + h, x0:x0 + w]
    region[mask[: region.shape[0], : region.shape[1]]] = colour


def _cell_boxes(cells: np.ndarray, shape: tuple[int, int], periodic: bool) -> tuple[np.ndarray, np.ndarray]:
    """Pixel rectangles of grid cells (a cell wrapping past the last column drawn in two parts),
    and the cell each rectangle shows."""
    cols = shape[1]
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 4)
    r0, r1, c0, c1 = cells.T
    parts = [np.stack([r0, r1, c0, np.minimum(c1, cols)], axis=1)]
    source = [np.arange(len(cells))]
    if periodic:
        wrap = np.flatnonzero(c1 > cols)
        parts.append(np.stack([r0[wrap], r1[wrap], np.zeros(len(wrap), dtype=np.int64), c1[wrap] - cols], axis=1))
        source.append(wrap)
    b = np.concatenate(parts)
    x0, y1 = _to_px(b[:, 2] - 0.5, b[:, 0] - 0.5, shape)
    x1, y0 = _to_px(b[:, 3] - 0.5, b[:, 1] - 0.5, shape)
    return np.stack([x0, y0, x1, y1], axis=1).round().astype(np.int32), np.concatenate(source)


def _dots(img: np.ndarray, cols: np.ndarray, rows: np.ndarray, shape: tuple[int, int], colour: tuple[int, int, int]) -> None:
    x, y = _to_px(cols, rows, shape)
    xi = np.clip(np.round(x).astype(np.int64), 0, PANEL - 1)
    yi = np.clip(np.round(y).astype(np.int64), 0, PANEL - 1)
    for dx in (0, 1):
        for dy in (0, 1):
            img[np.clip(yi + dy, 0, PANEL - 1), np.clip(xi + dx, 0, PANEL - 1)] = colour


def _view(nets: np.ndarray, orientation: np.ndarray) -> np.ndarray:
    """Rotation to screen axes (x right, y up, z towards the viewer): the grid's rows up, facing
    the surface's mean outward normal when it has one, else a three-quarter view."""
    su = (nets[:, 3] - nets[:, 0]).mean(axis=1).sum(axis=0)  # along rows: up
    sv = (nets[:, :, 3] - nets[:, :, 0]).mean(axis=1)
    up = su / (np.linalg.norm(su) or 1.0)
    front = (np.cross(sv, (nets[:, 3] - nets[:, 0]).mean(axis=1)) * np.asarray(orientation)[:, None]).sum(axis=0)
    front = front - np.dot(front, up) * up
    if float(np.linalg.norm(front)) < 1e-9 * max(float(np.linalg.norm(su)), 1e-300):
        front = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    front /= np.linalg.norm(front)
    # look a little from above: tilt the view direction 20 degrees towards up
    tilt = np.radians(20.0)
    towards = np.cos(tilt) * front + np.sin(tilt) * up
    screen_up = up - np.dot(up, towards) * towards
    screen_up /= np.linalg.norm(screen_up)
    right = np.cross(screen_up, towards)
    return np.stack([right, screen_up, towards])


def _project(points: np.ndarray, view: np.ndarray, *, reference: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Orthographic panel coordinates and depth (larger is nearer) of points."""
    p = _turn(points, view)
    ref = p if reference is None else _turn(reference, view)
    lo, hi = ref[:, :2].min(axis=0), ref[:, :2].max(axis=0)
    span = float((hi - lo).max()) or 1.0
    s = (PANEL - 60) / span
    centre = (lo + hi) / 2
    x = PANEL / 2 + (p[:, 0] - centre[0]) * s
    y = (PANEL - 20) / 2 - (p[:, 1] - centre[1]) * s
    return x, y, p[:, 2]


def _splat(img: np.ndarray, x: np.ndarray, y: np.ndarray, depth: np.ndarray, colour: np.ndarray, *, radius: int) -> None:
    """Nearest point wins per pixel (a z-buffer by sorting), each point covering a small square."""
    xi = np.round(x).astype(np.int64)
    yi = np.round(y).astype(np.int64)
    d = np.arange(-radius, radius + 1)
    dx, dy = (a.ravel() for a in np.meshgrid(d, d))
    xx = (xi[:, None] + dx[None, :]).ravel()
    yy = (yi[:, None] + dy[None, :]).ravel()
    which = np.repeat(np.arange(len(x)), len(dx))
    inside = (xx >= 0) & (xx < PANEL) & (yy >= 0) & (yy < PANEL - 22)
    xx, yy, which = xx[inside], yy[inside], which[inside]
    key = yy * PANEL + xx
    order = np.lexsort((-depth[which], key))  # per pixel, the nearest first
    first = np.r_[True, key[order][1:] != key[order][:-1]]
    pick = order[first]
    img[yy[pick], xx[pick]] = colour[which[pick]]
