"""Configuration files: every shipped config loads; mistakes name file, key and allowed range."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from lasersurf.acquisition.plan import PlanError, ScanPlan
from lasersurf.config import ConfigError, ScannerConfig, load_config
from lasersurf.toml_files import MAX_TOML_BYTES
from lasersurf.triangulation.rig import CameraModel, RigModel, RigModelError, read_calibration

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
        ("[simulation]\nnoise = 'c270'\n", "[simulation] noise: expected one of default, none, webcam"),
        ("[simulation]\neffects = ['jpeg', 'jpg']\n", "[simulation] effects: expected a list of distinct one of drift, flicker"),
        ("[simulation]\nnoise = 'webcam'\neffects = ['jpeg']\n", "[simulation] effects: noise = \"webcam\" already has every effect"),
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


@pytest.mark.parametrize(
    "data, message",
    [
        # issue 13: each of these was accepted or ended in a traceback
        ("[plan]\nstep_deg = 5e-324\n".encode(), "[plan] step_deg: expected a number in [0.1125, 360], got 5e-324"),
        ("[plan]\nstep_deg = 0.001\n".encode(), "[plan] step_deg: expected a number in [0.1125, 360], got 0.001"),
        ("[fit]\nthreshold = nan\n".encode(), "[fit] threshold: expected a number in (0, 1000000], got nan"),
        ("[fit]\nthreshold = inf\n".encode(), "[fit] threshold: expected a number in (0, 1000000], got inf"),
        ("\ufeff[fit]\nthreshold = 0.3\n".encode("utf-16"),
         "the configuration file is UTF-16 text (it starts with a UTF-16 byte-order mark); TOML files are UTF-8"),
        (b"[fit]\nplane = '\xe9'\n", "line 2: not UTF-8 text (byte 0xe9); TOML files are UTF-8"),
        (b"[plan]\nsteps_per_revolution = " + b"9" * 5000 + b"\n", "line 2: a number of 5000 characters; the limit is 40"),
        (b"[plan]\nsteps_per_revolution = 0x" + b"f" * 5000 + b"\n", "a number of 5002 characters; the limit is 40"),
        (b"[plan]\nlasers = " + b"[" * 100_000 + b"]" * 100_000 + b"\n", "arrays and tables nested 100000 deep; the "
                                                                         "limit is 32"),
    ],
)
def test_the_issues_config_inputs_are_one_line_errors(tmp_path: Path, data: bytes, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(data)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(str(path)) and message in str(info.value), str(info.value)
    assert "\n" not in str(info.value)


def test_a_utf8_byte_order_mark_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_bytes("\ufeff[fit]\nthreshold = 0.3\n".encode("utf-8"))
    assert load_config(path).fit.threshold == 0.3


@pytest.mark.parametrize("kind", ["FIFO", "over the size limit", "directory"])
def test_config_files_that_are_not_bounded_regular_files(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "c.toml"
    if kind == "FIFO":
        os.mkfifo(path)  # reading it would block
        expected = "not a regular file (a directory, FIFO or device)"
    elif kind == "directory":
        path.mkdir()
        expected = "not a regular file"
    else:
        path.write_bytes(b"# " + b"x" * MAX_TOML_BYTES + b"\n")
        expected = f"{MAX_TOML_BYTES + 3} bytes; the limit of a configuration file is {MAX_TOML_BYTES} bytes"
    with pytest.raises(ConfigError, match=re.escape(expected)):
        load_config(path)


def test_every_toml_reader_uses_the_same_limits(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_bytes("\ufeff[plan]\n".encode("utf-16"))
    for read, error in ((ScanPlan.from_toml, PlanError), (RigModel.from_toml, RigModelError),
                        (CameraModel.from_toml, RigModelError), (read_calibration, RigModelError),
                        (load_config, ConfigError)):
        with pytest.raises(error, match="UTF-16 byte-order mark"):
            read(path)
