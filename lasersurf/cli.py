"""The ``lasersurf`` command line: sub-commands, logging verbosity and one-line errors."""

from __future__ import annotations

import argparse
import importlib
import logging
import shlex
import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import cv2

from lasersurf import __version__
from lasersurf.commands import HELP

# the sub-commands, in the order of the help; each is lasersurf.commands.<name, "-" as "_">, imported
# only when it is the one run (start-up stays quick: the stages load scipy, open3d... where used)
COMMANDS = tuple(HELP)
EXIT_FAILED = 1
EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130
LOGGERS = ("lasersurf", "acquisition", "triangulation", "fitting", "simulators")


def command_of(argv: Sequence[str]) -> str | None:
    """The sub-command named in ``argv``: its first word that is not an option (the top-level
    options take no value), or None."""
    return next((word for word in argv if not word.startswith("-")), None)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line's parser, with every option of ``command`` (only its module is imported);
    the other commands are listed with their one-line help."""
    parser = argparse.ArgumentParser(
        prog="lasersurf",
        description="Turntable laser-line 3-D scanning: from raw hardware to smooth surfaces.",
    )
    parser.add_argument("--version", action="version", version=f"lasersurf {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more messages")
    parser.add_argument("-q", "--quiet", action="store_true", help="errors only, no progress")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        if name == command:
            importlib.import_module(f"lasersurf.commands.{name.replace('-', '_')}").register(sub)
        else:
            sub.add_parser(name, help=HELP[name])
    for command_parser in sub.choices.values():  # also accepted after the command: lasersurf scan -q
        command_parser.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS, help="more messages")
        command_parser.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                                    help="errors only, no progress")
    return parser


def stage_errors() -> tuple[type[Exception], ...]:
    """The stages' root errors: a user's mistake, printed as one line (imported when needed)."""
    from lasersurf.acquisition import AcquisitionError
    from lasersurf.config import ConfigError
    from lasersurf.fitting import FittingError
    from lasersurf.simulators import SimulatorError
    from lasersurf.triangulation import TriangulationError

    return (FittingError, AcquisitionError, TriangulationError, SimulatorError, ConfigError)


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
    from lasersurf.acquisition.runner import TerminatedError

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
    parser = build_parser(command_of(argv))
    args = parser.parse_args(argv)
    configure_logging(quiet=args.quiet, verbose=args.verbose)
    try:
        with sigterm_stops_like_ctrl_c():
            return int(args.func(args) or 0)
    except BaseException as exc:
        code = failure(exc, args.command, argv)
        if code is None:
            raise
        return code


def failure(exc: BaseException, command: str, argv: Sequence[str]) -> int | None:
    """Print the one line for a command's failure and return its exit status (None: not ours)."""
    from lasersurf.acquisition.runner import TerminatedError  # loaded already (the SIGTERM handler)

    scanning = sys.modules.get("lasersurf.scanning")  # its errors come only once it is imported
    if isinstance(exc, stage_errors()):
        print(f"lasersurf {command}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    if scanning is not None and isinstance(exc, scanning.ScanFailedError):
        hint = f"; continue it with: {resume_command(argv, exc.session)}" if exc.resumable else ""
        print(f"lasersurf {command}: {exc}{hint}", file=sys.stderr)
        return EXIT_FAILED
    if isinstance(exc, OSError):  # a file or device the user named: missing, unwritable, disk full
        where = f": {exc.filename}" if exc.filename else ""
        print(f"lasersurf {command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_USER_ERROR
    if scanning is not None and isinstance(exc, scanning.ScanInterruptedError):
        print(f"lasersurf {command}: interrupted; {exc}; continue it with: "
              f"{resume_command(argv, exc.session)}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if isinstance(exc, KeyboardInterrupt):
        print(f"lasersurf {command}: {exc if isinstance(exc, TerminatedError) else 'interrupted'}",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    return None
