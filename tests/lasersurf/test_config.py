"""Configuration files: every shipped config loads; mistakes name file, key and allowed range."""

from __future__ import annotations

from pathlib import Path

import pytest

from lasersurf.config import ConfigError, ScannerConfig, load_config

CONFIGS = sorted((Path(__file__).resolve().parents[2] / "configs").glob("*.toml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_shipped_configs_load(path: Path) -> None:
    config = load_config(path)
    assert isinstance(config, ScannerConfig)
    assert config.fit.threshold > 0


def test_defaults_without_a_file() -> None:
    config = load_config(None)
    assert config.plan.step_count == 200 and config.fit.initial == (3, 6) and config.board.baudrate is None and config.board.dialect == "horus"  # None: the dialect's rate


@pytest.mark.parametrize(
    "text, message",
    [
        ("[fitt]\n", "unknown table [fitt]"),
        ("[fit]\nthreshhold = 1\n", "[fit] unknown key 'threshhold'; expected one of threshold"),
        ("[fit]\nthreshold = 'a'\n", "[fit] threshold: expected a number"),
        ("[fit]\nthreshold = -1\n", "[fit] threshold: expected a number in (0, 1000000], got -1"),
        ("[fit]\ninitial = [3]\n", "[fit] initial: expected two integers"),
        ("[fit]\nplane = 'ransac'\n", "[fit] plane: expected one of tls, paper"),
        ("[board]\nbaudrate = 1234\n", "[board] baudrate: expected one of 9600"),
        ("[camera]\nrotation = 45\n", "[camera] rotation: expected one of 0, 90, 180, 270"),
        ("[camera]\nwidth = true\n", "[camera] width: expected an integer in [16, 10000], got True"),
        ("[plan]\nsteps_per_revolution = 0\n", "[plan] steps_per_revolution: expected an integer in [1, 3200], got 0"),
        ("[detection]\nchannel = 'blue'\n", "[detection] channel: expected one of"),
        ("[simulation]\nobject_size_mm = 1000\n", "[simulation] object_size_mm: expected a number in [5, 200]"),
        ("fit = 3\n", "[fit] expected a table"),
        ("[fit\n", "not valid TOML"),
    ],
)
def test_mistakes_name_file_key_and_range(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(str(path)) and message in str(info.value)
    assert "\n" not in str(info.value)


def test_command_line_overrides_the_file(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[fit]\nthreshold = 0.5\n[plan]\nsteps_per_revolution = 90\n")
    config = load_config(path).override("fit", threshold=0.1).override("plan", steps_per_revolution=30)
    assert config.fit.threshold == 0.1 and config.plan.step_count == 30
    with pytest.raises(ConfigError, match="command line: \\[fit\\] threshold"):
        load_config(path).override("fit", threshold=-2.0)


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "none.toml")
