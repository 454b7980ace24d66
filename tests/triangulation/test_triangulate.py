"""The crop cylinder's table is loaded strictly (file, table and key named)."""

from __future__ import annotations

import pytest

from lasersurf.triangulation.triangulate import CropError, Cylinder


def test_crop_tables_are_loaded_strictly() -> None:
    assert Cylinder.from_dict({"diameter": 150, "z_min": 1}) == Cylinder(150.0, 200.0, 1.0)
    with pytest.raises(CropError, match=r"^f.toml: \[crop\] unknown key 'radius'; expected one of diameter, height"):
        Cylinder.from_dict({"radius": 50}, source="f.toml")
    with pytest.raises(CropError, match=r"^f.toml: \[crop\] diameter: expected a number > 0, got '150'$"):
        Cylinder.from_dict({"diameter": "150"}, source="f.toml")
    with pytest.raises(CropError, match=r"^f.toml: \[crop\] height: expected more than z_min \(10 mm\), got 5$"):
        Cylinder.from_dict({"height": 5, "z_min": 10}, source="f.toml")
