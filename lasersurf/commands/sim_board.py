"""``lasersurf sim-board --pty``: serve the mock horus-fw board on a pseudo-terminal.

Prints the device path (e.g. ``/dev/pts/7``) on stdout and serves until Ctrl-C, so Horus or any
serial program can rehearse a scan without hardware. The mock runs on the system clock.
"""

from __future__ import annotations

import argparse
import sys

from lasersurf.acquisition.clock import SystemClock
from lasersurf.simulators.firmware import DEFAULT_NAME, Faults, MockFirmware
from lasersurf.simulators.pty_server import BAUD_CONSTANTS, PtyServer


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``sim-board`` parser to the CLI."""
    parser = subparsers.add_parser(
        "sim-board", help="serve a mock horus-fw board on a pseudo-terminal",
        description="Serve a mock horus-fw 0.2 board on a pty; prints its path, serves until Ctrl-C.")
    parser.add_argument("--pty", action="store_true", required=True,
                        help="serve on a new pseudo-terminal (the only mode so far)")
    parser.add_argument("--baud", type=int, default=115200, choices=sorted(BAUD_CONSTANTS),
                        help="baud rate set on the pty (default 115200; Bluetooth boards use 19200)")
    parser.add_argument("--firmware", default=DEFAULT_NAME,
                        help=f"name and version in the hello (default {DEFAULT_NAME!r})")
    faults = parser.add_argument_group("fault injection (line numbers count non-empty lines from 1)")
    faults.add_argument("--latency", type=float, default=0.0, metavar="S", help="delay every reply by S seconds")
    faults.add_argument("--drop", type=int, metavar="N", help="never answer line N")
    faults.add_argument("--garbage", type=int, metavar="N", help="send noise bytes before the reply to line N")
    faults.add_argument("--disconnect", type=int, metavar="N", help="hang up when line N arrives")
    faults.add_argument("--reset", type=int, metavar="N", help="reboot on line N (prints the hello again)")
    faults.add_argument("--stuck", type=int, metavar="N", help="move N never finishes (status stays Run)")
    faults.add_argument("--seed", type=int, default=0, help="seed of the noise bytes")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C (exit 0) or until a disconnect fault hangs up (exit 0)."""
    faults = Faults(latency=args.latency, drop=args.drop, garbage=args.garbage,
                    disconnect=args.disconnect, reset=args.reset, stuck=args.stuck, seed=args.seed)
    server = PtyServer(MockFirmware(clock=SystemClock(), faults=faults, name=args.firmware),
                       baudrate=args.baud)
    path = server.open()
    print(path, flush=True)
    print(f"mock {args.firmware} board on {path} at {args.baud} baud; Ctrl-C to stop", file=sys.stderr, flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
