"""Scans of one object in several poses brought into one frame: global registration, then ICP.

A turntable scan never sees the object's bottom (it stands on it) and sees its top poorly; a
second scan with the object turned over sees them. Its cloud is in its own turntable frame, so it
is registered onto the first one's:

1. global, without a starting guess: both clouds downsampled to ``voxel`` (open3d
   ``voxel_down_sample``), FPFH features (Rusu et al. 2009, radius ``5 voxel``) and open3d's
   RANSAC over feature matches (``registration_ransac_based_on_feature_matching``, 3-point
   samples pruned by edge length and distance checkers);
2. local refinement by point-to-plane ICP (Chen and Medioni 1992; ``registration_icp`` with
   ``TransformationEstimationPointToPlane``), coarse to fine on clouds downsampled to
   ``voxel / 4``, the correspondence distance shrinking from ``2 voxel`` to ``voxel / 2``.

The scans' own normals (oriented toward their cameras) serve both steps. The registration RMS
is what the final ICP minimises: the RMS distance of the source points to the tangent planes of
their nearest target points, over the source points within the last correspondence distance of
the target (their share is the ``overlap``); the RMS distance to the nearest target points
themselves (open3d's ``inlier_rmse``) is reported beside it, but holds the clouds' sample spacing
too.

RANSAC draws random samples from open3d's global seed (``seed``); open3d parallelises RANSAC and
the ICP's sums, so runs agree to rounding, not bit for bit, and seeds agree to within the ICP's
precision when the global step finds the basin (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from lasersurf.triangulation.errors import TriangulationError

if TYPE_CHECKING:  # open3d and scipy.spatial are imported where used: `merge --help` loads neither
    import open3d as o3d


class RegistrationError(TriangulationError, ValueError):
    """Clouds that cannot be registered (too few points, no normals, no overlap found)."""


MIN_POINTS = 100


@dataclass(frozen=True)
class RegistrationOptions:
    """Options of :func:`register`.

    Parameters
    ----------
    voxel : float
        Sample spacing of the global step, mm (about 1/30 of the object's size).
    ransac_iterations : int
        Most RANSAC samples tried.
    confidence : float
        RANSAC stops earlier once this sure of its best hypothesis.
    min_overlap : float
        Fewer of the source's points than this share within the final correspondence distance of
        the target is a failed registration.
    seed : int
        Seed of RANSAC's sampling.
    """

    voxel: float = 2.0
    ransac_iterations: int = 200_000
    confidence: float = 0.9999
    min_overlap: float = 0.2
    seed: int = 0

    def __post_init__(self) -> None:
        if not (self.voxel > 0 and math.isfinite(self.voxel)):
            raise RegistrationError(f"voxel: expected a positive length in mm, got {self.voxel}")
        if not 0.0 < self.min_overlap < 1.0:
            raise RegistrationError(f"min_overlap: expected a share in (0, 1), got {self.min_overlap}")


@dataclass(frozen=True, eq=False)
class Registration:
    """Where the source scan lies in the target's frame.

    Attributes
    ----------
    transform : (4, 4) float
        ``x_target = R x_source + t`` as a homogeneous matrix (mm).
    rms : float
        RMS point-to-plane distance of the final correspondences, mm.
    rms_point : float
        RMS point-to-point distance of the same correspondences (includes the sample spacing), mm.
    overlap : float
        Share of the source's (downsampled) points that have one.
    global_overlap : float
        The same after the global step alone (its share within ``1.5 voxel``).
    """

    transform: np.ndarray
    rms: float
    rms_point: float
    overlap: float
    global_overlap: float

    @property
    def rotation_deg(self) -> float:
        """Angle of the rotation, degrees."""
        return rotation_angle_deg(self.transform[:3, :3])

    def report(self) -> dict[str, Any]:
        return {"transform": np.round(self.transform, 9).tolist(), "rotation_deg": round(self.rotation_deg, 6),
                "translation_mm": np.round(self.transform[:3, 3], 6).tolist(), "rms_mm": self.rms,
                "rms_point_mm": self.rms_point,
                "overlap": round(self.overlap, 4), "global_overlap": round(self.global_overlap, 4)}


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees (0 to 180)."""
    c = (float(np.trace(rotation)) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _cloud(points: np.ndarray, normals: np.ndarray, name: str) -> o3d.geometry.PointCloud:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if len(p) < MIN_POINTS:
        raise RegistrationError(f"{name}: expected at least {MIN_POINTS} points to register, got {len(p)}")
    if n.shape != p.shape or not (np.isfinite(p).all() and np.isfinite(n).all()):
        raise RegistrationError(f"{name}: expected finite points with one normal each, got {p.shape} and {n.shape}")
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    cloud.normals = o3d.utility.Vector3dVector(n)
    return cloud


def _features(cloud: o3d.geometry.PointCloud, voxel: float) -> Any:
    import open3d as o3d

    search = o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel, max_nn=100)
    return o3d.pipelines.registration.compute_fpfh_feature(cloud, search)  # type: ignore[call-arg]  # stubs: indices is optional (all points)


def register(
    source_points: np.ndarray, source_normals: np.ndarray, target_points: np.ndarray, target_normals: np.ndarray,
    options: RegistrationOptions | None = None,
) -> Registration:
    """The rigid transform that puts the source scan onto the target scan.

    Parameters
    ----------
    source_points, target_points : (N, 3), (M, 3) float
        mm, each in its own scan's frame.
    source_normals, target_normals : (N, 3), (M, 3) float
        Unit normals (oriented, as in ``cloud.ply``).
    options : RegistrationOptions, optional

    Returns
    -------
    Registration

    Raises
    ------
    RegistrationError
        Too few points, missing normals, or the result overlaps less than ``min_overlap``.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    opt = options or RegistrationOptions()
    source = _cloud(source_points, source_normals, "source")
    target = _cloud(target_points, target_normals, "target")
    v = opt.voxel
    src_down, tgt_down = source.voxel_down_sample(v), target.voxel_down_sample(v)
    for c in (src_down, tgt_down):
        c.normalize_normals()
    o3d.utility.random.seed(opt.seed)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        coarse = reg.registration_ransac_based_on_feature_matching(
            src_down, tgt_down, _features(src_down, v), _features(tgt_down, v), True, 1.5 * v,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * v)],
            reg.RANSACConvergenceCriteria(opt.ransac_iterations, opt.confidence),
        )
        src_fine, tgt_fine = source, target
        transform = np.asarray(coarse.transformation)
        result = None
        for distance in (2.0 * v, v, v / 2):
            result = reg.registration_icp(
                src_fine, tgt_fine, distance, transform, reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=100),
            )
            transform = np.asarray(result.transformation)
    assert result is not None
    if result.fitness < opt.min_overlap:
        raise RegistrationError(
            f"registration failed: only {100 * result.fitness:.0f} % of the scan found the other within "
            f"{v / 2:g} mm (expected at least {100 * opt.min_overlap:.0f} %); the scans may not overlap enough, "
            "or try another --voxel (about 1/30 of the object's size)"
        )
    return Registration(transform=transform.copy(), rms=_plane_rms(source, target, transform, v / 2),
                        rms_point=float(result.inlier_rmse), overlap=float(result.fitness),
                        global_overlap=float(coarse.fitness))


def _plane_rms(source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, transform: np.ndarray,
               distance: float) -> float:
    """RMS distance of the moved source points to the tangent planes of their nearest target points
    within ``distance``, mm."""
    from scipy.spatial import cKDTree

    p, _ = transform_cloud(transform, np.asarray(source.points), np.asarray(source.normals))
    q, n = np.asarray(target.points), np.asarray(target.normals)
    d, idx = cKDTree(q).query(p, distance_upper_bound=distance)
    hit = np.isfinite(d)
    if not hit.any():
        return math.inf
    res = np.einsum("ij,ij->i", p[hit] - q[idx[hit]], n[idx[hit]])
    return float(np.sqrt(np.mean(res**2)))


def transform_cloud(transform: np.ndarray, points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and normals moved by a rigid ``(4, 4)`` transform."""
    r, t = np.asarray(transform)[:3, :3], np.asarray(transform)[:3, 3]
    return np.asarray(points) @ r.T + t, np.asarray(normals) @ r.T
