"""Frames to grids: sphere scans against the true surface, distortion, periodic grids, determinism, files."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lasersurf import fitting
from lasersurf.fitting.grid_io import read_grid
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, sphere
from lasersurf.simulators.simrig import SimulatedRig, ciclop_small
from lasersurf.triangulation.grid_builder import GridBuildError, GridBuilder, ReconstructionConfig, is_full_turn
from lasersurf.triangulation.rig import CameraModel, RigModel
from lasersurf.triangulation.triangulate import CropError, Cylinder, laser_mask, triangulate

RADIUS = 30.0


def scan(renderer: Renderer, rig: RigModel, steps: int, *, seed: int | None = 5, config: ReconstructionConfig | None = None,
         frames: list | None = None) -> GridBuilder:
    """A full-turn scan: per step a background, then each laser alone (frames kept in ``frames``)."""
    rng = np.random.default_rng(seed) if seed is not None else None
    builder = GridBuilder(rig, config)
    for step in range(steps):
        angle = step * 360.0 / steps
        captures = [(0, renderer.render(angle, (), rng))] + [(k, renderer.render(angle, {k}, rng)) for k in (1, 2)]
        for laser, frame in captures:
            builder.add(step, angle, laser, frame)
            if frames is not None:
                frames.append((step, angle, laser, frame))
    return builder


def sphere_rms(builder: GridBuilder) -> tuple[float, int]:
    pts, _, _ = builder.cloud()
    d = np.linalg.norm(pts - [0.0, 0.0, RADIUS], axis=1) - RADIUS
    return float(np.sqrt(np.mean(d**2))), len(pts)


@pytest.fixture(scope="module")
def noise_free() -> tuple[SimulatedRig, Renderer]:
    sim = ciclop_small(noise_sigma=0.0)
    return sim, Renderer(Scene(object=sphere(2 * RADIUS)), sim)


def test_noise_free_sphere_with_the_true_rig(noise_free) -> None:
    sim, renderer = noise_free
    builder = scan(renderer, sim.rig, 12, seed=None)
    rms, n = sphere_rms(builder)
    assert n > 3000
    assert rms <= 0.02, rms


def test_capture_points_are_the_clouds_points_of_each_capture(noise_free) -> None:
    sim, renderer = noise_free
    builder = scan(renderer, sim.rig, 6, seed=None)
    parts = [builder.capture_points(k, step) for k in (1, 2) for step in range(6)]
    live = np.concatenate([p for p, _ in parts])
    live_colours = np.concatenate([c for _, c in parts])
    pts, cols, _ = builder.cloud()
    assert len(live) == len(pts) > 1000
    assert np.all(np.isfinite(live)) and live_colours.dtype == np.uint8
    assert sorted(map(tuple, np.column_stack([live, live_colours]))) == sorted(map(tuple, np.column_stack([pts, cols])))
    with pytest.raises(GridBuildError, match="laser 1, step 6: no such capture"):
        builder.capture_points(1, 6)


def test_ground_truth_pixels_triangulate_onto_the_true_points(noise_free) -> None:
    sim, renderer = noise_free
    truth = renderer.lit_points(40.0, 1)
    pts = triangulate(sim.rig, 1, np.column_stack([truth.columns, truth.rows]), 40.0)
    np.testing.assert_allclose(pts, truth.points_object, atol=1e-6)


def test_strong_distortion_is_removed() -> None:
    base = ciclop_small(noise_sigma=0.0)
    cam = base.rig.camera
    strong = CameraModel(cam.width, cam.height, cam.matrix, (-0.35, 0.15, 0.001, -0.001, 0.0))
    sim = base.with_camera(strong)
    renderer = Renderer(Scene(object=sphere(2 * RADIUS)), sim)
    with_undistortion = sphere_rms(scan(renderer, sim.rig, 6, seed=None))[0]
    without = sphere_rms(scan(renderer, sim.rig, 6, seed=None, config=ReconstructionConfig(undistort=False)))[0]
    assert with_undistortion <= 0.02, with_undistortion
    assert without > 20 * with_undistortion, (without, with_undistortion)


def test_full_turn_grid_is_periodic_feeds_fit_and_processing_is_deterministic(noise_free, tmp_path) -> None:
    sim = ciclop_small()
    renderer = Renderer(Scene(object=sphere(2 * RADIUS)), sim)
    frames: list = []
    live = scan(renderer, sim.rig, 24, frames=frames)
    rms, _ = sphere_rms(live)
    assert rms <= 0.05, rms  # true rig, default noise (the calibrated-rig check is in test_calibration)
    for k in (1, 2):
        g = live.laser_grid(k)
        assert g.periodic and g.shape[1] == 24
        np.testing.assert_allclose(g.angles, np.arange(24) * 15.0)
    merged = live.merged_grid()
    assert merged.periodic and merged.valid_count > 0.5 * merged.points.size / 3

    def rms(grid) -> float:
        d = np.linalg.norm(grid.points[grid.valid] - [0.0, 0.0, RADIUS], axis=1) - RADIUS
        return float(np.sqrt(np.mean(d**2)))

    # the lasers sliced in the same planes and merged by height: no worse than the better laser
    # (here better: where both see a point their noise averages out)
    assert rms(merged) <= min(rms(live.laser_grid(k)) for k in (1, 2))
    assert merged.heights is not None and np.all(np.diff(merged.heights) > 0)
    assert np.all(np.diff(merged.angles) > 0) and merged.angles[-1] - merged.angles[0] < 360.0
    uniform = live.merged_grid(heights=40)
    np.testing.assert_allclose(uniform.points[..., 2][uniform.valid], np.broadcast_to(uniform.heights[:, None], uniform.shape)[uniform.valid])
    result = fitting.fit(uniform, threshold=0.1)
    assert result.grid is uniform and len(result.surface.control_nets) > 0
    assert np.nanmedian(result.errors) < 0.1  # the sphere's grid is fitted, without any conversion
    # a replay: the same frames in another arrival order give bit-identical grids
    replay = GridBuilder(sim.rig)
    for step, angle, laser, frame in sorted(frames, key=lambda f: (-f[0], f[2])):
        replay.add(step, angle, laser, frame.copy())
    for k in (1, 2):
        assert np.array_equal(live.laser_grid(k).points, replay.laser_grid(k).points, equal_nan=True)
    assert np.array_equal(merged.points, replay.merged_grid().points, equal_nan=True)
    # files: npz through fitting.grid_io, binary PLY with normals and (balanced) colours
    out = live.write(tmp_path / "scan")
    back = read_grid(out["grid"])
    assert back.periodic and np.array_equal(back.points, merged.points, equal_nan=True)
    data = out["cloud"].read_bytes()
    head, body = data.split(b"end_header\n", 1)
    n = int(head.split(b"element vertex ")[1].split(b"\n")[0])
    assert b"binary_little_endian" in head and len(body) == 27 * n
    rec = np.frombuffer(body, dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)])
    pts, cols, _ = live.cloud()
    np.testing.assert_allclose(rec["p"], pts, atol=1e-4)
    np.testing.assert_allclose(rec["n"], live.normals()[0], atol=1e-6)
    assert np.array_equal(rec["c"], cols) and cols.mean() > 10  # coloured from the background frames


def test_laser_mask_covers_the_object_line_and_excludes_the_wall(noise_free) -> None:
    sim, renderer = noise_free
    for k in (1, 2):
        mask = laser_mask(sim.rig, k, Cylinder(diameter=80.0, height=70.0))
        truth = renderer.lit_points(0.0, k)
        obj = truth.on("object")
        assert mask[obj.rows, np.round(obj.columns).astype(int)].all()
        wall = truth.on("background")
        assert not mask[wall.rows, np.round(wall.columns).astype(int)].any()


def test_errors() -> None:
    sim = ciclop_small()
    builder = GridBuilder(sim.rig)
    with pytest.raises(GridBuildError, match="pixels"):
        builder.add(0, 0.0, 1, np.zeros((10, 10, 3), np.uint8))
    frame = np.zeros((sim.rig.camera.height, sim.rig.camera.width, 3), np.uint8)
    with pytest.raises(GridBuildError, match="laser"):
        builder.add(0, 0.0, 7, frame)
    with pytest.raises(GridBuildError, match="no captures"):
        builder.laser_grid(1)
    builder.add(0, 0.0, 1, frame)
    with pytest.raises(GridBuildError, match="crop"):
        builder.laser_grid(1)
    with pytest.raises(CropError):
        Cylinder(diameter=-1.0)
    assert is_full_turn(np.arange(8) * 45.0) and not is_full_turn(np.arange(8) * 40.0)
    with pytest.raises(GridBuildError, match="steps_per_rev"):
        GridBuilder(sim.rig, steps_per_rev=0)


def test_a_full_turn_is_even_to_within_one_motor_step_of_the_board() -> None:
    # 30 plan steps of 12 deg on a 1600-step motor: 53.3 motor steps each, reported as 53 or 54
    # whole steps (11.925 or 12.15 deg), up to 0.15 deg off the mean step
    motor = 360.0 / 1600
    angles = np.round(np.arange(30) * 12.0 / motor) * motor
    assert is_full_turn(angles, steps_per_rev=1600)
    assert not is_full_turn(angles, steps_per_rev=3200)  # a finer motor would have come closer
    assert not is_full_turn(angles)  # exact angles are held to 1e-3 of the step
    assert replace(ReconstructionConfig(), undistort=False).undistort is False
