"""``lasersurf batch replay|simulate``: many sessions (or simulated objects x seeds) at once on Dask."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from lasersurf.commands import HELP
from lasersurf.commands.options import Overrides, add_config_options, config_from_args, rig_from
from lasersurf.simulators.webcam import NOISES

if TYPE_CHECKING:
    from lasersurf.batch.runner import BatchResult, ClusterOptions

log = logging.getLogger("lasersurf")

EXIT_FAILED = 1

EPILOG = """examples:
  lasersurf batch replay scans/*/session --calibration calib-new/rig.toml -o out/recalibrated
  lasersurf batch replay scans/*/session --threshold 0.05 --workers 4 -o out/finer
  lasersurf batch simulate --objects sphere,vase,part.obj --seeds 1-8 --noise default,none -o out/sweep
  lasersurf batch simulate --objects vase --seeds 1-100 --scheduler tcp://head:8786 -o /shared/sweep

OUTDIR/<name>/ holds what `lasersurf replay` (or `scan --simulate`) writes; a session
scans/mug/session is named mug, a simulated task <object>-seed<N> (-nonoise without sensor noise, -webcam with
the webcam preset).
OUTDIR/batch.csv and batch.json: one row per task (status, frames, points, patches, max/RMS fit
error, RMS/max distance to the true object for simulated scans, seconds, worker) and the mean and
worst of each figure. A re-run skips the tasks whose report.json is there (--force redoes them).
Exit status 1 when a task failed (each failure is printed with its one-line error).
"""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "batch", help=HELP["batch"],
        description="Run many replays or simulated scans as Dask tasks (a local cluster of worker processes, "
        "or a running scheduler), one output folder per task, and tabulate their figures.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    kinds = parser.add_subparsers(dest="batch_kind", metavar="KIND", required=True)
    replay = kinds.add_parser(
        "replay", help="reprocess recorded sessions (e.g. after a recalibration)", epilog=EPILOG,
        description="Replay each SESSION into OUTDIR/<name>/ as `lasersurf replay` does.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    replay.add_argument("sessions", nargs="+", type=Path, metavar="SESSION", help="session directories")
    add_config_options(replay)
    replay.add_argument("--calibration", type=Path, metavar="FILE", help="rig model TOML (default: each recorded one)")
    replay.set_defaults(func=run_replay)
    simulate = kinds.add_parser(
        "simulate", help="simulated scans of objects x seeds (accuracy sweeps)", epilog=EPILOG,
        description="Scan every object with every seed (and noise) on the simulated rig, as "
        "`lasersurf scan --simulate` does, into OUTDIR/<object>-seed<N>/.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_options(simulate)
    simulate.add_argument("--objects", required=True, type=name_list, metavar="A,B,...",
                          help="sphere, cylinder, torus, vase, box, animal, or mesh files open3d reads, comma-separated")
    simulate.add_argument("--seeds", type=seed_list, metavar="LIST",
                          help="noise seeds: 1-8, 1,3,5 or 1-4,9 (default: the configuration's seed)")
    simulate.add_argument("--noise", type=noise_list, metavar="default,none,webcam",
                          help="simulated camera, some of default, none and webcam (default: the configuration's)")
    simulate.add_argument("--object-size", type=float, metavar="MM", help="object size in mm")
    simulate.add_argument("--preset", choices=("ciclop", "ciclop_small"), help="simulated rig (960x1280 or 480x640)")
    simulate.set_defaults(func=run_simulate)
    for kind in (replay, simulate):
        cluster = kind.add_argument_group("cluster")
        cluster.add_argument("--workers", type=positive_int, metavar="N",
                             help="worker processes of the local cluster (default: one per core)")
        cluster.add_argument("--scheduler", metavar="ADDRESS",
                             help="a running Dask scheduler (tcp://HOST:8786) instead of a local cluster; "
                             "its workers must have lasersurf installed and see the sessions and OUTDIR")
        cluster.add_argument("--dashboard", default=":8787", metavar="[HOST]:PORT",
                             help="address of the local cluster's dashboard (default :8787; :0 for any free port)")
        cluster.add_argument("--force", action="store_true", help="redo tasks whose report.json is already there")
        kind.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS, help="more messages")
        kind.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                          help="errors only, no progress")


def name_list(text: str) -> list[str]:
    names = [part.strip() for part in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"expected comma-separated names such as sphere,vase,part.obj, got {text!r}")
    return names


def seed_list(text: str) -> list[int]:
    """``1-8`` / ``1,3,5`` / ``1-4,9`` -> the seeds in that order, each once."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi if sep else lo)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected seeds such as 1-8, 1,3,5 or 1-4,9, got {text!r}") from None
        if first > last:
            raise argparse.ArgumentTypeError(f"expected a range from low to high such as 1-8, got {part.strip()!r}")
        seeds.extend(s for s in range(first, last + 1) if s not in seeds)
    return seeds


def noise_list(text: str) -> list[str]:
    noises = name_list(text)
    bad = [n for n in noises if n not in NOISES]
    if bad:
        raise argparse.ArgumentTypeError(f"expected some of {', '.join(NOISES)}, got {', '.join(bad)}")
    return list(dict.fromkeys(noises))


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def cluster_options(args: argparse.Namespace) -> ClusterOptions:
    from lasersurf.batch.runner import ClusterOptions

    return ClusterOptions(workers=args.workers, scheduler=args.scheduler, dashboard=args.dashboard)


def run_replay(args: argparse.Namespace) -> int:
    from lasersurf.batch.runner import run_batch  # late: dask, the stages and the fit load only when run
    from lasersurf.batch.tasks import replay_tasks
    from lasersurf.config import load_config

    config = load_config(args.config) if args.config is not None else None
    tasks = replay_tasks(args.sessions, config=config, overrides=Overrides.from_args(args),
                         rig=rig_from(args.calibration, required=False))
    return finish(run_batch(tasks, args.output, cluster=cluster_options(args), force=args.force,
                            progress=not args.quiet), args.output)


def run_simulate(args: argparse.Namespace) -> int:
    from lasersurf.batch.runner import run_batch
    from lasersurf.batch.tasks import simulate_tasks

    config = config_from_args(args).override("simulation", object_size_mm=args.object_size, preset=args.preset)
    seeds = args.seeds if args.seeds is not None else [config.simulation.seed]
    tasks = simulate_tasks(config, objects=args.objects, seeds=seeds, noises=args.noise)
    return finish(run_batch(tasks, args.output, cluster=cluster_options(args), force=args.force,
                            progress=not args.quiet), args.output)


def finish(result: BatchResult, outdir: Path) -> int:
    s = result.summary
    log.info("%d tasks: %d done, %d skipped (done before), %d failed; table in %s and %s", s["tasks"], s["done"],
             s["skipped"], s["failed"], outdir / "batch.csv", outdir / "batch.json")
    return EXIT_FAILED if result.failed else 0
