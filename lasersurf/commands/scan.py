"""``lasersurf scan``: drive a rig (real or simulated) from a full turn to a finished surface."""

from __future__ import annotations

import argparse
from pathlib import Path

from lasersurf.commands import HELP
from lasersurf.commands.options import add_config_options, config_from_args, effect_list, log_summary, rig_from
from lasersurf.simulators.webcam import EFFECTS, NOISES

EPILOG = """examples:
  lasersurf scan --simulate -o out/scan                          # built-in vase, simulated Ciclop
  lasersurf scan --simulate --object sphere --steps 90 --noise none -o out/sphere
  lasersurf scan --config configs/ciclop.toml --calibration calib/rig.toml --check sphere:25.4 -o out/ball
  lasersurf scan --config configs/ciclop.toml --calibration calib/rig.toml -o out/mug
  lasersurf scan --config configs/ciclop.toml --calibration calib/rig.toml --resume out/mug/session -o out/mug

outputs in OUTDIR: session/ (the recording), cloud.ply (with normals), grid.npz, surface.json, surface.obj,
mesh.ply, preview.png, report.json (with --check the known object's fitted size and form error);
mesh_poisson.ply with --poisson; with --simulate also ground_truth/object.ply and
ground_truth/rig.toml, and the accuracy against them in report.json.
"""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "scan", help=HELP["scan"],
        description="Scan a full turn, record it crash-safe, triangulate the laser lines and fit the surface.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_options(parser)
    parser.add_argument("--simulate", action="store_true", help="use the simulated rig (mock board, ray-cast camera)")
    parser.add_argument("--port", metavar="URL", help="board serial port or pyserial URL (real rig; /dev/ttyUSB0, "
                        "/dev/ttyACM0, ...), or a sim:// URL with --simulate")
    parser.add_argument("--board", choices=("horus", "fabscan", "auto"),
                        help="the board's firmware: horus-fw 0.2 (default), FabScan, or auto: whichever answers; "
                             "with --simulate, the mock to scan with")
    parser.add_argument("--baud", type=int, metavar="RATE",
                        help="the board's baud rate (default: the firmware's, 115200 horus-fw, 19200 its Bluetooth "
                             "build, 57600 FabScan)")
    parser.add_argument("--camera", metavar="INDEX|PATH|URL", help="camera (real rig)")
    parser.add_argument("--calibration", type=Path, metavar="FILE", help="rig model TOML (required for a real rig)")
    parser.add_argument("--resume", type=Path, metavar="SESSION", help="continue an interrupted scan's session")
    parser.add_argument(
        "--confirm-reset", action="store_true",
        help="when resuming after the board lost its position: the table was put back at the scan's start by hand",
    )
    sim = parser.add_argument_group("simulation (with --simulate)")
    sim.add_argument("--object", help="sphere, cylinder, torus, vase, box, animal, or a mesh file open3d reads")
    sim.add_argument("--object-size", type=float, metavar="MM", help="object size in mm")
    sim.add_argument("--noise", choices=NOISES,
                     help="simulated camera: default (read noise), none, or webcam (every effect of a cheap webcam)")
    sim.add_argument("--effects", type=effect_list, metavar="NAME,...",
                     help=f"webcam effects on their own, on top of --noise default or none: {', '.join(EFFECTS)}")
    sim.add_argument("--seed", type=int, help="seed of the simulated sensor noise")
    sim.add_argument("--preset", choices=("ciclop", "ciclop_small"), help="simulated rig (960x1280 or 480x640)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lasersurf.scanning import real_scan, simulated_scan  # late: the stages load when it runs

    config = config_from_args(args)
    config = config.override("board", port=args.port, dialect=args.board, baudrate=args.baud)
    config = config.override("camera", device=args.camera)
    if args.simulate:
        config = config.override(
            "simulation", object=args.object, object_size_mm=args.object_size, noise=args.noise, seed=args.seed,
            preset=args.preset, effects=args.effects,
        )
        report = simulated_scan(config, args.output, resume=args.resume, confirm_reset=args.confirm_reset,
                                progress=None if not args.quiet else False, overwrite=args.overwrite,
                                inputs=[args.config, args.object])
    else:
        report = real_scan(config, args.output, rig=rig_from(args.calibration, required=True), resume=args.resume,
                           confirm_reset=args.confirm_reset, progress=None if not args.quiet else False,
                           overwrite=args.overwrite, inputs=[args.config, args.calibration])
    log_summary(report, args.output)
    return 0
