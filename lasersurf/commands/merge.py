"""``lasersurf merge``: scans of one object in several poses registered and merged into one cloud and mesh."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from lasersurf.commands import HELP
from lasersurf.commands.options import add_output_options
from lasersurf.triangulation.registration import RegistrationOptions

EPILOG = """examples:
  lasersurf merge out/upright out/upside-down -o out/merged
  lasersurf merge out/a out/b out/c -o out/merged --voxel 1.5 --poisson-depth 9

Every SCAN is the output folder of lasersurf scan or replay (its cloud.ply, with normals); the first
is the reference frame. Outputs in OUTDIR: cloud.ply, mesh_poisson.ply, report.json (each scan's
transform onto the reference, its registration RMS and overlap).
"""


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a length in mm, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive length in mm, got {text!r}")
    return value


def _depth(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer from 5 to 12, got {text!r}") from None
    if not 5 <= value <= 12:
        raise argparse.ArgumentTypeError(f"expected an integer from 5 to 12, got {text!r}")
    return value


def _trim(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a share in [0, 0.5), got {text!r}") from None
    if not 0.0 <= value < 0.5:
        raise argparse.ArgumentTypeError(f"expected a share in [0, 0.5), got {text!r}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "merge", help=HELP["merge"],
        description="Register scans of one object in several poses (turned over to see its top and bottom) onto "
        "the first: FPFH features + RANSAC, then point-to-plane ICP; merge them into one cloud and a Poisson mesh.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("scans", type=Path, nargs="+", metavar="SCAN", help="output folders of scans (two or more)")
    add_output_options(parser)
    d = RegistrationOptions()
    parser.add_argument("--voxel", type=_positive, default=d.voxel, metavar="MM",
                        help=f"sample spacing of the global registration (default {d.voxel:g}; ~1/30 of the object)")
    parser.add_argument("--seed", type=int, default=d.seed, help=f"seed of RANSAC's sampling (default {d.seed})")
    parser.add_argument("--poisson-depth", type=_depth, default=8, metavar="N", help="octree depth of the mesh (default 8)")
    parser.add_argument("--poisson-trim", type=_trim, default=0.02, metavar="Q",
                        help="remove the mesh's least supported vertices, this share (default 0.02; 0: closed)")
    parser.add_argument("--no-poisson", dest="poisson", action="store_false", help="no mesh_poisson.ply")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lasersurf.merging import MergeInputError, merge_scans  # late: open3d and the pipeline load when it runs
    from lasersurf.output_folder import claim

    if len(args.scans) < 2:
        raise MergeInputError(f"expected two or more SCAN folders to merge, got {len(args.scans)}")
    folder = claim(args.output, None, overwrite=args.overwrite, inputs=args.scans)
    options = RegistrationOptions(voxel=args.voxel, seed=args.seed)
    folder.prepare()
    report = merge_scans(args.scans, args.output, options=options, poisson=args.poisson,
                         poisson_depth=args.poisson_depth, poisson_trim=args.poisson_trim)
    worst = max(r["rms_mm"] for r in report["merge"]["registrations"])
    logging.getLogger("lasersurf").info("%d scans, %d points, registration RMS <= %.3g mm; outputs in %s",
                                        len(args.scans), report["merge"]["points"], worst, args.output)
    return 0
