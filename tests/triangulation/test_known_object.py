"""Known-object checks: least-squares sphere and cylinder on synthetic clouds with known truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lasersurf.triangulation.known_object import KnownObject, KnownObjectError, check_known_object


def test_sphere_size_and_form_error_on_a_noisy_cap_with_outliers() -> None:
    rng = np.random.default_rng(1)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] > -0.3]  # the bottom is not seen
    p = np.array([1.0, -2.0, 12.6]) + 12.7 * d + rng.normal(scale=0.02, size=d.shape)
    p[:20] += 3.0 * d[:20]  # reflections
    check = check_known_object(p, None, KnownObject.parse("sphere:25.4"))
    assert check["diameter_mm"] == pytest.approx(25.4, abs=0.005)
    assert check["form_error_rms_mm"] == pytest.approx(0.02, rel=0.1)
    assert check["outliers"] >= 20 and check["form_error_pv_mm"] < 0.2
    assert np.allclose(check["centre_mm"], [1.0, -2.0, 12.6], atol=0.005)


def test_a_tilted_cylinder_is_fitted_on_its_side_only() -> None:
    rng = np.random.default_rng(2)
    tilt = math.radians(1.5)
    axis = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    u = np.cross(axis, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    phi, h = rng.uniform(0, 2 * np.pi, 4000), rng.uniform(0, 60, 4000)
    radial = np.outer(np.cos(phi), u) + np.outer(np.sin(phi), v)
    side = np.array([2.0, 1.0, 0.0]) + 15.0 * radial + np.outer(h, axis) + rng.normal(scale=0.01, size=(4000, 3))
    r = 15.0 * np.sqrt(rng.uniform(0, 1, 1000))
    top = np.array([2.0, 1.0, 0.0]) + 60 * axis + np.outer(r * np.cos(phi[:1000]), u) + np.outer(r * np.sin(phi[:1000]), v)
    points = np.r_[side, top]
    normals = np.r_[radial, np.tile(axis, (1000, 1))]
    check = check_known_object(points, normals, KnownObject.parse("cylinder:30"))
    assert check["diameter_mm"] == pytest.approx(30.0, abs=0.005)
    assert check["axis_tilt_deg"] == pytest.approx(1.5, abs=0.01)
    assert check["not_on_the_shape"] == 1000 and check["form_error_rms_mm"] == pytest.approx(0.01, rel=0.1)


@pytest.mark.parametrize("text", ["sphere", "cube:20", "sphere:-3", "sphere:abc", "cylinder:nan", ""])
def test_bad_specs_are_one_line_errors(text: str) -> None:
    with pytest.raises(KnownObjectError, match="expected sphere:DIAMETER or cylinder:DIAMETER"):
        KnownObject.parse(text)


def test_too_few_points_is_an_error() -> None:
    with pytest.raises(KnownObjectError, match="at least 20 points"):
        check_known_object(np.zeros((5, 3)), None, KnownObject("sphere", 10.0))
