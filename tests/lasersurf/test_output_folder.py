"""Output folders: a non-empty one is refused before anything is written; --overwrite replaces it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lasersurf.cli import main
from lasersurf.output_folder import OutputFolderError, claim_output_folder

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim-small.toml"


def listing(folder: Path) -> dict[str, int]:
    """Every file below ``folder`` with its modification time (ns)."""
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob("*"))}


def test_a_second_scan_is_refused_untouched_and_overwrite_replaces_the_folder(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    scan = ["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", "8", "-o", str(out)]
    assert main(scan) == 0
    before = listing(out)
    capsys.readouterr()
    assert main(scan) == 2  # as a second `make demo` did, after rewriting ground_truth/
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"lasersurf scan: error: -o {out}: the output folder is not empty; give --overwrite to replace "
                   "what it holds, or choose another -o"]
    assert listing(out) == before  # nothing written, nothing removed
    (out / "stale.txt").write_text("from another run")
    assert main([*scan, "--overwrite"]) == 0
    assert not (out / "stale.txt").exists()
    assert sorted(listing(out)) == sorted(before)  # the same outputs, made again
    assert all(listing(out)[name] > stamp for name, stamp in before.items() if (out / name).is_file())
    assert json.loads((out / "report.json").read_text())["scan"]["exit_status"] == "success"


def test_a_replay_into_its_own_scan_folder_and_kept_inputs(tmp_path: Path) -> None:
    out = tmp_path / "scan"
    assert main(["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", "8", "-o", str(out)]) == 0
    (out / "report.json").unlink()
    assert main(["-q", "replay", str(out / "session"), "-o", str(out)]) == 0  # the recording's own folder
    assert (out / "report.json").is_file()
    again = tmp_path / "again"
    assert main(["-q", "replay", str(out / "session"), "-o", str(again)]) == 0
    (again / "my-rig.toml").write_text((out / "ground_truth" / "rig.toml").read_text())
    (again / "notes.txt").write_text("x")
    assert main(["-q", "replay", str(out / "session"), "--calibration", str(again / "my-rig.toml"), "-o", str(again),
                 "--overwrite"]) == 0
    assert (again / "my-rig.toml").is_file() and not (again / "notes.txt").exists()


def test_claim_refuses_files_and_folders_that_hold_no_previous_run(tmp_path: Path) -> None:
    claim_output_folder(tmp_path / "absent", overwrite=False)
    (tmp_path / "empty").mkdir()
    claim_output_folder(tmp_path / "empty", overwrite=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputFolderError, match="expected a folder, got a file"):
        claim_output_folder(tmp_path / "file", overwrite=True)
    source = tmp_path / "src"
    source.mkdir()
    (source / "main.py").write_text("print()")
    with pytest.raises(OutputFolderError, match="not empty; give --overwrite"):
        claim_output_folder(source, overwrite=False)
    with pytest.raises(OutputFolderError, match="holds none"):  # -o . --overwrite in a source tree
        claim_output_folder(source, overwrite=True)
    assert (source / "main.py").is_file()
    run = tmp_path / "run"
    (run / "session").mkdir(parents=True)
    (run / "cloud.ply").write_text("old")
    outside = tmp_path / "elsewhere.txt"
    outside.write_text("kept")
    (run / "link").symlink_to(outside)
    claim_output_folder(run, overwrite=True)
    assert list(run.iterdir()) == [] and outside.read_text() == "kept"  # links removed, never followed
