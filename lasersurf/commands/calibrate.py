"""``lasersurf calibrate``: camera intrinsics, laser planes and turntable (real rig or --simulate)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from lasersurf.acquisition.calibration_plan import KINDS
from lasersurf.commands import HELP
from lasersurf.commands.options import add_output_options, effect_list
from lasersurf.simulators.webcam import EFFECTS, NOISES

EPILOG = """examples:
  lasersurf calibrate all --simulate -o out/calib                        # simulated Ciclop, true rig in ground_truth/
  lasersurf calibrate lasers --simulate --config configs/sim-small.toml -o out/calib-small
  lasersurf calibrate intrinsics --frames 'shots/*.png' --pattern chessboard:9x6:12 -o calib
  lasersurf calibrate lasers --config configs/ciclop.toml --camera-calibration calib/camera.toml \\
      --pattern chessboard:9x6:12 --origin-height 29.0 -o calib
  lasersurf calibrate lasers --replay calib/session --camera-calibration calib/camera.toml -o calib-again

procedure (lasers, platform): stand the pattern upright on the platform, its printed face ~25 mm in
front of the axis (toward the camera), facing the camera; measure the height of its origin above the
platform (chessboard: the first inner corner; ChArUco: the outer top-left corner) for --origin-height.
The table turns -60..+60 deg in 10 deg steps with a laser-off frame and each laser alone per step.

outputs in OUTDIR: rig.toml (lasers, platform, all), camera.toml (intrinsics, all), report.json
(residuals, views, spreads), session/ (the recorded calibration; session-intrinsics/ too for all);
with --simulate also ground_truth/rig.toml and, in report.json, the errors against it.
"""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "calibrate", help=HELP["calibrate"],
        description="Capture and record calibration views, then estimate the rig model.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("what", choices=KINDS, help="intrinsics, lasers, platform, or all of them")
    add_output_options(parser)
    parser.add_argument("--config", type=Path, metavar="FILE", help="configuration TOML (see configs/)")
    parser.add_argument("--simulate", action="store_true", help="use the simulated rig (mock board, ray-cast camera)")
    parser.add_argument("--port", metavar="URL", help="board serial port or pyserial URL (real rig)")
    parser.add_argument("--camera", metavar="INDEX|PATH|URL", help="camera (real rig)")
    parser.add_argument("--camera-calibration", type=Path, metavar="FILE",
                        help="camera.toml or rig.toml with the intrinsics (lasers, platform); a full rig keeps "
                             "its platform (lasers) or laser planes (platform)")
    parser.add_argument("--pattern", default="chessboard", metavar="SPEC",
                        help="chessboard[:COLSxROWS[:SQUARE_MM]] (default chessboard:9x6:12) or "
                             "charuco[:XxY[:SQUARE_MM[:MARKER_MM[:DICT]]]] (default charuco:7x5:15:11:DICT_5X5_100)")
    parser.add_argument("--origin-height", type=float, metavar="MM",
                        help="height of the standing pattern's origin above the platform (lasers, platform)")
    parser.add_argument("--frames", metavar="GLOB", help="photos of the held pattern (intrinsics of a real camera)")
    parser.add_argument("--replay", type=Path, metavar="SESSION", help="recalibrate from a recorded calibration session")
    sim = parser.add_argument_group("simulation (with --simulate)")
    sim.add_argument("--views", type=int, default=20, metavar="N", help="held views to render (intrinsics; default 20)")
    sim.add_argument("--noise", choices=NOISES,
                     help="simulated camera: default (read noise), none, or webcam (every effect of a cheap webcam)")
    sim.add_argument("--effects", type=effect_list, metavar="NAME,...",
                     help=f"webcam effects on their own, on top of --noise default or none: {', '.join(EFFECTS)}")
    sim.add_argument("--seed", type=int, help="seed of the simulated sensor noise and poses")
    sim.add_argument("--preset", choices=("ciclop", "ciclop_small"), help="simulated rig (960x1280 or 480x640)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lasersurf.calibrating import CalibrateOptions, PatternSpec, calibrate  # late: the stages load when it runs
    from lasersurf.config import ConfigError, load_config

    config = load_config(args.config)
    config = config.override("board", port=args.port).override("camera", device=args.camera)
    config = config.override("simulation", noise=args.noise, seed=args.seed, preset=args.preset,
                             effects=args.effects)
    if args.views < 1:
        raise ConfigError(f"--views: expected a positive number of views, got {args.views}")
    options = CalibrateOptions(
        kind=args.what, pattern=PatternSpec.parse(args.pattern), simulate=args.simulate,
        camera_calibration=args.camera_calibration, origin_height=args.origin_height, frames=args.frames,
        views=args.views, replay=args.replay, progress=None if not args.quiet else False, overwrite=args.overwrite,
        inputs=(args.config, Path(args.frames).parent if args.frames is not None else None),
    )
    report = calibrate(config, args.output, options)
    print(summary(report, args.output), file=sys.stderr)
    return 0


def summary(report: dict[str, Any], outdir: Path) -> str:
    """One line: what was calibrated, its residuals and, when simulated, its errors."""
    parts = []
    if "intrinsics" in report:
        intr = report["intrinsics"]
        parts.append(f"intrinsics from {intr['views']} views, RMS {intr['rms_px']:.3g} px")
    if "rig" in report:
        rig = report["rig"]
        spreads = ", ".join(f"laser {k} spread {v['spread_mm']:.3g} mm" for k, v in rig["lasers"].items())
        parts.append(f"turntable from {rig['views']} views (circle RMS {rig['turntable']['circle_rms_mm']:.3g} mm), {spreads}")
    errors = report.get("errors", {})
    if errors:
        err = []
        if "intrinsics" in errors:
            e = errors["intrinsics"]
            err.append(f"focal {max(e['focal_pct']):.3g} %, principal point {e['principal_point_px']:.3g} px")
        for k, v in errors.get("lasers", {}).items():
            err.append(f"laser {k} {v['normal_deg']:.3g} deg / {v['offset_mm']:.3g} mm")
        if "platform" in errors:
            e = errors["platform"]
            err.append(f"axis {e['axis_deg']:.3g} deg, centre {e['centre_mm']:.3g} mm")
        parts.append("errors against the truth: " + ", ".join(err))
    return "; ".join(parts) + f"; outputs in {outdir}"
