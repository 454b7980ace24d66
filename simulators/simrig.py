"""The simulated rig: the true rig model plus what only a simulator needs (laser sources, light, sensor).

Presets resemble a Ciclop scanner: a portrait camera (960 x 1280, f ~ 1430 px) looking at a
turntable whose centre is ~320 mm in front of it and ~90 mm below its optical axis, and two line
lasers beside the camera at about +-30 degrees whose sheets nearly contain the turntable axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.webcam import WebcamEffects
from lasersurf.triangulation.rig import CameraModel, LaserPlane, PlatformPose, RigModel


class SimulatedRigError(SimulatorError, ValueError):
    """Simulation parameters are inconsistent (e.g. a laser source off its own plane)."""


@dataclass(frozen=True)
class LaserSource:
    """Where a laser sheet comes from and how bright it is (simulation only).

    Parameters
    ----------
    index : int
        Firmware laser number, matching a :class:`~lasersurf.triangulation.rig.LaserPlane` of the rig.
    position : (3,) tuple of float
        The emitter in the camera frame, mm; it must lie on the laser's plane.
    color : (3,) tuple of float
        Spectral weight per BGR channel (a red laser is mostly R with a little G/B bleed).
    power : float
        Peak brightness (digital numbers) on a white surface facing the laser.
    """

    index: int
    position: tuple[float, float, float]
    color: tuple[float, float, float] = (0.02, 0.06, 1.0)
    power: float = 220.0


@dataclass(frozen=True)
class SimParams:
    """Light and sensor parameters of the simulated camera.

    Parameters
    ----------
    sources : tuple of LaserSource
        One per laser of the rig.
    sheet_sigma : float
        Standard deviation of the Gaussian profile across the laser sheet, mm.
    ambient : float
        Ambient light: brightness (digital numbers) of a white surface with the lasers off.
    exposure : float
        Exposure time, s (brightness scales with exposure relative to this value).
    noise_sigma : float
        Standard deviation of the additive Gaussian sensor noise, digital numbers (0: none).
    blur_sigma : float
        Optical blur, Gaussian standard deviation in pixels (0: none).
    noise_seed : int
        Seed of the renderer's bank of Gaussian noise samples (see :class:`~lasersurf.simulators.renderer.Renderer`).
    effects : WebcamEffects
        What a cheap webcam adds (:mod:`lasersurf.simulators.webcam`; default none).
    """

    sources: tuple[LaserSource, ...]
    sheet_sigma: float = 0.4
    ambient: float = 40.0
    exposure: float = 1.0 / 30.0
    noise_sigma: float = 2.0
    blur_sigma: float = 0.0
    noise_seed: int = 0
    effects: WebcamEffects = WebcamEffects()

    def __post_init__(self) -> None:
        for key in ("sheet_sigma", "exposure"):
            if not getattr(self, key) > 0:
                raise SimulatedRigError(f"{key}: expected a positive number, got {getattr(self, key)}")
        for key in ("ambient", "noise_sigma", "blur_sigma"):
            if not getattr(self, key) >= 0:
                raise SimulatedRigError(f"{key}: expected a non-negative number, got {getattr(self, key)}")

    def source(self, index: int) -> LaserSource:
        for s in self.sources:
            if s.index == index:
                return s
        raise SimulatedRigError(f"laser {index}: no source (have {[s.index for s in self.sources]})")

    def noise_free(self) -> SimParams:
        """The same parameters without sensor noise."""
        return replace(self, noise_sigma=0.0)


@dataclass(frozen=True)
class SimulatedRig:
    """The true rig model and the simulation-only parameters that go with it."""

    rig: RigModel
    params: SimParams

    def __post_init__(self) -> None:
        have = sorted(s.index for s in self.params.sources)
        if have != sorted(self.rig.laser_indices):
            raise SimulatedRigError(f"sources: expected one per laser {sorted(self.rig.laser_indices)}, got {have}")
        for s in self.params.sources:
            off = float(self.rig.laser(s.index).signed_distance(np.array(s.position)))
            if abs(off) > 1e-6:
                raise SimulatedRigError(f"laser {s.index}: source must lie on its plane, is {off:.3g} mm off")

    def with_camera(self, camera: CameraModel) -> SimulatedRig:
        """The same rig with another camera model (e.g. strong distortion for a test)."""
        return replace(self, rig=replace(self.rig, camera=camera))

    def with_params(self, **changes: Any) -> SimulatedRig:
        """The same rig with some :class:`SimParams` fields changed."""
        return replace(self, params=replace(self.params, **changes))


def _rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


@dataclass(frozen=True)
class CiclopGeometry:
    """Parameters of the Ciclop-like presets (mm, degrees)."""

    centre: tuple[float, float, float] = (1.5, 90.0, 320.0)
    pitch_deg: float = 1.2  # camera pitched down slightly
    roll_deg: float = 0.4
    laser_angle_deg: float = 30.0
    laser_height: float = 2.0  # source y in the camera frame (slightly below the lens)
    laser_skew_deg: tuple[float, float] = (0.25, -0.2)  # sheet tilt away from the axis direction
    laser_offset: tuple[float, float] = (0.6, -0.4)  # sheet offset from the axis at the centre, mm
    distortion: tuple[float, ...] = (0.05, -0.08, 0.0, 0.0, 0.0)
    principal_offset: tuple[float, float] = (1.3, -1.1)  # principal point minus image centre, px


def ciclop(scale: float = 1.0, geometry: CiclopGeometry | None = None, **params: Any) -> SimulatedRig:
    """A Ciclop-like rig: 960 x 1280 portrait, f ~ 1430 px (``scale`` multiplies size and focal).

    Parameters
    ----------
    scale : float
        Image scale: 1 gives 960 x 1280, 0.5 gives the 480 x 640 test preset.
    geometry : CiclopGeometry, optional
        Mounting geometry; the default resembles a Ciclop.
    **params
        Overrides of :class:`SimParams` fields (e.g. ``noise_sigma=0``).
    """
    g = geometry or CiclopGeometry()
    w, h = round(960 * scale), round(1280 * scale)
    f = 1430.0 * scale
    cx = (w - 1) / 2 + g.principal_offset[0] * scale
    cy = (h - 1) / 2 + g.principal_offset[1] * scale
    camera = CameraModel(w, h, ((f, 0.0, cx), (0.0, f * 1.0004, cy), (0.0, 0.0, 1.0)), g.distortion)
    # table x -> camera x, table z (up) -> camera -y, table y -> camera +z (away from the camera)
    r0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    rot = _rot_z(g.roll_deg) @ _rot_x(-g.pitch_deg) @ r0
    centre = np.array(g.centre)
    platform = PlatformPose(tuple(map(tuple, rot.tolist())), tuple(centre.tolist()))
    axis = rot[:, 2]
    lasers, sources = [], []
    for index, sign, skew, offset in ((1, -1.0, g.laser_skew_deg[0], g.laser_offset[0]), (2, 1.0, g.laser_skew_deg[1], g.laser_offset[1])):
        src = np.array([sign * centre[2] * math.tan(math.radians(g.laser_angle_deg)), g.laser_height, 0.0])
        to_centre = centre - src
        side = np.cross(axis, to_centre)
        side /= np.linalg.norm(side)
        point = centre + offset * side
        a = math.radians(skew)
        direction = math.cos(a) * axis + math.sin(a) * side
        normal = np.cross(point - src, direction)
        plane = LaserPlane.through(index, normal, src)
        lasers.append(plane)
        src = src - plane.signed_distance(src) * np.array(plane.normal)  # exactly on the plane
        sources.append(LaserSource(index=index, position=tuple(src.tolist())))
    rig = RigModel(camera=camera, lasers=tuple(lasers), platform=platform)
    return SimulatedRig(rig=rig, params=SimParams(sources=tuple(sources), **params))


def ciclop_small(**params: Any) -> SimulatedRig:
    """The 480 x 640 test preset of :func:`ciclop` (same geometry, f ~ 715 px)."""
    return ciclop(0.5, **params)
