"""Scanner configuration files (``configs/*.toml``): one table per stage, strictly validated.

A file may hold any of these tables (defaults apply to the rest)::

    [board]            port, baudrate, reply_timeout_s
    [camera]           device, width, height, exposure_s, rotation, stale_frames
    [plan]             acquisition.plan.ScanPlan
    [detection]        triangulation.laser_line.DetectionConfig
    [crop]             triangulation.triangulate.Cylinder (diameter, height, z_min)
    [reconstruction]   heights, mask_to_crop
    [fit]              threshold, initial, plane, max_depth, quantile
    [simulation]       preset, object, object_size_mm, noise, seed

An unknown table or key, a wrong type or a value out of range is a :class:`ConfigError` naming
the file, the key and what is allowed.
"""

from __future__ import annotations

import tomllib
import types
import typing
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from lasersurf.acquisition.errors import AcquisitionError
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.fitting.errors import FittingError
from lasersurf.triangulation.errors import TriangulationError
from lasersurf.triangulation.laser_line import DetectionConfig
from lasersurf.triangulation.triangulate import Cylinder


PROCESSING_SECTIONS = ("detection", "crop", "reconstruction", "fit")


class ConfigError(ValueError):
    """A configuration file or option the program cannot use; the message names file and key."""


def _range(lo: float | None = None, hi: float | None = None, *, choices: tuple[Any, ...] | None = None) -> dict:
    return {"lo": lo, "hi": hi, "choices": choices}


@dataclass(frozen=True)
class BoardConfig:
    port: str | None = field(default=None, metadata=_range())
    baudrate: int = field(default=115200, metadata=_range(choices=(9600, 19200, 38400, 57600, 115200, 230400, 250000)))
    reply_timeout_s: float = field(default=2.0, metadata=_range(0.05, 60.0))


@dataclass(frozen=True)
class CameraConfig:
    device: str = field(default="0", metadata=_range())
    width: int | None = field(default=None, metadata=_range(16, 10000))
    height: int | None = field(default=None, metadata=_range(16, 10000))
    exposure_s: float | None = field(default=None, metadata=_range(1e-5, 10.0))
    rotation: int = field(default=0, metadata=_range(choices=(0, 90, 180, 270)))
    stale_frames: int = field(default=2, metadata=_range(0, 100))


@dataclass(frozen=True)
class ReconstructionOptions:
    heights: int | None = field(default=None, metadata=_range(4, 100000))
    mask_to_crop: bool = field(default=True, metadata=_range())


@dataclass(frozen=True)
class FitConfig:
    threshold: float = field(default=0.1, metadata=_range(1e-9, 1e6))
    initial: tuple[int, int] = field(default=(3, 6), metadata=_range(1, 1000))
    plane: str = field(default="tls", metadata=_range(choices=("tls", "paper")))
    max_depth: int = field(default=8, metadata=_range(0, 30))
    quantile: float = field(default=1.0, metadata=_range(1e-6, 1.0))


@dataclass(frozen=True)
class SimulationConfig:
    preset: str = field(default="ciclop", metadata=_range(choices=("ciclop", "ciclop_small")))
    object: str = field(default="vase", metadata=_range())
    object_size_mm: float = field(default=80.0, metadata=_range(5.0, 200.0))
    noise: str = field(default="default", metadata=_range(choices=("default", "none")))
    seed: int = field(default=0, metadata=_range(0, 2**32 - 1))


@dataclass(frozen=True)
class ScannerConfig:
    """Everything a scan needs to know, from a file and the command line."""

    board: BoardConfig = field(default_factory=BoardConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    plan: ScanPlan = field(default_factory=ScanPlan)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    crop: Cylinder = field(default_factory=Cylinder)
    reconstruction: ReconstructionOptions = field(default_factory=ReconstructionOptions)
    fit: FitConfig = field(default_factory=FitConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)

    def to_dict(self) -> dict[str, Any]:
        return {
            "board": _plain(self.board),
            "camera": _plain(self.camera),
            "plan": self.plan.to_dict(),
            "detection": self.detection.to_dict(),
            "crop": self.crop.to_dict(),
            "reconstruction": _plain(self.reconstruction),
            "fit": _plain(self.fit),
            "simulation": _plain(self.simulation),
        }

    def processing_dict(self) -> dict[str, Any]:
        """The tables that decide how captures become cloud, grid and surface (recorded in sessions)."""
        full = self.to_dict()
        return {name: full[name] for name in PROCESSING_SECTIONS}

    def override(self, section: str, **values: Any) -> ScannerConfig:
        """A copy with ``values`` (those not None) replacing keys of ``section`` (command-line options)."""
        given = {k: v for k, v in values.items() if v is not None}
        if not given:
            return self
        current = getattr(self, section)
        if section == "plan":
            return replace(self, plan=_delegate(ScanPlan, {**self.plan.to_dict(), **given}, "command line", "plan"))
        merged = {**_plain(current), **given}
        return replace(self, **{section: _section(type(current), merged, source="command line", section=section)})


def _plain(obj: Any) -> dict[str, Any]:
    out = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def _types(annotation: Any) -> tuple[type, ...]:
    """The runtime types an annotation admits (``int | None`` -> ``(int, NoneType)``)."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        return tuple(t for arg in typing.get_args(annotation) for t in _types(arg))
    if origin is tuple:
        return (tuple,)
    return (annotation,)


def _check(cls: type, key: str, value: Any, *, source: str, section: str) -> Any:
    f = cls.__dataclass_fields__[key]
    hints = typing.get_type_hints(cls)
    allowed = _types(hints[key])
    where = f"{source}: [{section}] {key}"
    meta = f.metadata
    if value is None:
        if type(None) in allowed:
            return None
        raise ConfigError(f"{where}: a value is required")
    if tuple in allowed:
        if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise ConfigError(f"{where}: expected two integers such as [3, 6], got {value!r}")
        items = tuple(value)
    else:
        if bool in allowed:
            ok = isinstance(value, bool)
        elif int in allowed:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif float in allowed:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            value = float(value) if ok else value
        else:
            ok = isinstance(value, str)
        if not ok:
            names = " or ".join(t.__name__ for t in allowed if t is not type(None))
            raise ConfigError(f"{where}: expected {names}, got {value!r}")
        items = (value,)
    choices, lo, hi = meta.get("choices"), meta.get("lo"), meta.get("hi")
    for item in items:
        if choices is not None and item not in choices:
            raise ConfigError(f"{where}: expected one of {', '.join(map(str, choices))}, got {item!r}")
        if (lo is not None and item < lo) or (hi is not None and item > hi):
            raise ConfigError(f"{where}: expected a value in [{lo}, {hi}], got {item!r}")
    return items if tuple in allowed else value


def _section(cls: type, table: Any, *, source: str, section: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [{section}] expected a table, got {table!r}")
    names = [f.name for f in fields(cls)]
    for key in table:
        if key not in names:
            raise ConfigError(f"{source}: [{section}] unknown key {key!r}; expected one of {', '.join(names)}")
    values = {}
    for f in fields(cls):
        if f.name in table:
            values[f.name] = _check(cls, f.name, table[f.name], source=source, section=section)
        elif f.default is MISSING and f.default_factory is MISSING:  # type: ignore[misc]
            raise ConfigError(f"{source}: [{section}] {f.name}: a value is required")
    return cls(**values)


def _delegate(cls: Any, table: Any, source: str, section: str) -> Any:
    """A stage's own dataclass from a table; its errors are re-worded with the file name."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [{section}] expected a table, got {table!r}")
    try:
        if cls is ScanPlan:
            return ScanPlan.from_dict(table, source=source)
        return cls.from_dict(dict(table))
    except (AcquisitionError, TriangulationError, FittingError, ValueError, TypeError) as exc:
        message = str(exc)
        if not message.startswith(source):
            message = f"{source}: [{section}] {message}"
        raise ConfigError(message) from None


OWN_SECTIONS = {
    "board": BoardConfig,
    "camera": CameraConfig,
    "reconstruction": ReconstructionOptions,
    "fit": FitConfig,
    "simulation": SimulationConfig,
}
DELEGATED = {"plan": ScanPlan, "detection": DetectionConfig, "crop": Cylinder}


def load_config(path: str | Path | None) -> ScannerConfig:
    """Read a configuration file (``None``: all defaults)."""
    if path is None:
        return ScannerConfig()
    source = str(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{source}: no such configuration file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML ({exc})") from None
    return config_from_dict(doc, source=source)


def config_from_dict(doc: dict[str, Any], *, source: str) -> ScannerConfig:
    """A configuration from parsed tables (a TOML file, or the options recorded in a session)."""
    values: dict[str, Any] = {}
    for name, table in doc.items():
        if name in OWN_SECTIONS:
            values[name] = _section(OWN_SECTIONS[name], table, source=source, section=name)
        elif name in DELEGATED:
            values[name] = _delegate(DELEGATED[name], table, source, name)
        else:
            known = ", ".join([*OWN_SECTIONS, *DELEGATED])
            raise ConfigError(f"{source}: unknown table [{name}]; expected some of {known}")
    return ScannerConfig(**values)
