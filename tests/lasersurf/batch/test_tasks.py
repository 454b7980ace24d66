"""Batch tasks: names, refusals, option fingerprints, one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from lasersurf.batch.tasks import (
    ReplayTask, error_line, options_digest, replay_tasks, run_task, session_name, simulate_tasks,
)
from lasersurf.commands.options import Overrides
from lasersurf.config import ConfigError, ScannerConfig


def test_session_names() -> None:
    assert session_name(Path("/scans/mug/session")) == "mug"
    assert session_name(Path("/scans/mug-2024")) == "mug-2024"


def test_two_sessions_of_one_name_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="same folder 'mug'"):
        replay_tasks([tmp_path / "a" / "mug" / "session", tmp_path / "b" / "mug"])
    with pytest.raises(ConfigError, match="given twice"):
        replay_tasks([tmp_path / "mug", tmp_path / "mug"])


def test_replay_tasks_have_absolute_paths_and_options() -> None:
    (task,) = replay_tasks([Path("scans/mug/session")], overrides=Overrides(threshold=0.05))
    assert Path(task.session).is_absolute() and task.name == "mug" and task.overrides.threshold == 0.05


def test_simulate_tasks_object_x_noise_x_seed(tmp_path: Path) -> None:
    mesh = tmp_path / "part.obj"
    tasks = simulate_tasks(ScannerConfig(), objects=["sphere", str(mesh)], seeds=[1, 2], noises=["default", "none"])
    assert [t.name for t in tasks] == [
        "sphere-seed1", "sphere-seed2", "sphere-seed1-nonoise", "sphere-seed2-nonoise",
        "part-seed1", "part-seed2", "part-seed1-nonoise", "part-seed2-nonoise",
    ]
    assert tasks[4].config.simulation.object == str(mesh.resolve()) and tasks[3].config.simulation.seed == 2
    assert tasks[3].config.simulation.noise == "none"
    assert len({options_digest(t) for t in tasks}) == len(tasks)


def test_a_bad_seed_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="seed"):
        simulate_tasks(ScannerConfig(), objects=["sphere"], seeds=[-1])


def test_options_digest_follows_what_changes_the_outputs() -> None:
    base = ReplayTask("mug", "/s/mug/session")
    assert options_digest(base) == options_digest(ReplayTask("mug", "/s/mug/session"))
    assert options_digest(base) != options_digest(ReplayTask("mug", "/s/mug/session", overrides=Overrides(threshold=1)))
    assert options_digest(base) != options_digest(ReplayTask("mug", "/s/mug/session", config=ScannerConfig()))


def test_a_task_error_is_a_failed_row_with_one_line(tmp_path: Path) -> None:
    result = run_task(ReplayTask("nope", str(tmp_path / "nope")), str(tmp_path / "out"))
    assert result["status"] == "failed" and result["worker"] is None and "report" not in result
    assert result["error"].startswith("error: ") and "not a session" in result["error"]
    assert "\n" not in result["error"] and result["seconds"] >= 0


def test_error_lines() -> None:
    assert error_line(FileNotFoundError(2, "No such file or directory", "/x/y")) == "error: No such file or directory: /x/y"
    assert error_line(ConfigError("bad key\nmore")) == "error: bad key"
