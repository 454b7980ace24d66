"""The fitting stage's options: one frozen dataclass, its defaults the only ones in the project."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

from lasersurf.fitting.errors import FitParameterError
from lasersurf.loader import check_fields, limits


@dataclass(frozen=True)
class FitOptions:
    """Options of :func:`lasersurf.fitting.fit` (the ``[fit]`` table of a configuration file).

    Parameters
    ----------
    threshold : float
        A square is accepted when every sample in it is within this closest-point distance of the
        surface (the grid's units; 0.1 = 0.1 mm for scans).
    initial : (int, int)
        ``Nu x Nv`` initial squares (the seed paper's 3 x 6).
    stencil : {"lsq", "paper"}
        How the vertices' stencils are placed: the paper snaps each vertex to its data sample with
        the tangent plane of its neighbourhood; "lsq" (default) places all of them together to
        fit the samples in the least-squares sense, pulled gently towards the paper's
        (:mod:`lasersurf.fitting.least_squares`): the same G1 surface model, far fewer patches on
        noisy data.
    plane : {"tls", "paper"}
        Tangent plane of the paper's stencils: total least squares (default; also vertical
        planes) or the paper's ``z = ax + by + c`` (eq 8).
    max_depth : int
        Deepest subdivision.
    quantile : float
        Acceptance statistic: 1 is the paper's maximum; ``q < 1`` lets a square of ``n`` samples
        keep ``floor((1 - q) n)`` of them beyond the threshold.
    window : int
        Half size, in samples, of the neighbourhood of the local fits giving tangent planes and
        derivatives (at least 3).
    cuts : bool
        Cut the grid at its discontinuities into regions fitted on their own
        (:mod:`lasersurf.fitting.discontinuities`); False fits one sheet, as the paper does.
    jump : float
        Cut where neighbouring samples are more than ``jump`` times the local spacing apart
        (depth jumps, grazing views, folds of objects that are not star-shaped).
    fold_deg : float
        Also cut where a grid line turns back by more than this angle, degrees (180: never).
    min_region : int
        Regions of fewer samples left by the cuts are rejected as outliers (mixed pixels).
    bridge : int
        Holes in the data up to this many samples across are bridged by the surface; larger
        ones, and everything beyond the data's border, are trimmed away (0: no bridging).
    drift : float
        Cells where the surface strays farther than ``drift * threshold`` (and than one sample
        spacing) from the data's own triangles (across a crack, beyond a steep border) are
        trimmed away too.
    """

    threshold: float = field(default=0.1, metadata=limits(0.0, 1e6, lo_open=True))
    initial: tuple[int, int] = field(default=(3, 6), metadata=limits(1, 10_000))
    stencil: Literal["lsq", "paper"] = "lsq"
    plane: Literal["tls", "paper"] = "tls"
    max_depth: int = field(default=8, metadata=limits(0, 30))
    quantile: float = field(default=1.0, metadata=limits(0.0, 1.0, lo_open=True))
    window: int = field(default=3, metadata=limits(3, 50))
    cuts: bool = True
    jump: float = field(default=4.0, metadata=limits(1.0, 1e6))
    fold_deg: float = field(default=150.0, metadata=limits(0.0, 180.0, lo_open=True))
    min_region: int = field(default=32, metadata=limits(1, 10**9))
    bridge: int = field(default=3, metadata=limits(0, 10**6))
    drift: float = field(default=3.0, metadata=limits(1.0, 1e6))

    def __post_init__(self) -> None:
        check_fields(self, error=FitParameterError)

    def replace(self, **changes: Any) -> FitOptions:
        """A copy with some fields changed (checked); an unknown name is a FitParameterError."""
        names = [f.name for f in fields(self)]
        unknown = sorted(set(changes) - set(names))
        if unknown:
            raise FitParameterError(f"unknown fit option {', '.join(unknown)}; expected one of {', '.join(names)}")
        return replace(self, **changes)
