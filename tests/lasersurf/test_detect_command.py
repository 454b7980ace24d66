"""``lasersurf detect``: the overlay of one frame, its figures against the renderer's truth, one-line errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from lasersurf.cli import main
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import ciclop_small
from lasersurf.triangulation.triangulate import Cylinder, laser_mask

ANGLE = 30.0


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Renderer]:
    sim = ciclop_small()
    renderer = Renderer(Scene(object=make_object("vase", 60.0)), sim)
    rng = np.random.default_rng(3)
    d = tmp_path_factory.mktemp("frames")
    cv2.imwrite(str(d / "bg.png"), renderer.render(ANGLE, (), rng))
    cv2.imwrite(str(d / "l1.png"), renderer.render(ANGLE, {1}, rng))
    sim.rig.to_toml(d / "rig.toml")
    return d, renderer


def test_overlay_marks_the_rows_the_laser_lights(frames, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d, renderer = frames
    out = tmp_path / "overlay.png"
    code = main(["detect", str(d / "l1.png"), "--background", str(d / "bg.png"), "--calibration",
                 str(d / "rig.toml"), "-o", str(out)])
    assert code == 0
    overlay = cv2.imread(str(out))
    frame = cv2.imread(str(d / "l1.png"))
    assert overlay.shape == frame.shape
    # the renderer's own lit pixels inside the crop region (an independent truth of where the line is)
    truth = renderer.lit_points(ANGLE, 1)
    mask = laser_mask(renderer.sim.rig, 1, Cylinder())
    rows = np.unique(truth.rows[mask[truth.rows.astype(int), np.round(truth.columns).astype(int)]].astype(int))
    green = np.all(overlay == (0, 255, 0), axis=2)
    found = np.flatnonzero(green.any(axis=1))
    found = found[found > 60]  # below the figures' box
    assert len(np.intersect1d(found, rows)) >= 0.9 * len(rows[rows > 60])
    both = np.intersect1d(found, rows)
    off = [np.min(np.abs(np.flatnonzero(green[r]).mean() - truth.columns[truth.rows.astype(int) == r])) for r in both]
    assert np.mean(np.array(off) <= 1.5) >= 0.95, np.percentile(off, [50, 95, 100])  # green where the truth is
    message = capsys.readouterr().err
    n = int(message.split("rows found ")[1].split(" /")[0])
    assert abs(n - len(rows)) <= 0.05 * len(rows) and "threshold 12 (fixed)" in message


def test_no_line_and_a_threshold_from_the_config(frames, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d, _ = frames
    config = tmp_path / "c.toml"
    config.write_text("[detection]\nthreshold = 300.0\n")
    assert main(["detect", str(d / "l1.png"), "--background", str(d / "bg.png"), "--config", str(config),
                 "-o", str(tmp_path / "o.jpg")]) == 0
    err = capsys.readouterr().err
    assert "rows found 0 / 640" in err and "threshold 300 (fixed)" in err and "no laser line found" in err
    assert cv2.imread(str(tmp_path / "o.jpg")) is not None


@pytest.mark.parametrize(("args", "words"), [
    (["missing.png"], "no such image file"),
    (["{d}/rig.toml"], "not an image file OpenCV can read"),
    (["{d}/l1.png", "-o", "{t}/overlay.txt"], "expected an image file name ending in"),
    (["{d}/l1.png", "--background", "{t}/small.png"], "background: expected the frame's shape"),
    (["{d}/l1.png", "--calibration", "{d}/rig.toml", "--laser", "3"], "no laser 3 in this rig"),
    (["{t}/small.png", "--calibration", "{d}/rig.toml"], "expected 480 x 640 pixels (the rig's camera)"),
])
def test_errors_are_one_line(frames, tmp_path: Path, capsys: pytest.CaptureFixture[str], args, words) -> None:
    d, _ = frames
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 10, 3), np.uint8))
    argv = ["detect", *[a.format(d=d, t=tmp_path) for a in args]]
    if "-o" not in argv:
        argv += ["-o", str(tmp_path / "o.png")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lasersurf detect: error:") and words in err[0], err
    assert not (tmp_path / "o.png").exists() and not (tmp_path / "overlay.txt").exists()
