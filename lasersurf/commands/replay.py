"""``lasersurf replay``: reprocess a recorded session (possibly with a new calibration), no hardware."""

from __future__ import annotations

import argparse
from pathlib import Path

from lasersurf.commands import HELP
from lasersurf.commands.options import Overrides, add_config_options, log_summary, rig_from

EPILOG = """examples:
  lasersurf replay out/scan/session -o out/replay        # the options the scan was processed with
  lasersurf replay out/scan/session --threshold 0.05 -o out/finer
  lasersurf replay out/mug/session --calibration calib-new/rig.toml -o out/mug-recalibrated
"""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "replay", help=HELP["replay"],
        description="Feed a recorded session to the same processing as a live scan (bit-identical results); "
        "without --config it uses the options recorded in the session.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("session", type=Path, metavar="SESSION", help="session directory (OUTDIR/session of a scan)")
    add_config_options(parser)
    parser.add_argument("--calibration", type=Path, metavar="FILE", help="rig model TOML (default: the recorded one)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lasersurf.config import load_config  # late: the stages load when it runs
    from lasersurf.scanning import replay_into

    config = load_config(args.config) if args.config is not None else None
    report = replay_into(args.session, args.output, config=config, overrides=Overrides.from_args(args),
                         rig=rig_from(args.calibration, required=False), overwrite=args.overwrite,
                         inputs=[args.config, args.calibration])
    log_summary(report, args.output)
    return 0
