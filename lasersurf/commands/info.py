"""``lasersurf info``: what a recorded session holds, whether it is complete, how to resume it."""

from __future__ import annotations

import argparse
from pathlib import Path

from lasersurf.acquisition.session import SessionReader

EPILOG = """examples:
  lasersurf info out/scan/session
"""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "info", help="describe a recorded session", description="Describe a recorded scan session.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("session", type=Path, metavar="SESSION", help="session directory")
    parser.add_argument("--verify", action="store_true", help="also check every frame file against its hash")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    reader = SessionReader(args.session)
    if args.verify:
        reader.verify()
    start, plan = reader.start, reader.plan
    done = reader.completed_steps()
    lines = [
        f"session {reader.directory}",
        f"  scan {start.uid}, format {start.format_version}, recorded by {start.software.get('name', '?')} "
        f"{start.software.get('version', '?')}",
        f"  plan: {plan.step_count} steps of {plan.step_angle:.4g} deg from {plan.start_deg:g} deg, "
        f"lasers {', '.join(map(str, plan.lasers)) or 'none'}, background {'on' if plan.background else 'off'}",
        f"  board: {start.board.get('name', start.board.get('port', '?'))}; camera: "
        f"{start.camera.get('width', '?')} x {start.camera.get('height', '?')}",
        f"  rig model: {'recorded' if start.rig else 'none (replay needs --calibration)'}",
        f"  {len(reader.events)} captures, {len(done)} of {plan.step_count} steps complete"
        + (f", {len(reader.resumes)} resume(s)" if reader.resumes else "")
        + (", frames verified" if args.verify else ""),
    ]
    if reader.torn_bytes:
        lines.append(f"  a torn last line ({reader.torn_bytes} bytes) was ignored")
    if reader.complete:
        lines.append(f"  complete: stop {reader.stop.exit_status}")
    else:
        status = f"stopped: {reader.stop.exit_status} ({reader.stop.reason})" if reader.stop else "interrupted (no stop)"
        lines.append(f"  incomplete, {status}; first incomplete step {reader.first_incomplete_step()}")
        lines.append(f"  continue it with: lasersurf scan ... --resume {reader.directory} -o OUTDIR")
    print("\n".join(lines))
    return 0
