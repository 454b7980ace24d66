"""Laser line detection against the renderer's exact lit points, per simulated camera (issue 15).

Run: ``.venv/bin/python -m benchmarks.detection_truth [--effects] [--rig ciclop|ciclop_small]``
(prints Markdown tables; no assertion; ~15 min on 2 busy cores, ~35 with ``--effects``).

For each camera (``none``: noise-free, ``default``: Gaussian read noise, ``webcam``: every effect
of :mod:`lasersurf.simulators.webcam`) and object (vase, sphere, box; the webcam's with colour
patches and gloss), 6 table angles x 2 lasers, each detector is scored by
:func:`lasersurf.simulators.line_score.score_line` (2 px across the line): the fraction of truly
lit rows found (worst frame and all frames) and of peaks off the line (worst frame and all), and
the RMS error of the on-line peaks. Each frame is detected twice: whole, and within the laser's
footprint in the default crop cylinder (how a scan's reconstruction calls it; the truth then only
the lit points inside that mask). ``--effects`` adds one table per webcam effect on its own (vase).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

from lasersurf.simulators.line_score import LineScore, score_line
from lasersurf.simulators.renderer import LitPoints, Renderer
from lasersurf.simulators.scene import Scene, webcam_object
from lasersurf.simulators.simrig import ciclop, ciclop_small
from lasersurf.simulators.webcam import EFFECTS, WEBCAM, WebcamEffects, webcam_effects
from lasersurf.triangulation.laser_line import DetectionConfig, detect_line
from lasersurf.triangulation.triangulate import Cylinder, laser_mask

def horus_defaults(frame: np.ndarray, background: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Horus 0.2's scan segmentation with its shipped defaults, as its source describes it
    (bq/horus ``engine/algorithms/laser_segmentation.py`` and the profile defaults in
    ``util/profile.py``; rewritten here, not copied): red channel with the background removed,
    threshold 50 (to zero), 5 x 5 box blur, threshold 50 again, a window of +-8 px around each
    row's brightest pixel, centre of mass per row, then the segmented Gaussian filter (sigma 2
    rows along each run of consecutive rows)."""
    red = cv2.subtract(frame[..., 2], background[..., 2])
    if mask is not None:
        red = np.where(mask, red, 0).astype(np.uint8)
    red = cv2.threshold(red, 50, 255, cv2.THRESH_TOZERO)[1]
    red = cv2.blur(red, (5, 5))
    red = cv2.threshold(red, 50, 255, cv2.THRESH_TOZERO)[1].astype(np.float64)
    peak = np.argmax(red, axis=1)
    cols = np.arange(red.shape[1])[None, :]
    red[np.abs(cols - peak[:, None]) > 8] = 0.0
    total = red.sum(axis=1)
    rows = np.flatnonzero(total > 0)
    u = (red[rows] * cols).sum(axis=1) / total[rows]
    breaks = np.flatnonzero(np.diff(rows) > 1) + 1
    u = np.concatenate([gaussian_filter1d(seg, 2.0) if len(seg) > 1 else seg for seg in np.split(u, breaks)])
    return rows, u


DETECTORS = {
    "fixed 12 DN (before)": DetectionConfig(noise_factor=0.0, support=0),
    "Otsu": DetectionConfig(otsu=True, noise_factor=0.0, support=0),
    "noise 3 sigma, support 3": DetectionConfig(noise_factor=3.0, support=3),
    "noise 4 sigma, support 2 (default)": DetectionConfig(noise_factor=4.0, support=2),
    "Horus 0.2 defaults": "horus",
}
ANGLES = (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)


def inside(truth: LitPoints, mask: np.ndarray) -> LitPoints:
    """The lit points whose pixel is in ``mask``."""
    keep = mask[truth.rows, np.clip(np.round(truth.columns).astype(int), 0, mask.shape[1] - 1)]
    return LitPoints(truth.laser, truth.angle_deg, truth.rows[keep], truth.columns[keep], truth.pixels[keep],
                     truth.points_camera[keep], truth.points_table[keep], truth.points_object[keep], truth.surface[keep])


def detect(cfg: DetectionConfig | str, frame: np.ndarray, background: np.ndarray,
           mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if cfg == "horus":
        return horus_defaults(frame, background, mask)
    assert isinstance(cfg, DetectionConfig)
    det = detect_line(frame, background, config=cfg, mask=mask)
    return det.rows, det.columns


def scores(renderer: Renderer, detectors: dict[str, DetectionConfig | str], *, seed: int = 1) -> dict[tuple[str, bool], list[LineScore]]:
    """Per (detector, masked), the score of every (angle, laser) frame of ``renderer``."""
    rng = np.random.default_rng(seed)
    out: dict[tuple[str, bool], list[LineScore]] = {(name, m): [] for name in detectors for m in (False, True)}
    masks = {laser: laser_mask(renderer.sim.rig, laser, Cylinder()) for laser in (1, 2)}
    for angle in ANGLES:
        background = renderer.render(angle, (), rng)
        for laser in (1, 2):
            frame = renderer.render(angle, {laser}, rng)
            truth = renderer.lit_points(angle, laser)
            for name, cfg in detectors.items():
                out[name, False].append(score_line(*detect(cfg, frame, background, None), truth))
                rows, cols = detect(cfg, frame, background, masks[laser])
                out[name, True].append(score_line(rows, cols, inside(truth, masks[laser])))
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


def table(rows: list[tuple[str, str, tuple[float, float, float, float, float], tuple[float, float, float, float, float]]],
          first: str) -> str:
    lines = [f"| {first} | detector | found % (worst / all) | off-line % (worst / all) | RMS px "
             "| in crop mask: found % | off-line % | RMS px |", "|---|---|---|---|---|---|---|---|"]
    for a, b, (fw, fa, ow, oa, rms), (mfw, mfa, mow, moa, mrms) in rows:
        lines.append(f"| {a} | {b} | {fw:.1f} / {fa:.1f} | {ow:.2f} / {oa:.2f} | {rms:.3f} "
                     f"| {mfw:.1f} / {mfa:.1f} | {mow:.2f} / {moa:.2f} | {mrms:.3f} |")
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
        per: dict[tuple[str, bool], list[LineScore]] = {}
        for shape in args.objects.split(","):
            for key, got in scores(renderer_for(args.rig, fx, shape, noise), DETECTORS).items():
                per.setdefault(key, []).extend(got)
        rows += [(camera, name, summary(per[name, False]), summary(per[name, True])) for name in DETECTORS]
        print(f"done: {camera}", flush=True)
    print(f"\n{args.rig}, objects {args.objects}, {len(ANGLES)} angles x 2 lasers each\n")
    print(table(rows, "camera"), flush=True)
    if args.effects:
        rows = []
        for effect in EFFECTS:
            got = scores(renderer_for(args.rig, webcam_effects([effect]), "vase"), DETECTORS)
            rows += [(effect, name, summary(got[name, False]), summary(got[name, True])) for name in DETECTORS]
            print(f"done: {effect}", flush=True)
        print(f"\n{args.rig}, vase, each effect on its own (on the default read noise)\n")
        print(table(rows, "effect"))


if __name__ == "__main__":
    main()
