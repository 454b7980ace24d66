"""The ``lasersurf`` command line: sub-commands, logging verbosity and one-line errors."""

from __future__ import annotations

import argparse
import logging
import shlex
import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import cv2

from lasersurf.acquisition import AcquisitionError
from lasersurf.acquisition.runner import TerminatedError
from lasersurf.fitting import FittingError
from lasersurf import __version__
from lasersurf.commands import batch, calibrate, detect, fit, info, merge, replay, scan, serve, sim_board
from lasersurf.config import ConfigError
from lasersurf.scanning import ScanFailedError, ScanInterruptedError
from lasersurf.simulators import SimulatorError
from lasersurf.triangulation import TriangulationError

COMMANDS = (scan, replay, merge, batch, calibrate, fit, info, detect, serve, sim_board)
STAGE_ERRORS = (FittingError, AcquisitionError, TriangulationError, SimulatorError, ConfigError)
EXIT_FAILED = 1
EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130
LOGGERS = ("lasersurf", "acquisition", "triangulation", "fitting", "simulators")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lasersurf",
        description="Turntable laser-line 3-D scanning: from raw hardware to smooth surfaces.",
    )
    parser.add_argument("--version", action="version", version=f"lasersurf {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more messages")
    parser.add_argument("-q", "--quiet", action="store_true", help="errors only, no progress")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in COMMANDS:
        command.register(sub)
    for command_parser in sub.choices.values():  # also accepted after the command: lasersurf scan -q
        command_parser.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS, help="more messages")
        command_parser.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                                    help="errors only, no progress")
    return parser


def configure_logging(*, quiet: bool, verbose: int) -> None:
    """Progress and messages of every stage on stderr: INFO by default, DEBUG with -v, errors with -q."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    for name in LOGGERS:
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.propagate = False
        logger.setLevel(logging.ERROR if quiet else (logging.INFO, logging.DEBUG)[min(verbose, 1)])


def resume_command(argv: Sequence[str], session: Path) -> str:
    """The command line that continues a stopped scan: the same one, with ``--resume SESSION``."""
    words = list(argv)
    if not any(w == "--resume" or w.startswith("--resume=") for w in words):
        words += ["--resume", str(session)]
    return shlex.join(["lasersurf", *words])


@contextmanager
def sigterm_stops_like_ctrl_c() -> Iterator[None]:
    """While the command runs, SIGTERM raises :class:`TerminatedError` (lasers off, stop document)."""

    def stop(signum: int, frame: object) -> None:
        raise TerminatedError(f"terminated ({signal.Signals(signum).name})")

    try:
        previous = signal.signal(signal.SIGTERM, stop)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; exit status 0 done, 1 scan failed (resumable), 2 bad input, 130 Ctrl-C."""
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # our errors say it in one line
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(quiet=args.quiet, verbose=args.verbose)
    try:
        with sigterm_stops_like_ctrl_c():
            return int(args.func(args) or 0)
    except STAGE_ERRORS as exc:
        print(f"lasersurf {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except ScanFailedError as exc:
        print(f"lasersurf {args.command}: {exc}; continue it with: {resume_command(argv, exc.session)}",
              file=sys.stderr)
        return EXIT_FAILED
    except OSError as exc:  # a file or device the user named: missing, unwritable, disk full
        where = f": {exc.filename}" if exc.filename else ""
        print(f"lasersurf {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_USER_ERROR
    except ScanInterruptedError as exc:
        print(f"lasersurf {args.command}: interrupted; {exc}; continue it with: "
              f"{resume_command(argv, exc.session)}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt as exc:
        print(f"lasersurf {args.command}: {exc if isinstance(exc, TerminatedError) else 'interrupted'}",
              file=sys.stderr)
        return EXIT_INTERRUPTED
