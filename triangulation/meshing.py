"""A watertight mesh of an oriented point cloud: open3d's screened Poisson reconstruction, density-trimmed.

For shapes one grid sheet cannot hold (handles, overhangs, several scans merged), the implicit
surface of Kazhdan and Hoppe's screened Poisson reconstruction (2013; open3d's
``create_from_point_cloud_poisson``, the original implementation) fits the oriented cloud. Where
the cloud has no samples (the bottom a turntable never sees, the top a grazing camera misses) the
solver still closes the surface, with little support: vertices whose sample density is in the
lowest ``trim`` fraction are removed (the balloons Poisson blows beyond the data), and the report
says whether what is left is still closed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d

from lasersurf.triangulation.errors import TriangulationError


class MeshingError(TriangulationError, ValueError):
    """A cloud that cannot be meshed (too few points, no normals)."""


MIN_POINTS = 100


@dataclass(frozen=True, eq=False)
class PoissonMesh:
    """A reconstructed mesh and what was done to make it.

    Attributes
    ----------
    vertices : (V, 3) float
    triangles : (T, 3) int
        Counter-clockwise seen from outside (the side the normals point to).
    depth : int
    trimmed : int
        Vertices removed as unsupported.
    closed : bool
        Every edge shared by exactly two triangles (no border: printable).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    depth: int
    trimmed: int
    closed: bool

    def report(self) -> dict[str, Any]:
        return {"vertices": int(len(self.vertices)), "triangles": int(len(self.triangles)), "depth": self.depth,
                "trimmed_vertices": self.trimmed, "closed": self.closed}


def poisson_mesh(points: np.ndarray, normals: np.ndarray, *, depth: int = 8, trim: float = 0.02) -> PoissonMesh:
    """Screened Poisson reconstruction of an oriented cloud, its least supported vertices removed.

    Parameters
    ----------
    points : (N, 3) float
        mm.
    normals : (N, 3) float
        Unit, pointing out of the object (toward the cameras that saw the points).
    depth : int
        Octree depth: the finest cells are ``2**-depth`` of the cloud's extent (8: 0.4 mm on a
        100 mm object).
    trim : float
        Remove the vertices whose density (the samples supporting them) is below this quantile
        of all vertices' densities (0: keep everything, closed).

    Returns
    -------
    PoissonMesh
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if len(p) < MIN_POINTS:
        raise MeshingError(f"Poisson reconstruction: expected at least {MIN_POINTS} points, got {len(p)}")
    if n.shape != p.shape or not (np.isfinite(p).all() and np.isfinite(n).all()):
        raise MeshingError(f"Poisson reconstruction: expected finite points and normals of one shape, got {p.shape}, {n.shape}")
    if not 0.0 <= trim < 1.0:
        raise MeshingError(f"trim: expected a quantile in [0, 1), got {trim}")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    cloud.normals = o3d.utility.Vector3dVector(n)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, support = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=depth)
    density = np.asarray(support, dtype=np.float64)
    trimmed = 0
    if trim > 0 and len(density):
        low = density < np.quantile(density, trim)
        trimmed = int(low.sum())
        mesh.remove_vertices_by_mask(low)  # type: ignore[arg-type]  # open3d's stubs miss numpy masks
    mesh.remove_unreferenced_vertices()
    return PoissonMesh(vertices=np.asarray(mesh.vertices).copy(), triangles=np.asarray(mesh.triangles).copy(),
                       depth=depth, trimmed=trimmed, closed=bool(mesh.is_edge_manifold(allow_boundary_edges=False)))
