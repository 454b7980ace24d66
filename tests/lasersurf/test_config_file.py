"""Writing Adjust values back to a configuration file: comments kept, the strict loader reads it, refusals."""

from __future__ import annotations

from pathlib import Path

import pytest

from lasersurf.config import ConfigError, load_config
from lasersurf.config_file import save_config

CICLOP = Path(__file__).resolve().parents[2] / "configs" / "ciclop.toml"


def test_a_hand_written_file_keeps_its_comments_and_other_tables(tmp_path: Path) -> None:
    path = tmp_path / "ciclop.toml"
    path.write_text(CICLOP.read_text())
    before = load_config(path)
    written = save_config(path, {"detection": {"threshold": 25.0, "roi": [0, 900, 100, 800]},
                                 "plan": {"exposure_s": None}})
    text = path.read_text()
    assert "# 19200 on Bluetooth builds of the firmware" in text  # a comment of another table
    assert "quantile = 0.99              # real scans have outliers" in text
    after = load_config(path)
    assert after == written
    assert after.detection.threshold == 25.0 and after.detection.roi == (0, 900, 100, 800)
    assert after.detection.channel == before.detection.channel == "red"
    assert after.board == before.board and after.fit == before.fit and after.camera == before.camera
    assert after.plan.exposure_s is None and after.plan.steps_per_revolution == before.plan.steps_per_revolution
    save_config(path, {"detection": {"roi": None}})
    assert load_config(path).detection.roi is None and "roi" not in path.read_text()


def test_a_new_file_is_created(tmp_path: Path) -> None:
    path = tmp_path / "new.toml"
    save_config(path, {"detection": {"threshold": 9.0}, "crop": {"diameter": 150.0}})
    assert path.read_text().startswith("# lasersurf configuration")
    cfg = load_config(path)
    assert cfg.detection.threshold == 9.0 and cfg.crop.diameter == 150.0


@pytest.mark.parametrize(("changes", "words"), [
    ({"detection": {"threshold": -3.0}}, "threshold"),
    ({"detection": {"colour": "red"}}, "colour"),
    ({"warp": {"speed": 9}}, "unknown table [warp]"),
])
def test_a_change_the_loader_refuses_writes_nothing(tmp_path: Path, changes, words) -> None:
    path = tmp_path / "c.toml"
    path.write_text(CICLOP.read_text())
    with pytest.raises(ConfigError, match=None) as info:
        save_config(path, changes)
    assert words in str(info.value) and str(path) in str(info.value)
    assert path.read_text() == CICLOP.read_text() and list(tmp_path.iterdir()) == [path]


def test_a_file_that_is_not_toml_is_left_alone(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("[detection\nthreshold = ")
    with pytest.raises(ConfigError, match="not valid TOML.*nothing was written"):
        save_config(path, {"detection": {"threshold": 3.0}})
    assert path.read_text() == "[detection\nthreshold = "
