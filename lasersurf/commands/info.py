"""``lasersurf info``: what a recorded session holds, whether it is complete, how to resume it."""

from __future__ import annotations

import argparse
from pathlib import Path

from lasersurf.commands import HELP

EPILOG = """examples:
  lasersurf info out/scan/session
"""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "info", help=HELP["info"], description="Describe a recorded scan session.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("session", type=Path, metavar="SESSION", help="session directory")
    parser.add_argument("--verify", action="store_true", help="also check every frame file against its hash")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lasersurf.acquisition.session import SessionReader  # late: a command's --help loads no stage
    from lasersurf.session_info import info_lines

    reader = SessionReader(args.session)
    if args.verify:
        reader.verify()
    lines = info_lines(reader, verified=args.verify)
    print("\n".join(lines))
    return 0
