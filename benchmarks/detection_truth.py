"""Laser line detection against the renderer's exact lit points, per simulated camera (issue 15).

Run: ``.venv/bin/python -m benchmarks.detection_truth [--effects] [--rig ciclop|ciclop_small]``
(prints Markdown tables; no assertion; ~5 min on 2 cores, ~15 with ``--effects``).

For each camera (``none``: noise-free, ``default``: Gaussian read noise, ``webcam``: every effect
of :mod:`lasersurf.simulators.webcam`) and object (vase, sphere, box; the webcam's with colour
patches and gloss), 6 table angles x 2 lasers, each detector is scored by
:func:`lasersurf.simulators.line_score.score_line` (2 px across the line): the fraction of truly
lit rows found (worst frame and all frames) and of peaks off the line (worst frame and all), and
the RMS error of the on-line peaks. ``--effects`` adds one table per webcam effect on its own (vase).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable

import numpy as np

from lasersurf.simulators.line_score import LineScore, score_line
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, webcam_object
from lasersurf.simulators.simrig import ciclop, ciclop_small
from lasersurf.simulators.webcam import EFFECTS, WEBCAM, WebcamEffects, webcam_effects
from lasersurf.triangulation.laser_line import DetectionConfig, detect_line

DETECTORS = {
    "fixed 12 DN (before)": DetectionConfig(noise_factor=0.0, support=0),
    "Otsu": DetectionConfig(otsu=True, noise_factor=0.0, support=0),
    "default (noise 3 sigma, support 2)": DetectionConfig(),
}
ANGLES = (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)


def scores(renderer: Renderer, detectors: dict[str, DetectionConfig], *, seed: int = 1) -> dict[str, list[LineScore]]:
    """Per detector, the score of every (angle, laser) frame of ``renderer``."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[LineScore]] = {name: [] for name in detectors}
    for angle in ANGLES:
        background = renderer.render(angle, (), rng)
        for laser in (1, 2):
            frame = renderer.render(angle, {laser}, rng)
            truth = renderer.lit_points(angle, laser)
            for name, cfg in detectors.items():
                det = detect_line(frame, background, config=cfg)
                out[name].append(score_line(det.rows, det.columns, truth))
    return out


def summary(frames: Iterable[LineScore]) -> tuple[float, float, float, float, float]:
    """Worst and overall found %, worst and overall off-line %, RMS error of the on-line peaks, px."""
    fs = list(frames)
    found = [f.found_fraction for f in fs]
    off = [f.off_fraction for f in fs]
    total_found = sum(f.found for f in fs) / max(sum(f.lit_rows for f in fs), 1)
    total_off = sum(f.off_line for f in fs) / max(sum(f.peaks for f in fs), 1)
    err = np.concatenate([f.errors for f in fs]) if fs else np.zeros(0)
    rms = float(np.sqrt(np.mean(err**2))) if len(err) else float("nan")
    return 100 * min(found), 100 * total_found, 100 * max(off), 100 * total_off, rms


def renderer_for(rig_name: str, effects: WebcamEffects, shape: str, noise: bool = True) -> Renderer:
    sim = ciclop() if rig_name == "ciclop" else ciclop_small()
    if not noise:
        sim = sim.with_params(noise_sigma=0.0)
    return Renderer(Scene(object=webcam_object(shape, 80.0, effects)), sim.with_params(effects=effects))


def table(rows: list[tuple[str, str, tuple[float, float, float, float, float]]], first: str) -> str:
    lines = [f"| {first} | detector | found % (worst / all) | off-line % (worst / all) | RMS px |", "|---|---|---|---|---|"]
    for a, b, (fw, fa, ow, oa, rms) in rows:
        lines.append(f"| {a} | {b} | {fw:.1f} / {fa:.1f} | {ow:.2f} / {oa:.2f} | {rms:.3f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rig", choices=("ciclop", "ciclop_small"), default="ciclop")
    parser.add_argument("--effects", action="store_true", help="also each webcam effect on its own (vase)")
    parser.add_argument("--objects", default="vase,sphere,box")
    args = parser.parse_args()
    cameras = {"none": (WebcamEffects(), False), "default": (WebcamEffects(), True), "webcam": (WEBCAM, True)}
    rows = []
    for camera, (fx, noise) in cameras.items():
        per: dict[str, list[LineScore]] = {name: [] for name in DETECTORS}
        for shape in args.objects.split(","):
            for name, got in scores(renderer_for(args.rig, fx, shape, noise), DETECTORS).items():
                per[name] += got
        rows += [(camera, name, summary(per[name])) for name in DETECTORS]
        print(f"done: {camera}", flush=True)
    print(f"\n{args.rig}, objects {args.objects}, {len(ANGLES)} angles x 2 lasers each\n")
    print(table(rows, "camera"), flush=True)
    if args.effects:
        rows = []
        for effect in EFFECTS:
            got = scores(renderer_for(args.rig, webcam_effects([effect]), "vase"), DETECTORS)
            rows += [(effect, name, summary(got[name])) for name in DETECTORS]
            print(f"done: {effect}", flush=True)
        print(f"\n{args.rig}, vase, each effect on its own (on the default read noise)\n")
        print(table(rows, "effect"))


if __name__ == "__main__":
    main()
