"""Scanner configuration files (``configs/*.toml``): one table per stage, strictly validated.

A file may hold any of these tables (defaults apply to the rest)::

    [board]            port, dialect (horus, fabscan, auto), baudrate, reply_timeout_s
    [camera]           device, width, height, exposure_s, rotation, stale_frames
    [plan]             acquisition.plan.ScanPlan
    [detection]        triangulation.laser_line.DetectionConfig
    [crop]             triangulation.triangulate.Cylinder (diameter, height, z_min)
    [reconstruction]   heights, mask_to_crop
    [fit]              fitting.options.FitOptions
    [simulation]       preset, object, object_size_mm, noise, effects, seed
    [output]           close (a watertight mesh), step (surface.step), poisson (mesh_poisson.ply), poisson_depth,
                       poisson_trim,
                       check (a known object's size and form: "sphere:25.4", "cylinder:30")

An unknown table or key, a wrong type or a value out of range is a :class:`ConfigError` naming
the file, the key and what is allowed.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from lasersurf.acquisition.plan import ScanPlan
from lasersurf.fitting.options import FitOptions
from lasersurf.loader import dump, limits, load
from lasersurf.simulators.webcam import EFFECTS, NOISES
from lasersurf.toml_files import read_toml
from lasersurf.triangulation.known_object import KnownObject
from lasersurf.triangulation.laser_line import DetectionConfig
from lasersurf.triangulation.triangulate import Cylinder


PROCESSING_SECTIONS = ("detection", "crop", "reconstruction", "fit")


class ConfigError(ValueError):
    """A configuration file or option the program cannot use; the message names file and key."""


@dataclass(frozen=True)
class BoardConfig:
    port: str | None = None
    dialect: str = field(default="horus", metadata=limits(choices=("horus", "fabscan", "auto")))
    # None: the dialect's rate (115200 horus-fw, 19200 its Bluetooth build; 57600 FabScan)
    baudrate: int | None = field(default=None, metadata=limits(choices=(9600, 19200, 38400, 57600, 115200, 230400, 250000)))
    reply_timeout_s: float = field(default=2.0, metadata=limits(0.05, 60.0))


@dataclass(frozen=True)
class CameraConfig:
    device: str = "0"
    width: int | None = field(default=None, metadata=limits(16, 10000))
    height: int | None = field(default=None, metadata=limits(16, 10000))
    exposure_s: float | None = field(default=None, metadata=limits(1e-5, 10.0))
    rotation: int = field(default=0, metadata=limits(choices=(0, 90, 180, 270)))
    stale_frames: int = field(default=2, metadata=limits(0, 100))


@dataclass(frozen=True)
class ReconstructionOptions:
    heights: int | None = field(default=None, metadata=limits(4, 100000))
    mask_to_crop: bool = True


@dataclass(frozen=True)
class OutputConfig:
    """What a scan or replay writes beside the surface: a closed mesh, a STEP file, a Poisson mesh of
    the cloud (``mesh_poisson.ply``, octree depth ``poisson_depth``, its ``poisson_trim`` least
    supported vertices removed: 0 keeps it closed), the check of a known object
    (``"sphere:DIAMETER"`` or ``"cylinder:DIAMETER"``, mm: its fitted size and form error)."""

    close: bool = False
    step: bool = False
    poisson: bool = False
    poisson_depth: int = field(default=8, metadata=limits(5, 12))
    poisson_trim: float = field(default=0.02, metadata=limits(0.0, 0.5, hi_open=True))
    check: str | None = None

    def __post_init__(self) -> None:
        if self.check is not None:
            KnownObject.parse(self.check)  # a one-line error before any scan


@dataclass(frozen=True)
class SimulationConfig:
    preset: str = field(default="ciclop", metadata=limits(choices=("ciclop", "ciclop_small")))
    object: str = "vase"
    object_size_mm: float = field(default=80.0, metadata=limits(5.0, 200.0))
    # default: Gaussian read noise; none: a noise-free camera; webcam: every effect of a cheap webcam
    noise: str = field(default="default", metadata=limits(choices=NOISES))
    # webcam effects on their own, on top of noise default or none (simulators/webcam.py)
    effects: tuple[str, ...] = field(default=(), metadata=limits(choices=EFFECTS, distinct=True))
    seed: int = field(default=0, metadata=limits(0, 2**32 - 1))

    def __post_init__(self) -> None:
        if self.noise == "webcam" and self.effects:
            raise ConfigError('effects: noise = "webcam" already has every effect; give effects with noise default or none')


@dataclass(frozen=True)
class ScannerConfig:
    """Everything a scan needs to know, from a file and the command line."""

    board: BoardConfig = field(default_factory=BoardConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    plan: ScanPlan = field(default_factory=ScanPlan)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    crop: Cylinder = field(default_factory=Cylinder)
    reconstruction: ReconstructionOptions = field(default_factory=ReconstructionOptions)
    fit: FitOptions = field(default_factory=FitOptions)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    output: OutputConfig = field(default_factory=OutputConfig)

    def to_dict(self) -> dict[str, Any]:
        """Every table as plain TOML/JSON values (``None`` fields left out)."""
        return {name: _table(getattr(self, name)) for name in SECTIONS}

    def processing_dict(self) -> dict[str, Any]:
        """The tables that decide how captures become cloud, grid and surface (recorded in sessions)."""
        full = self.to_dict()
        return {name: full[name] for name in PROCESSING_SECTIONS}

    def override(self, section: str, **values: Any) -> ScannerConfig:
        """A copy with ``values`` (those not None) replacing keys of ``section`` (command-line options)."""
        given = {k: v for k, v in values.items() if v is not None}
        if not given:
            return self
        merged = {**_table(getattr(self, section)), **given}
        return replace(self, **{section: _section(section, merged, source="command line")})


def _table(obj: Any) -> dict[str, Any]:
    return obj.to_dict() if hasattr(obj, "to_dict") else dump(obj)


SECTIONS: dict[str, type] = {
    "board": BoardConfig,
    "camera": CameraConfig,
    "plan": ScanPlan,
    "detection": DetectionConfig,
    "crop": Cylinder,
    "reconstruction": ReconstructionOptions,
    "fit": FitOptions,
    "simulation": SimulationConfig,
    "output": OutputConfig,
}


def _section(name: str, table: Any, *, source: str) -> Any:
    return load(SECTIONS[name], table, source=source, section=f"[{name}]", error=ConfigError)


def load_config(path: str | Path | None) -> ScannerConfig:
    """Read a configuration file (``None``: all defaults)."""
    if path is None:
        return ScannerConfig()
    doc = read_toml(path, error=ConfigError, what="configuration file")
    return config_from_dict(doc, source=str(path))


def config_from_dict(doc: dict[str, Any], *, source: str) -> ScannerConfig:
    """A configuration from parsed tables (a TOML file, or the options recorded in a session)."""
    values: dict[str, Any] = {}
    for name, table in doc.items():
        if name not in SECTIONS:
            raise ConfigError(f"{source}: unknown table [{name}]; expected some of {', '.join(SECTIONS)}")
        values[name] = _section(name, table, source=source)
    return ScannerConfig(**values)
