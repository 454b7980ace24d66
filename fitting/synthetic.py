"""Built-in synthetic grids for tests and the demo, and the exact shapes' distance functions.

Every grid is laid out as a turntable scan: rows run along the height (``z``, row 0 at the bottom),
columns along the turntable angle (``angles`` metadata in degrees, ``heights`` metadata the nominal
``z`` of each row), units ``"mm"``. Surfaces of revolution are periodic (a full turn of the table).

Common keyword options:

``noise``
    Standard deviation (mm) of Gaussian noise added along the exact surface normal, so a noisy
    sample's distance to the exact shape is ``|noise draw|`` (for noise small against curvature).
``holes``
    Fraction of the samples made NaN, in blobs (the lowest values of a smoothed random field, so
    missing samples cluster like real occlusions rather than salt): exactly
    ``round(holes * rows * cols)`` samples.
``rng``
    ``int | numpy.random.Generator | None``, as :func:`numpy.random.default_rng` takes it (None:
    fresh entropy); the default, seed 0, makes results reproducible. Noise is drawn before holes.

The ``*_distance`` functions give the closest-point distance of points to the exact shapes, for
accuracy tests: exact for the sphere, cylinder and torus, Newton-refined on the profile curve for the
vase (agrees with a dense polyline to 1e-6 mm within 3 mm of the surface).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from lasersurf.fitting.errors import GridError
from lasersurf.fitting.grid import Grid

if TYPE_CHECKING:  # annotations only: numpy.random loads when a generator is made, not for lasersurf fit --help
    from typing import TypeAlias

    RngLike: TypeAlias = int | np.random.Generator | None


def sphere(
    *,
    rows: int = 31,
    cols: int = 63,
    radius: float = 50.0,
    poles: bool = False,
    noise: float = 0.0,
    holes: float = 0.0,
    rng: RngLike = 0,
) -> Grid:
    """The seed paper's synthetic sphere: ``rows`` heights x ``cols`` angles, periodic.

    Row ``i`` lies at polar angle ``pi (i + 1/2) / rows`` from the south pole, avoiding the poles;
    with ``poles=True`` at ``pi i / (rows - 1)``, so rows 0 and ``rows - 1`` are collapsed exactly
    onto the south and north poles. Centred on the origin.
    """
    _check_size(rows, cols)
    _check_positive(radius=radius)
    i = np.arange(rows)
    polar = np.pi * i / (rows - 1) if poles else np.pi * (i + 0.5) / rows
    sin_p, cos_p = np.sin(polar), np.cos(polar)
    if poles:
        sin_p[[0, -1]] = 0.0
        cos_p[[0, -1]] = [1.0, -1.0]
    theta = _angles(cols)
    normals = np.stack(
        np.broadcast_arrays(sin_p[:, None] * np.cos(theta), sin_p[:, None] * np.sin(theta), -cos_p[:, None]), axis=-1
    )
    return _finish(
        radius * normals, normals, periodic=True, angles=np.degrees(theta), heights=-radius * cos_p,
        noise=noise, holes=holes, rng=rng,
    )  # fmt: skip


def cylinder(
    *,
    rows: int = 40,
    cols: int = 72,
    radius: float = 30.0,
    height: float = 80.0,
    noise: float = 0.0,
    holes: float = 0.0,
    rng: RngLike = 0,
) -> Grid:
    """The lateral surface of a cylinder around the z axis, ``z`` from 0 to ``height``; periodic."""
    _check_size(rows, cols)
    _check_positive(radius=radius, height=height)
    z = height * np.arange(rows) / (rows - 1)
    theta = _angles(cols)
    radial = np.stack([np.cos(theta), np.sin(theta), np.zeros(cols)], axis=-1)
    normals = np.broadcast_to(radial, (rows, cols, 3)).copy()
    points = radius * normals
    points[..., 2] = z[:, None]
    return _finish(
        points, normals, periodic=True, angles=np.degrees(theta), heights=z, noise=noise, holes=holes, rng=rng
    )


def torus(
    *,
    rows: int = 40,
    cols: int = 72,
    major_radius: float = 40.0,
    minor_radius: float = 15.0,
    tube_span: float = 300.0,
    noise: float = 0.0,
    holes: float = 0.0,
    rng: RngLike = 0,
) -> Grid:
    """Most of a torus around the z axis: periodic in angle, open in rows.

    Rows go round the tube, over ``tube_span`` degrees centred on the outer equator (from below
    the inner side, under the bottom, up the outside, over the top), leaving out the part of the
    hole a turntable scanner cannot see. ``heights`` is each row's ``z``.
    """
    _check_size(rows, cols)
    _check_positive(major_radius=major_radius, minor_radius=minor_radius)
    if not minor_radius < major_radius:
        raise GridError(f"torus needs minor_radius < major_radius, got {minor_radius} and {major_radius}")
    if not 0.0 < tube_span < 360.0:
        raise GridError(f"tube_span must be in (0, 360) degrees, got {tube_span}")
    psi = np.radians(np.linspace(-tube_span / 2, tube_span / 2, rows))
    theta = _angles(cols)
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    rho = major_radius + minor_radius * np.cos(psi)
    z = minor_radius * np.sin(psi)
    points = np.stack(np.broadcast_arrays(rho[:, None] * cos_t, rho[:, None] * sin_t, z[:, None]), axis=-1)
    normals = np.stack(
        np.broadcast_arrays(np.cos(psi)[:, None] * cos_t, np.cos(psi)[:, None] * sin_t, np.sin(psi)[:, None]), axis=-1
    )
    return _finish(
        points, normals, periodic=True, angles=np.degrees(theta), heights=z, noise=noise, holes=holes, rng=rng
    )


def vase_profile(
    z: np.ndarray,
    *,
    height: float = 100.0,
    radius: float = 30.0,
    bulge: float = 0.35,
    bumps: int = 4,
    bump_amplitude: float = 2.0,
    order: int = 0,
) -> list[np.ndarray]:
    """Radius of the vase at height ``z`` and its derivatives.

    ``r(z) = radius (1 + bulge sin(pi t)) (1 - 0.3 t) + bump_amplitude sin(2 pi bumps t)``,
    ``t = z / height``: a belly, a narrowing neck and ``bumps`` ripples along the height.

    Parameters
    ----------
    z : (N,) float
    order : int
        0, 1 or 2: how many derivatives (per unit of ``z``) to return as well.

    Returns
    -------
    list of (N,) float
        ``[r]``, ``[r, dr/dz]`` or ``[r, dr/dz, d2r/dz2]``.
    """
    t = np.asarray(z, dtype=np.float64) / height
    w = 2 * np.pi * bumps
    sin_b, cos_b = np.sin(np.pi * t), np.cos(np.pi * t)
    belly, belly1, belly2 = 1 + bulge * sin_b, bulge * np.pi * cos_b, -bulge * np.pi**2 * sin_b
    neck, neck1 = 1 - 0.3 * t, -0.3
    out = [radius * belly * neck + bump_amplitude * np.sin(w * t)]
    if order >= 1:
        out.append((radius * (belly1 * neck + belly * neck1) + bump_amplitude * w * np.cos(w * t)) / height)
    if order >= 2:
        out.append((radius * (belly2 * neck + 2 * belly1 * neck1) - bump_amplitude * w**2 * np.sin(w * t)) / height**2)
    return out


def vase(
    *,
    rows: int = 60,
    cols: int = 90,
    height: float = 100.0,
    radius: float = 30.0,
    bulge: float = 0.35,
    bumps: int = 4,
    bump_amplitude: float = 2.0,
    noise: float = 0.0,
    holes: float = 0.0,
    rng: RngLike = 0,
) -> Grid:
    """A bumpy surface of revolution (see :func:`vase_profile`), ``z`` from 0 to ``height``; periodic.

    Like a turntable scan of a vase: rows evenly spaced in height, columns in angle.
    """
    _check_size(rows, cols)
    _check_positive(height=height, radius=radius)
    shape: dict[str, Any] = {"height": height, "radius": radius, "bulge": bulge, "bumps": bumps,
                             "bump_amplitude": bump_amplitude}
    z = height * np.arange(rows) / (rows - 1)
    r, dr = vase_profile(z, order=1, **shape)
    dense = vase_profile(np.linspace(0.0, height, 4097), **shape)[0]
    if not dense.min() > 0:
        raise GridError(f"vase profile reaches radius {dense.min():.3g} <= 0; reduce bump_amplitude or bulge")
    theta = _angles(cols)
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    points = np.stack(np.broadcast_arrays(r[:, None] * cos_t, r[:, None] * sin_t, z[:, None]), axis=-1)
    normals = np.stack(np.broadcast_arrays(cos_t[None, :], sin_t[None, :], -dr[:, None]), axis=-1)
    normals = normals / np.linalg.norm(normals, axis=-1, keepdims=True)
    return _finish(
        points, normals, periodic=True, angles=np.degrees(theta), heights=z, noise=noise, holes=holes, rng=rng
    )


def plane_wave(
    *,
    rows: int = 40,
    cols: int = 60,
    width: float = 150.0,
    height: float = 100.0,
    amplitude: float = 5.0,
    wavelength: float = 60.0,
    noise: float = 0.0,
    holes: float = 0.0,
    rng: RngLike = 0,
) -> Grid:
    """An open, wavy wall: ``y = amplitude sin(2 pi x / wavelength) cos(2 pi z / wavelength)``.

    Columns run along ``x`` (``-width/2 .. width/2``), rows along ``z`` (``0 .. height``); not
    periodic, no angles. A height-field-like surface with curvature in both grid directions.
    """
    _check_size(rows, cols)
    _check_positive(width=width, height=height, wavelength=wavelength)
    x = width * (np.arange(cols) / (cols - 1) - 0.5)
    z = height * np.arange(rows) / (rows - 1)
    k = 2 * np.pi / wavelength
    zz, xx = np.meshgrid(z, x, indexing="ij")
    y = amplitude * np.sin(k * xx) * np.cos(k * zz)
    points = np.stack([xx, y, zz], axis=-1)
    # normal of the surface y = f(x, z): (-f_x, 1, -f_z)
    fx = amplitude * k * np.cos(k * xx) * np.cos(k * zz)
    fz = -amplitude * k * np.sin(k * xx) * np.sin(k * zz)
    normals = np.stack([-fx, np.ones_like(fx), -fz], axis=-1)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    return _finish(points, normals, periodic=False, heights=z, angles=None, noise=noise, holes=holes, rng=rng)


BUILTINS: dict[str, Callable[..., Grid]] = {
    "sphere": sphere,
    "cylinder": cylinder,
    "torus": torus,
    "vase": vase,
    "plane_wave": plane_wave,
}


BUILTIN_PREFIX = "builtin:"
"""A built-in grid as an input (``lasersurf fit builtin:vase``)."""


def input_names() -> str:
    """The built-in grids as inputs: ``builtin:sphere, builtin:cylinder, ...``."""
    return ", ".join(BUILTIN_PREFIX + name for name in BUILTINS)


def builtin(name: str, **options) -> Grid:
    """The built-in grid called ``name`` (a key of :data:`BUILTINS`) with keyword ``options``.

    Raises
    ------
    GridError
        Unknown name, unknown option, or an option out of range.
    """
    if name not in BUILTINS:
        raise GridError(f"unknown built-in grid {name!r}; expected one of {', '.join(sorted(BUILTINS))}")
    make = BUILTINS[name]
    accepted = list(inspect.signature(make).parameters)
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise GridError(
            f"built-in grid {name!r} has no option {', '.join(unknown)}; "
            f"expected some of {', '.join(accepted)}"
        )
    return make(**options)


# -- distances to the exact shapes --------------------------------------------------------------


def sphere_distance(
    points: np.ndarray, radius: float, *, center: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """Closest-point distance to the sphere; ``points (..., 3)`` -> ``(...)`` (NaN stays NaN)."""
    p = np.asarray(points, dtype=np.float64) - np.asarray(center, dtype=np.float64)
    return np.abs(np.linalg.norm(p, axis=-1) - radius)


def cylinder_distance(points: np.ndarray, radius: float, height: float) -> np.ndarray:
    """Closest-point distance to the lateral surface of :func:`cylinder` (``0 <= z <= height``)."""
    p = np.asarray(points, dtype=np.float64)
    rho = np.hypot(p[..., 0], p[..., 1])
    dz = np.maximum(np.maximum(-p[..., 2], p[..., 2] - height), 0.0)
    return np.hypot(rho - radius, dz)


def torus_distance(points: np.ndarray, major_radius: float, minor_radius: float) -> np.ndarray:
    """Closest-point distance to the whole torus of :func:`torus` (the grid covers most of it)."""
    p = np.asarray(points, dtype=np.float64)
    rho = np.hypot(p[..., 0], p[..., 1])
    return np.abs(np.hypot(rho - major_radius, p[..., 2]) - minor_radius)


def vase_distance(
    points: np.ndarray,
    *,
    height: float = 100.0,
    radius: float = 30.0,
    bulge: float = 0.35,
    bumps: int = 4,
    bump_amplitude: float = 2.0,
) -> np.ndarray:
    """Closest-point distance to the vase surface of :func:`vase` (``0 <= z <= height``).

    The problem reduces to the distance from ``(rho, z)`` to the profile curve ``(r(s), s)``: seeded
    from 4097 profile samples, then refined by safeguarded Newton steps on ``s``.
    """
    from scipy.spatial import cKDTree  # here: naming the built-ins (`fit --help`) loads no scipy

    shape: dict[str, Any] = {"height": height, "radius": radius, "bulge": bulge, "bumps": bumps,
                             "bump_amplitude": bump_amplitude}
    p = np.asarray(points, dtype=np.float64)
    out_shape = p.shape[:-1]
    p = p.reshape(-1, 3)
    rho, z = np.hypot(p[:, 0], p[:, 1]), p[:, 2]
    out = np.full(len(p), np.nan)
    ok = np.isfinite(rho) & np.isfinite(z)
    rho, z = rho[ok], z[ok]
    samples = np.linspace(0.0, height, 4097)
    tree = cKDTree(np.stack([vase_profile(samples, **shape)[0], samples], axis=1))
    s = samples[tree.query(np.stack([rho, z], axis=1))[1]]

    def sq(s: np.ndarray) -> np.ndarray:
        return (vase_profile(s, **shape)[0] - rho) ** 2 + (s - z) ** 2

    best = sq(s)
    for _ in range(8):
        r, r1, r2 = vase_profile(s, order=2, **shape)
        grad = (r - rho) * r1 + (s - z)
        hess = r1**2 + (r - rho) * r2 + 1.0
        step = np.where(hess > 1e-12, -grad / np.where(hess > 1e-12, hess, 1.0), 0.0)
        trial = np.clip(s + step, 0.0, height)
        value = sq(trial)
        better = value < best
        s, best = np.where(better, trial, s), np.where(better, value, best)
    out[ok] = np.sqrt(best)
    return out.reshape(out_shape)


# -- helpers -----------------------------------------------------------------------------------


def _angles(cols: int) -> np.ndarray:
    return 2 * np.pi * np.arange(cols) / cols


def _check_size(rows: int, cols: int) -> None:
    for name, value in (("rows", rows), ("cols", cols)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 4:
            raise GridError(f"{name} must be an integer >= 4, got {value!r}")


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise GridError(f"{name} must be a positive finite number, got {value!r}")


def _finish(
    points: np.ndarray,
    normals: np.ndarray,
    *,
    periodic: bool,
    heights: np.ndarray,
    noise: float,
    holes: float,
    rng: RngLike,
    angles: np.ndarray | None,
) -> Grid:
    if not (np.isfinite(noise) and noise >= 0):
        raise GridError(f"noise must be a finite standard deviation >= 0, got {noise!r}")
    if not (0.0 <= holes < 1.0):
        raise GridError(f"holes must be a fraction in [0, 1), got {holes!r}")
    gen = np.random.default_rng(rng)
    rows, cols = points.shape[:2]
    points = np.array(points, dtype=np.float64)
    if noise > 0:
        points += normals * gen.normal(0.0, noise, size=(rows, cols))[..., None]
    if holes > 0:
        points[_blob_mask((rows, cols), holes, periodic, gen)] = np.nan
    return Grid(points, periodic=periodic, units="mm", angles=angles, heights=heights)


def _blob_mask(shape: tuple[int, int], fraction: float, periodic: bool, gen: np.random.Generator) -> np.ndarray:
    """``(R, C) bool``: exactly ``round(fraction R C)`` samples (at most all but one), in blobs."""
    from scipy.ndimage import gaussian_filter

    total = shape[0] * shape[1]
    count = min(int(round(fraction * total)), total - 1)
    mask = np.zeros(total, dtype=bool)
    if count > 0:
        mode = ("nearest", "wrap" if periodic else "nearest")
        field = gaussian_filter(gen.standard_normal(shape), sigma=max(1.0, min(shape) / 8), mode=mode)
        mask[np.argsort(field, axis=None, kind="stable")[:count]] = True
    return mask.reshape(shape)
