"""``lasersurf fit``: adaptive G1 Bezier surface of a grid file or a built-in synthetic grid."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from lasersurf.commands import HELP
from lasersurf.commands.options import add_output_options
from lasersurf.fitting.options import FitOptions
from lasersurf.fitting.surface_io import MESH_FORMATS
from lasersurf.fitting.synthetic import input_names

EPILOG = """examples:
  lasersurf fit builtin:sphere -o out/sphere --threshold 0.05
  lasersurf fit scan/grid.npz -o out/fit --threshold 0.1 --initial 4x8 --mesh-format stl
  lasersurf fit bun000.ply -o out/bunny --threshold 0.0005      (the grid's units: metres here)
"""


def _initial(text: str) -> tuple[int, int]:
    try:
        nu, nv = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NUxNV such as 3x6, got {text!r}") from None
    return nu, nv


def _quantile(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "fit",
        help=HELP["fit"],
        description="Fit adaptive G1 bicubic Bezier patches to a rectangular grid (the seed paper's method) "
        "and write report.json, surface.json, surface.obj, mesh and preview.png.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("input", metavar="INPUT", help=f"grid .npz or range-grid .ply, or one of: {input_names()}")
    add_output_options(parser)
    d = FitOptions()
    parser.add_argument("--threshold", metavar="EPS", required=True, type=float, help="acceptance distance, grid units")
    parser.add_argument("--initial", type=_initial, default=d.initial, metavar="NUxNV",
                        help=f"initial squares (default {d.initial[0]}x{d.initial[1]})")
    parser.add_argument("--plane", choices=("tls", "paper"), default=d.plane, help=f"tangent plane estimate (default {d.plane})")
    parser.add_argument("--max-depth", type=int, default=d.max_depth, metavar="N",
                        help=f"maximum subdivision depth (default {d.max_depth})")
    parser.add_argument(
        "--quantile", type=_quantile, default=d.quantile, metavar="Q",
        help=f"accept a square when this quantile of its errors is within EPS (default {d.quantile:g} = the paper's max)",
    )
    parser.add_argument("--jump", type=float, default=d.jump, metavar="K",
                        help=f"cut the grid where neighbours are K times the local spacing apart (default {d.jump:g})")
    parser.add_argument("--no-cuts", dest="cuts", action="store_false", help="fit one sheet, as the paper (no cuts)")
    parser.add_argument("--bridge", type=int, default=d.bridge, metavar="N",
                        help=f"bridge holes up to N samples across; trim the rest (default {d.bridge})")
    parser.add_argument("--mesh-format", choices=MESH_FORMATS, default="ply", help="tessellated mesh format")
    parser.add_argument("--mesh-step", type=float, default=None, metavar="S", help="mesh spacing in grid samples")
    parser.add_argument("--close", action="store_true",
                        help="cap the top and bottom of a turntable scan: a watertight mesh (printable)")
    parser.add_argument("--step", dest="step_file", action="store_true",
                        help="also write surface.step (needs the optional extra 'cad')")
    parser.add_argument("--poisson", action="store_true",
                        help="also write mesh_poisson.ply, a Poisson mesh of the samples (a scan's grid: it has the "
                             "viewpoints that orient their normals)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lasersurf.fitting_outputs import check_mesh_step, fit_grid, load_input, write_report  # late: the fit's outputs
    from lasersurf.output_folder import claim, fit_owner  # late: the session reader (OpenCV)

    options = FitOptions(  # checked before any work
        threshold=args.threshold, initial=args.initial, plane=args.plane, max_depth=args.max_depth,
        quantile=args.quantile, jump=args.jump, cuts=args.cuts, bridge=args.bridge,
    )
    folder = claim(args.output, fit_owner(args.input), overwrite=args.overwrite, inputs=[args.input])
    grid = load_input(args.input)
    logging.getLogger("lasersurf").info(
        "%s: %d x %d grid, %d samples, %s, units %s",
        args.input, *grid.shape, grid.valid_count, "periodic" if grid.periodic else "open", grid.units,
    )
    check_mesh_step(grid, args.mesh_step)
    if args.poisson:  # only then: the scan's wiring and open3d load in ~1 s, more than a small grid's fit
        from lasersurf.scanning import POISSON_FILE, check_grid_poisson, write_grid_poisson

        check_grid_poisson(grid)
    folder.prepare()  # after every check: nothing is written before
    poisson = write_grid_poisson(args.output, grid) if args.poisson else None
    _, report = fit_grid(
        grid, args.output, input_path=args.input, options=options, mesh_format=args.mesh_format,
        mesh_step=args.mesh_step, step_file=args.step_file, close=args.close,
    )
    if poisson is not None:
        report["poisson"] = {"file": POISSON_FILE, **poisson.report()}
    write_report(args.output, report)
    final = report["final"]
    logging.getLogger("lasersurf").info(
        "%d patches, max error %.4g %s, rms <= %.4g, G1 angle <= %.2g deg; outputs in %s",
        final["patches"], final["max_error"], grid.units, final["rms_bound"], final["g1_max_angle_deg"], args.output,
    )
    if "warning" in report:
        logging.getLogger("lasersurf").warning("warning: %s", report["warning"])
    return 0
