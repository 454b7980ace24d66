"""``lasersurf serve``: the live view in the browser (rig, adjust, scan, sessions) on uvicorn."""

from __future__ import annotations

import argparse
import secrets
from pathlib import Path

from lasersurf.commands import HELP
from lasersurf.commands.options import rig_from
from lasersurf.web.security import is_loopback

EPILOG = """examples:
  lasersurf serve --simulate                                   # simulated Ciclop, http://127.0.0.1:8765/
  lasersurf serve --simulate --config configs/sim-small.toml --port 8000
  lasersurf serve --config configs/ciclop.toml --calibration calib/rig.toml
  lasersurf serve --config configs/ciclop.toml --host 0.0.0.0 --token SECRET   # other machines, with a token

The address is printed on stdout (with ?token=... when there is a token; a bind other than
127.0.0.1 without --token gets a generated one). Scans and replays go to --data (default ./scans),
one folder each, laid out as lasersurf scan's OUTDIR. Ctrl-C stops the server: a running scan is
stopped (its session kept for resuming), lasers and motor are switched off.
"""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "serve", help=HELP["serve"],
        description="Serve the web view of a rig (real or --simulate): Rig, Adjust, Scan and Sessions pages.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--simulate", action="store_true", help="use the simulated rig (mock board, ray-cast camera)")
    parser.add_argument("--config", type=Path, metavar="FILE", help="configuration TOML (Adjust saves to it)")
    parser.add_argument("--calibration", type=Path, metavar="FILE", help="rig model TOML (a real rig needs it to scan)")
    parser.add_argument("--board", metavar="URL", help="board serial port or pyserial URL (real rig; overrides [board])")
    parser.add_argument("--camera", metavar="INDEX|PATH|URL", help="camera (real rig; overrides [camera])")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine)")
    parser.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0: any free port)")
    parser.add_argument("--token", help="token every request must carry (needed for a --host other than 127.0.0.1)")
    parser.add_argument("--data", type=Path, default=Path("scans"), metavar="DIR",
                        help="folder for the scans and replays made here (default ./scans)")
    parser.add_argument("--max-fps", type=float, default=15.0, metavar="N",
                        help="frame rate cap of the Adjust page's stream (default 15)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lasersurf.config import ConfigError, load_config  # late: a command's --help loads no stage

    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port: expected a TCP port 0..65535, got {args.port}")
    if not 0 < args.max_fps <= 120:
        raise ConfigError(f"--max-fps: expected a frame rate in (0, 120], got {args.max_fps}")
    if args.token is not None and len(args.token) < 8:
        raise ConfigError("--token: expected at least 8 characters")
    config = load_config(args.config).override("board", port=args.board).override("camera", device=args.camera)
    rig = rig_from(args.calibration, required=False)
    token = args.token
    generated = False
    if token is None and not is_loopback(args.host):
        token, generated = secrets.token_urlsafe(16), True
    from lasersurf.web.server import serve  # late: the web stack loads only when serving

    return serve(config, simulate=args.simulate, rig=rig, host=args.host, port=args.port, token=token,
                 token_generated=generated, data_dir=args.data, config_path=args.config, max_fps=args.max_fps)
