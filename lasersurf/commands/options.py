"""Options shared by the commands that scan or reprocess: configuration file and overrides."""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, overload

from lasersurf.simulators.webcam import EFFECTS

if TYPE_CHECKING:  # imported where used: a command's --help loads no stage
    from lasersurf.config import ScannerConfig
    from lasersurf.triangulation.rig import RigModel


def add_output_options(parser: argparse.ArgumentParser) -> None:
    """``-o OUTDIR`` and ``--overwrite`` (see :mod:`lasersurf.output_folder`)."""
    parser.add_argument("-o", "--output", metavar="OUTDIR", required=True, type=Path,
                        help="output folder: new, empty, or its own outputs (else give --overwrite)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the outputs of a previous run in OUTDIR (its inputs there are kept)")


def add_config_options(parser: argparse.ArgumentParser) -> None:
    add_output_options(parser)
    parser.add_argument("--config", type=Path, metavar="FILE", help="configuration TOML (see configs/)")
    parser.add_argument("--steps", type=int, metavar="N", help="steps per revolution (overrides [plan])")
    parser.add_argument("--threshold", type=float, metavar="EPS", help="fit threshold, mm (overrides [fit])")
    parser.add_argument("--close", action="store_const", const=True, default=None,
                        help="also cap the top and bottom: mesh.ply/.stl watertight (printable)")
    parser.add_argument("--step", dest="step_file", action="store_const", const=True, default=None,
                        help="also write surface.step for CAD (needs the optional extra 'cad')")
    parser.add_argument("--poisson", action="store_const", const=True, default=None,
                        help="also write mesh_poisson.ply: a Poisson mesh of the oriented cloud (any shape)")
    parser.add_argument("--check", metavar="SHAPE:MM",
                        help="the object is a known sphere or cylinder (sphere:25.4, cylinder:30): report its fitted "
                             "diameter and form error, to check the rig's accuracy")


def config_from_args(args: argparse.Namespace) -> ScannerConfig:
    from lasersurf.config import load_config

    return Overrides.from_args(args)(load_config(args.config))


@dataclass(frozen=True)
class Overrides:
    """The command-line options of :func:`add_config_options` that replace values of a configuration.

    Calling it on a configuration returns the copy with the given (not None) values; it travels to
    batch workers, which apply it to the options recorded in each session.
    """

    steps: int | None = None
    threshold: float | None = None
    close: bool | None = None
    step: bool | None = None
    poisson: bool | None = None
    check: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Overrides:
        return cls(steps=args.steps, threshold=args.threshold, close=args.close, step=args.step_file,
                   poisson=args.poisson, check=args.check)

    def __call__(self, config: ScannerConfig) -> ScannerConfig:
        config = config.override("plan", steps_per_revolution=self.steps)
        config = config.override("output", close=self.close, step=self.step, poisson=self.poisson, check=self.check)
        return config.override("fit", threshold=self.threshold)


@overload
def rig_from(path: Path | None, *, required: Literal[True]) -> RigModel: ...


@overload
def rig_from(path: Path | None, *, required: bool) -> RigModel | None: ...


def rig_from(path: Path | None, *, required: bool) -> RigModel | None:
    from lasersurf.config import ConfigError
    from lasersurf.triangulation.rig import RigModel

    if path is None:
        if required:
            raise ConfigError("a real rig needs its calibration: give --calibration rig.toml (lasersurf calibrate)")
        return None
    return RigModel.from_toml(path)


def check_line(check: dict[str, Any]) -> str:
    """One line of a known object's check: fitted size against the nominal one, form error."""
    line = (f"check {check['shape']} {check['nominal_diameter_mm']:g} mm: fitted diameter {check['diameter_mm']:.3f} mm "
            f"({check['size_error_mm']:+.3f}), form error RMS {check['form_error_rms_mm']:.3f} mm, peak to valley "
            f"{check['form_error_pv_mm']:.3f} mm over {check['points']} points ({check['outliers']} outliers)")
    if "axis_tilt_deg" in check:
        line += f", axis tilted {check['axis_tilt_deg']:.2f} deg"
    return line


def log_summary(report: dict[str, Any], outdir: Path) -> None:
    fit = report["fit"]["final"]
    scan = report["scan"]
    points = sum(scan.get("points_per_laser", {}).values())
    line = (
        f"{scan.get('events', 0)} captures, {points} points, {fit['patches']} patches "
        f"(max error {fit['max_error']:.3g} mm)"
    )
    if "accuracy" in report:
        acc = report["accuracy"]
        line += f"; cloud RMS {acc['cloud']['rms']:.3g} mm and surface RMS {acc['surface']['rms']:.3g} mm to the true object"
        if "poisson" in acc:
            line += f" (Poisson mesh RMS {acc['poisson']['rms']:.3g} mm)"
    logging.getLogger("lasersurf").info("%s; outputs in %s", line, outdir)
    if "check" in report:
        logging.getLogger("lasersurf").info(check_line(report["check"]))
    if "warning" in report["fit"]:
        logging.getLogger("lasersurf").warning("warning: %s", report["fit"]["warning"])


def effect_list(text: str) -> tuple[str, ...]:
    """``jpeg,drift`` -> the webcam effects named (``--effects``)."""
    names = tuple(dict.fromkeys(part.strip() for part in text.split(",")))
    bad = [n for n in names if n not in EFFECTS]
    if bad or not all(names):
        raise argparse.ArgumentTypeError(f"expected comma-separated effects out of {','.join(EFFECTS)}, got {text!r}")
    return names
