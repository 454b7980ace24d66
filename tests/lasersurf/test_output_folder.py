"""The output folder contract (issue 13, and make demo run again): a folder holding anything but the
command's own outputs is refused unless --overwrite, which replaces it (its inputs kept); nothing is
written before the checks pass; every file is atomic; report.json comes last."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from lasersurf.acquisition.session import SessionReader
from lasersurf.cli import main
from lasersurf.fitting.atomic_file import atomic_path, atomic_write
from lasersurf.output_folder import OutputFolderError, claim, folder_owner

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
    uid = SessionReader(out / "session").start.uid
    assert len(err) == 1 and err[0].startswith(f"lasersurf scan: error: -o {out}: the output folder is not empty, it "
                                               f"holds the outputs of scan {uid} (cloud.ply, grid.npz, ")
    assert err[0].endswith("); give --overwrite to replace them, or choose another -o")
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


def claim_output_folder(outdir: Path, *, overwrite: bool) -> None:
    claim(outdir, None, overwrite=overwrite).prepare()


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


def scan_args(out: Path, *extra: str, steps: int = 6) -> list[str]:
    return ["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", str(steps), "-o", str(out), *extra]


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder`` with its size and modification time (ns)."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def one_error(capsys: pytest.CaptureFixture[str]) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


@pytest.fixture(scope="module")
def scanned(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 6-step simulated scan of the vase."""
    out = tmp_path_factory.mktemp("first") / "scan"
    assert main(scan_args(out)) == 0
    return out


def test_a_scan_into_another_scans_folder_is_refused_and_changes_nothing(scanned: Path, capsys) -> None:
    # issue 13: a refused scan (-o over an existing scan) had already replaced ground_truth/object.ply
    before = snapshot(scanned)
    uid = SessionReader(scanned / "session").start.uid
    assert main(scan_args(scanned, "--object", "sphere")) == 2
    message = one_error(capsys)
    assert f"-o {scanned}: the output folder is not empty, it holds the outputs of scan {uid}" in message and "--overwrite" in message
    assert snapshot(scanned) == before


def test_replay_of_another_session_into_a_scans_folder_is_refused(scanned: Path, tmp_path: Path, capsys) -> None:
    # issue 13: `replay S2 -o DIR1` silently overwrote another scan's outputs beside DIR1's own session/
    other = tmp_path / "other"
    assert main(scan_args(other, steps=8)) == 0
    before = snapshot(scanned)
    assert main(["-q", "replay", str(other / "session"), "-o", str(scanned)]) == 2
    assert "holds the outputs of scan" in one_error(capsys)
    assert snapshot(scanned) == before
    # its own session may always be replayed into it, and into a replay's folder again
    assert main(["-q", "replay", str(scanned / "session"), "-o", str(scanned)]) == 0
    again = tmp_path / "again"
    for _ in range(2):
        assert main(["-q", "replay", str(other / "session"), "-o", str(again)]) == 0
    assert folder_owner(again) == f"scan {SessionReader(other / 'session').start.uid}"
    # --overwrite replaces the other scan's outputs, its recording included
    assert main(["-q", "replay", str(other / "session"), "-o", str(scanned), "--overwrite"]) == 0
    assert not (scanned / "session").exists() and not (scanned / "ground_truth").exists()
    report = json.loads((scanned / "report.json").read_text())
    assert report["scan"]["uid"] == SessionReader(other / "session").start.uid and report["scan"]["steps"] == 8


def test_resume_with_other_options_than_the_recording_is_refused(tmp_path: Path, capsys) -> None:
    # issue 13: `scan --resume S --steps 24 --object sphere` on a 6-step vase session was accepted
    # and mixed the two
    out = tmp_path / "scan"
    assert main(scan_args(out, "--port", "sim://horus?reset=22")) == 1  # stopped in step 2
    capsys.readouterr()
    before = snapshot(out)
    resume = ["--resume", str(out / "session"), "--confirm-reset"]
    assert main(scan_args(out, *resume, "--object", "sphere", steps=24)) == 2
    assert "the scan was recorded with [plan] steps_per_revolution = 6, this command asks for 24" in one_error(capsys)
    assert main(scan_args(out, *resume, "--object", "sphere")) == 2
    assert "the scan was recorded with [simulation] object = 'vase', this command asks for 'sphere'" in \
        one_error(capsys)
    assert snapshot(out) == before
    assert main(scan_args(out, *resume)) == 0  # the options it was started with
    assert SessionReader(out / "session").complete


def test_a_new_scan_with_overwrite_replaces_the_old_one(tmp_path: Path) -> None:
    out = tmp_path / "scan"
    assert main(scan_args(out, steps=8)) == 0
    first = SessionReader(out / "session").start.uid
    (out / "notes.txt").write_text("mine")
    assert main(scan_args(out, "--overwrite", steps=8)) == 0
    second = SessionReader(out / "session")
    assert second.start.uid != first and second.complete
    assert not (out / "notes.txt").exists()  # --overwrite replaces the folder, all but the command's inputs
    assert json.loads((out / "report.json").read_text())["scan"]["uid"] == second.start.uid


def test_fit_refuses_a_scans_folder_and_refits_its_own_input(scanned: Path, tmp_path: Path, capsys) -> None:
    before = snapshot(scanned)
    assert main(["-q", "fit", str(scanned / "grid.npz"), "-o", str(scanned), "--threshold", "0.5"]) == 2
    assert "holds the outputs of scan" in one_error(capsys)
    assert snapshot(scanned) == before
    out = tmp_path / "fit"
    for threshold in ("0.5", "0.3"):  # the same input again: its own outputs are replaced
        assert main(["-q", "fit", str(scanned / "grid.npz"), "-o", str(out), "--threshold", threshold]) == 0
    assert json.loads((out / "report.json").read_text())["params"]["threshold"] == 0.3
    assert main(["-q", "fit", "builtin:sphere", "-o", str(out), "--threshold", "0.5"]) == 2
    assert f"holds the outputs of fit of {(scanned / 'grid.npz').resolve()}" in one_error(capsys)


def test_claim_looks_only(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputFolderError, match="expected a folder, got a file"):
        claim(tmp_path / "f", None)
    folder = claim(tmp_path / "new" / "deeper", None)
    assert not (tmp_path / "new").exists()  # nothing made before prepare()
    assert folder.prepare().is_dir()
    (tmp_path / "unknown").mkdir()
    (tmp_path / "unknown" / "surface.json").write_text("{}")  # an output that names no one
    with pytest.raises(OutputFolderError, match="holds the outputs of unknown"):
        claim(tmp_path / "unknown", "scan abc")


# -- atomic files: a writer stopped half way (here by the file size limit, RLIMIT_FSIZE: the write
# -- fails with EFBIG after the first bytes) leaves no truncated file under the final name --------

def _limited(limit: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def test_ground_truth_is_not_left_truncated(tmp_path: Path) -> None:
    # issue 13: a kill left truncated ground_truth files 3 of 3 times
    out = tmp_path / "scan"
    child = subprocess.run([sys.executable, "-c", "import sys; from lasersurf.cli import main; sys.exit(main(sys.argv[1:]))",
                            *scan_args(out)], capture_output=True, text=True, timeout=600, preexec_fn=_limited(4096))
    assert child.returncode == 2, child.stderr
    assert child.stderr.strip().splitlines()[-1].endswith("object.ply: open3d could not write the whole mesh (disk full?)")
    truth = out / "ground_truth"
    assert not (truth / "object.ply").exists()  # the mesh (~100 kB) could not be completed
    assert [p.name for p in truth.iterdir()] == []  # its temporary file removed too


def test_rig_toml_is_replaced_whole_or_not_at_all(tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    code = textwrap.dedent(f"""
        from lasersurf.simulators.simrig import ciclop
        rig = ciclop().rig
        rig.to_toml({str(path)!r})
        import resource
        resource.setrlimit(resource.RLIMIT_FSIZE, (200, 200))
        try:
            rig.to_toml({str(path)!r})  # ~1 kB
        except OSError as exc:
            print("refused:", exc.strerror)
    """)
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert "refused: File too large" in child.stdout, child.stderr
    from lasersurf.triangulation.rig import RigModel
    from lasersurf.simulators.simrig import ciclop

    assert RigModel.from_toml(path).to_dict() == ciclop().rig.to_dict()  # the old file, whole
    assert [p.name for p in tmp_path.iterdir()] == ["rig.toml"]


def test_atomic_helpers_leave_the_old_file_when_the_writer_fails(tmp_path: Path) -> None:
    target = tmp_path / "mesh.ply"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            assert tmp.suffix == ".ply" and tmp.parent == tmp_path  # writers choose the format by suffix
            tmp.write_bytes(b"half")
            raise RuntimeError("writer died")
    with pytest.raises(OSError, match="left an empty file"):
        with atomic_path(target):
            pass  # a writer that reports success but writes nothing
    with pytest.raises(RuntimeError):
        with atomic_write(target) as fh:
            fh.write(b"half")
            raise RuntimeError("writer died")
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["mesh.ply"]


def test_a_session_killed_before_its_start_line_is_no_content(tmp_path: Path) -> None:
    # issue 13: a kill right after session.jsonl was created left a folder a new scan refused
    out = tmp_path / "scan"
    (out / "session" / "frames").mkdir(parents=True)
    (out / "session" / "session.jsonl").write_bytes(b"")
    assert folder_owner(out) is None
    assert claim(out, None).prepare() == out  # a new scan may record there (its recorder takes the folder over)
    (out / "notes.txt").write_text("x")
    with pytest.raises(OutputFolderError, match="not empty"):
        claim(out, None)
