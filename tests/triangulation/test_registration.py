"""Registration of oriented clouds: a scan onto a moved copy of itself (exact answer), failures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from lasersurf.triangulation.registration import (
    RegistrationError, RegistrationOptions, register, rotation_angle_deg, transform_cloud,
)

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "merge-animal"


def scan(name: str) -> tuple[np.ndarray, np.ndarray]:
    cloud = o3d.io.read_point_cloud(str(FIXTURE / name / "cloud.ply"))
    return np.asarray(cloud.points), np.asarray(cloud.normals)


def moved(angle_deg: float, axis: np.ndarray, shift: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = o3d.geometry.get_rotation_matrix_from_axis_angle(np.radians(angle_deg) * axis / np.linalg.norm(axis))
    t[:3, 3] = shift
    return t


def test_a_scan_is_found_on_a_turned_over_copy_of_itself() -> None:
    p, n = scan("upright")
    truth = moved(150.0, np.array([1.0, 0.3, 0.2]), np.array([12.0, -30.0, 45.0]))
    q, m = transform_cloud(truth, p, n)
    r = register(p, n, q, m)
    assert rotation_angle_deg(r.transform[:3, :3] @ truth[:3, :3].T) < 0.01
    assert np.linalg.norm(r.transform[:3, 3] - truth[:3, 3]) < 0.01
    assert r.rms < 1e-3 and r.overlap > 0.99
    assert r.report()["rotation_deg"] == pytest.approx(150.0, abs=0.01)


def test_runs_and_seeds_agree_to_rounding() -> None:
    # open3d parallelises RANSAC and the ICP's sums: not bit-identical, the same to rounding
    p, n = scan("turned")
    q, m = scan("upright")
    a, b, c = register(p, n, q, m), register(p, n, q, m), register(p, n, q, m, RegistrationOptions(seed=7))
    for other in (b, c):
        assert rotation_angle_deg(a.transform[:3, :3] @ other.transform[:3, :3].T) < 1e-4
        assert np.abs(a.transform[:3, 3] - other.transform[:3, 3]).max() < 1e-4


def test_too_little_overlap_is_a_failed_registration() -> None:
    p, n = scan("turned")
    q, m = scan("upright")
    with pytest.raises(RegistrationError, match="registration failed: only .* % of the scan"):
        register(p, n, q, m, RegistrationOptions(min_overlap=0.995))


def test_bad_clouds_and_options_are_one_line_errors() -> None:
    p, n = scan("upright")
    with pytest.raises(RegistrationError, match="at least 100 points"):
        register(p[:50], n[:50], p, n)
    with pytest.raises(RegistrationError, match="one normal each"):
        register(p, n[:-1], p, n)
    with pytest.raises(RegistrationError, match="voxel"):
        RegistrationOptions(voxel=0.0)
