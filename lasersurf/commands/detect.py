"""``lasersurf detect``: laser-line detection on one frame, written as an overlay with its figures."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from lasersurf.commands import HELP
from lasersurf.commands.options import rig_from

EPILOG = """examples:
  lasersurf detect out/scan/session/frames/step0003_laser1.png \\
      --background out/scan/session/frames/step0003_laser0.png -o overlay.png
  lasersurf detect shot.png --config configs/ciclop.toml -o overlay.png      # [detection] of the file
  lasersurf detect shot.png --background dark.png --calibration calib/rig.toml --laser 2 -o overlay.png

The overlay shows the detected peak of each row (green), the crop region (cyan: where laser K's
line can fall on the crop cylinder, with --calibration and [reconstruction] mask_to_crop; yellow:
[detection] roi) and the figures: rows found, threshold used, median peak intensity and width.
"""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "detect", help=HELP["detect"],
        description="Run the scan's laser-line detection on one frame (optionally minus a laser-off background) "
        "and write the frame with the detected line, the crop region and the figures drawn on it.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("frame", type=Path, metavar="FRAME", help="image with a laser on (PNG, JPEG...)")
    parser.add_argument("--background", type=Path, metavar="BG", help="the same view with the lasers off")
    parser.add_argument("--config", type=Path, metavar="FILE", help="configuration TOML: its [detection], [crop]")
    parser.add_argument("--calibration", type=Path, metavar="FILE",
                        help="rig model TOML: look for the line only where it can fall on the crop cylinder")
    parser.add_argument("--laser", type=int, default=1, metavar="K", help="which laser is on (for the crop; default 1)")
    parser.add_argument("-o", "--output", metavar="OVERLAY", required=True, type=Path, help="overlay image to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lasersurf.config import load_config  # late: a command's --help loads no stage
    from lasersurf.detecting import detect_frame, read_frame, write_image

    config = load_config(args.config)
    rig = rig_from(args.calibration, required=False)
    frame = read_frame(args.frame)
    background = read_frame(args.background) if args.background is not None else None
    overlay, figures = detect_frame(frame, background, config, rig=rig, laser=args.laser)
    write_image(args.output, overlay)
    logging.getLogger("lasersurf").info("%s: %s; overlay in %s", args.frame, ", ".join(figures.lines()), args.output)
    return 0
