"""``lasersurf sim-board --pty``: serve a mock board (horus-fw 0.2 or FabScan) on a pseudo-terminal.

Prints the device path (e.g. ``/dev/pts/7``) on stdout and serves until Ctrl-C, so Horus, a
FabScanPi server or any serial program can rehearse a scan without hardware. The mock runs on
the system clock; like an Arduino on USB it resets when a program opens the device (its hello
follows after ``--boot`` seconds) unless ``--no-autoreset``.
"""

from __future__ import annotations

import argparse
import signal
import sys

from lasersurf.acquisition.clock import SystemClock
from lasersurf.commands import HELP
from lasersurf.simulators.board import mock_firmware
from lasersurf.simulators.fabscan_firmware import FABSCAN_BAUDRATE, FABSCAN_VERSION
from lasersurf.simulators.firmware import BAUDRATE, BOOT_SECONDS, DEFAULT_NAME
from lasersurf.simulators.mock_device import Faults
from lasersurf.simulators.pty_server import BAUD_CONSTANTS, PtyServer

DEFAULTS = {"horus": (DEFAULT_NAME, BAUDRATE), "fabscan": (FABSCAN_VERSION, FABSCAN_BAUDRATE)}


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sim-board`` parser to the CLI."""
    parser = subparsers.add_parser(
        "sim-board", help=HELP["sim-board"],
        description="Serve a mock horus-fw 0.2 (or FabScan) board on a pty; prints its path, serves until Ctrl-C.")
    parser.add_argument("--pty", action="store_true", required=True,
                        help="serve on a new pseudo-terminal (the only mode so far)")
    parser.add_argument("--dialect", choices=sorted(DEFAULTS), default="horus",
                        help="the firmware to mock (default horus: horus-fw 0.2; fabscan: FabScanPi-Firmware)")
    parser.add_argument("--baud", type=int, choices=sorted(BAUD_CONSTANTS),
                        help="the firmware's line speed (default 115200 horus-fw, whose Bluetooth build runs at "
                             "19200; 57600 FabScan); a program at another speed reads garbage")
    parser.add_argument("--firmware", metavar="NAME",
                        help=f"name and version in the hello (default {DEFAULT_NAME!r}; for fabscan the "
                             f"M200 version, {FABSCAN_VERSION!r})")
    parser.add_argument("--no-autoreset", dest="auto_reset", action="store_false",
                        help="do not reset when a program opens the device (a link without DTR reset)")
    parser.add_argument("--boot", type=float, default=BOOT_SECONDS, metavar="S",
                        help=f"bootloader seconds after a reset, bytes sent meanwhile are lost (default {BOOT_SECONDS:g})")
    parser.add_argument("--sync", choices=("motion", "queue"), default="motion",
                        help="horus: a line answers after all motion (motion, horus-fw 0.2) or a move once queued "
                             "(queue, as plain GRBL)")
    faults = parser.add_argument_group("fault injection (line numbers count non-empty lines from 1)")
    faults.add_argument("--latency", type=float, default=0.0, metavar="S", help="delay every reply by S seconds")
    faults.add_argument("--drop", type=int, metavar="N", help="never answer line N")
    faults.add_argument("--garbage", type=int, metavar="N", help="send noise bytes before the reply to line N")
    faults.add_argument("--disconnect", type=int, metavar="N", help="hang up when line N arrives")
    faults.add_argument("--reset", type=int, metavar="N", help="reboot on line N (prints the hello again)")
    faults.add_argument("--stuck", type=int, metavar="N", help="move N never gets the table anywhere")
    faults.add_argument("--seed", type=int, default=0, help="seed of the noise bytes")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C (exit 0) or until a disconnect fault hangs up (exit 0)."""
    faults = Faults(latency=args.latency, drop=args.drop, garbage=args.garbage,
                    disconnect=args.disconnect, reset=args.reset, stuck=args.stuck, seed=args.seed)
    name, baud = DEFAULTS[args.dialect]
    options = {"name": args.firmware or name, "baudrate": args.baud or baud, "auto_reset": args.auto_reset,
               "boot_seconds": args.boot}
    if args.dialect == "horus":
        options["sync_lines"] = args.sync == "motion"
    firmware = mock_firmware(args.dialect, clock=SystemClock(), faults=faults, **options)
    server = PtyServer(firmware)
    # "serves until Ctrl-C" also when started in the background by a script: a non-interactive shell
    # starts background jobs with SIGINT ignored, and Python then never raises KeyboardInterrupt
    signal.signal(signal.SIGINT, signal.default_int_handler)
    path = server.open()
    print(path, flush=True)
    print(f"mock {args.dialect} board ({options['name']}) on {path} at {options['baudrate']} baud; Ctrl-C to stop",
          file=sys.stderr, flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
