"""What a cheap webcam does to the light: the effects of the simulator's ``webcam`` preset.

The renderer's default camera is kind: Gaussian read noise on a clean, linear, full-colour image.
A C270-class webcam (1/4" CMOS, ~2.8 um pixels, Bayer colour filter, fixed-focus plastic lens,
auto exposure, MJPEG over USB) on a Ciclop in a lit room is not. :class:`WebcamEffects` holds each
effect's strength (0 or None: off); :data:`WEBCAM` is the preset with all of them, and
:func:`webcam_effects` picks some by name (``[simulation] effects``), each at the preset's value.

Per effect, what is modelled and why the preset has the value it has:

``drift``
    Auto exposure and gain hunting: every frame's brightness is scaled by ``1 + drift * N(0, 1)``
    (clipped at 3 sigma). A few percent, the global brightness change the issue measured between a
    laser shot and its background shot.
``flicker``
    Room light (``room_light`` DN on a white surface, on top of the steady ``SimParams.ambient``)
    modulated at twice the mains frequency (``flicker_hz``, 100 Hz on 50 Hz mains) by
    ``flicker_depth`` (fluorescent tubes on magnetic ballasts ~0.3-0.4, cheap LED lamps up to 1).
    The rolling shutter exposes sensor line ``i`` from ``t0 + i * line_time`` for the exposure
    time, so each line integrates another part of the cycle: bands across the frame. The Ciclop's
    webcam is mounted sideways, so its sensor lines are the portrait frame's columns
    (``shutter_lines = "columns"``): the bands run parallel to the laser line. ``t0`` is random per frame.
``specular``
    Glossy objects (``gloss``, ``shininess``: a Phong lobe): a highlight of the room lamp (above
    and in front of the scanner) in every frame, and a glint where the laser's mirror direction
    meets the camera, much brighter than the diffuse line.
``texture``
    A printed, painted object: piecewise-constant colour patches (:class:`~lasersurf.simulators.scene.PatchAlbedo`)
    of white, black, red, green, blue, yellow and grey; a red laser on green, blue or black returns a tenth of what it does on white.
``speckle``
    A laser on a rough surface seen through a small aperture: fully developed speckle has an
    exponential intensity distribution; at f/2 and 650 nm the speckle grain (2.44 lambda N ~ 3
    um) is about one pixel, so the pixel integrates a few grains: a Gamma distribution of mean 1
    and contrast (std / mean) ``speckle`` per lit pixel, fixed for a given table angle and laser.
``saturation``
    Users turn the laser or exposure up until the line is clearly seen: ``laser_power`` scales the
    lasers so lines saturate light surfaces; charge above full scale spills into the neighbouring
    pixels (``bloom`` of the excess, Gaussian of ``bloom_sigma`` px): saturated lines grow wide.
``scatter``
    Laser light that does not stay in the line: subsurface scattering in plastic and plaster, and
    veiling glare of a plastic lens: a fraction ``scatter`` of the laser light spread in a wide halo
    (Gaussian, ``scatter_sigma`` px), raising the laser shot above its background far from the line.
``crosstalk``
    The green (and blue) filters of a Bayer sensor pass some 650 nm light, and charge leaks between
    neighbouring pixels: ``crosstalk`` of red added to green, half of it to blue.
``bayer``
    One colour per pixel (RGGB mosaic), noise and quantisation on the mosaic, then OpenCV's
    bilinear demosaicing: the red channel has half the resolution and its noise is correlated.
``shot_noise``
    Photon noise: the variance in DN grows with the signal, ``noise_sigma**2 + shot_noise * signal``
    (at 66 DN, the preset's mean background, 5.8 DN at the preset's 0.45 and the default read
    noise of 2 DN: the high gain of a webcam in a dim room).
``blur``
    A fixed-focus lens slightly out of focus at 320 mm: ``blur_sigma`` px.
``jpeg``
    MJPEG over USB (what a webcam sends at 960 x 1280 and video rates): each frame JPEG-encoded
    at ``jpeg_quality`` with 4:2:2 chroma (OpenCV's encoder and decoder), so the red channel
    carries half the horizontal colour resolution and block artefacts.

The ground truth (:meth:`~lasersurf.simulators.renderer.Renderer.lit_points`) is geometry only and
stays exact whatever the effects.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, fields, replace

import cv2
import numpy as np

from lasersurf.simulators.errors import SimulatorError


class WebcamEffectsError(SimulatorError, ValueError):
    """An effect name or strength the simulator does not know."""


@dataclass(frozen=True)
class WebcamEffects:
    """Strength of each webcam effect; the default is none of them (see the module notes).

    Parameters
    ----------
    drift : float
        Standard deviation of the frame-to-frame brightness factor (fraction).
    room_light : float
        Flickering room light: brightness of a white surface, DN at the nominal exposure.
    flicker_hz : float
        Frequency of the room light's modulation, Hz.
    flicker_depth : float
        Modulation depth of the room light, 0..1.
    line_time : float
        Rolling shutter: time between the starts of consecutive sensor lines, s.
    shutter_lines : {"rows", "columns"}
        Whether the sensor's lines are the frame's rows or (a camera mounted sideways) columns.
    gloss, shininess : float
        Specular reflectance of the object and Phong exponent of its highlight.
    texture : bool
        Colour patches on the object (replacing its albedo).
    speckle : float
        Speckle contrast (std / mean of the laser intensity per pixel).
    laser_power : float
        Factor on every laser's power.
    bloom, bloom_sigma : float
        Fraction of the light above full scale spread to the neighbours, and the spread, px.
    scatter, scatter_sigma : float
        Fraction of the laser light in the halo, and its size, px.
    crosstalk : float
        Fraction of red added to green (half of it to blue).
    bayer : bool
        Sample an RGGB mosaic and demosaic it.
    shot_noise : float
        Noise variance per DN of signal, DN.
    blur_sigma : float
        Extra optical blur, px (on top of ``SimParams.blur_sigma``).
    jpeg_quality : int or None
        MJPEG quality (1..100) of the delivered frames; None: uncompressed.
    """

    drift: float = 0.0
    room_light: float = 0.0
    flicker_hz: float = 100.0
    flicker_depth: float = 0.0
    line_time: float = 1.0 / 30.0 / 1280.0
    shutter_lines: str = "rows"
    gloss: float = 0.0
    shininess: float = 20.0
    texture: bool = False
    speckle: float = 0.0
    laser_power: float = 1.0
    bloom: float = 0.0
    bloom_sigma: float = 2.0
    scatter: float = 0.0
    scatter_sigma: float = 12.0
    crosstalk: float = 0.0
    bayer: bool = False
    shot_noise: float = 0.0
    blur_sigma: float = 0.0
    jpeg_quality: int | None = None
    names: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not (math.isfinite(v) and v >= 0):
                raise WebcamEffectsError(f"{f.name}: expected a finite number >= 0, got {v}")
        if self.flicker_depth > 1:
            raise WebcamEffectsError(f"flicker_depth: expected 0..1, got {self.flicker_depth}")
        if self.shutter_lines not in ("rows", "columns"):
            raise WebcamEffectsError(f"shutter_lines: expected 'rows' or 'columns', got {self.shutter_lines!r}")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise WebcamEffectsError(f"jpeg_quality: expected 1..100 or None, got {self.jpeg_quality}")
        if self.laser_power <= 0 or self.flicker_hz <= 0 or self.scatter_sigma <= 0 or self.bloom_sigma <= 0:
            raise WebcamEffectsError("laser_power, flicker_hz, scatter_sigma and bloom_sigma must be positive")
        if self.scatter > 1 or self.crosstalk > 1 or self.bloom > 1:
            raise WebcamEffectsError("scatter, crosstalk and bloom are fractions: expected 0..1")

    @property
    def active(self) -> bool:
        """Whether any effect is on (otherwise the renderer's plain camera applies)."""
        return self != WebcamEffects()

    @property
    def flickers(self) -> bool:
        return self.room_light > 0 and self.flicker_depth > 0

    def flicker_factor(self, lines: int, exposure: float, phase: float) -> np.ndarray:
        """Mean room-light intensity over each sensor line's exposure (mean 1 over a cycle), (lines,) float32.

        The light is ``1 + depth sin(w t)``; line ``i`` integrates it over ``[t_i, t_i + exposure]``
        with ``t_i = phase / w + i * line_time``.
        """
        w = 2.0 * math.pi * self.flicker_hz
        t = phase / w + np.arange(lines) * self.line_time
        if exposure * w < 1e-9:
            mean = np.sin(w * t)
        else:
            mean = (np.cos(w * t) - np.cos(w * (t + exposure))) / (w * exposure)
        return (1.0 + self.flicker_depth * mean).astype(np.float32)


EFFECT_FIELDS: dict[str, tuple[str, ...]] = {
    "drift": ("drift",),
    "flicker": ("room_light", "flicker_hz", "flicker_depth", "line_time", "shutter_lines"),
    "specular": ("gloss", "shininess"),
    "texture": ("texture",),
    "speckle": ("speckle",),
    "saturation": ("laser_power", "bloom", "bloom_sigma"),
    "scatter": ("scatter", "scatter_sigma"),
    "crosstalk": ("crosstalk",),
    "bayer": ("bayer",),
    "shot_noise": ("shot_noise",),
    "blur": ("blur_sigma",),
    "jpeg": ("jpeg_quality",),
}
"""The effects by name (``[simulation] effects``, ``--effects``) and the fields each sets."""

EFFECTS = tuple(EFFECT_FIELDS)

NOISES = ("default", "none", "webcam")
"""The simulated camera's noise (``[simulation] noise``, ``--noise``): Gaussian read noise, none, or
:data:`WEBCAM` (see :func:`simulation_effects`)."""

WEBCAM = WebcamEffects(
    drift=0.02,
    room_light=160.0,
    flicker_hz=100.0,
    flicker_depth=0.35,
    line_time=1.0 / 30.0 / 1280.0,
    shutter_lines="columns",
    gloss=0.25,
    shininess=20.0,
    texture=True,
    speckle=0.5,
    laser_power=2.0,
    bloom=0.3,
    bloom_sigma=2.0,
    scatter=0.15,
    scatter_sigma=10.0,
    crosstalk=0.08,
    bayer=True,
    shot_noise=0.45,
    blur_sigma=0.7,
    jpeg_quality=80,
    names=EFFECTS,
)
"""The ``webcam`` preset: every effect at a C270-like strength (see the module notes).

Checked against the statistics of a real C270 frame pair (issue 15: 4 % of the pixels differ by
more than 12 DN between the laser and the background shot, in half the rows more than 40 do): on
the 960 x 1280 ``ciclop`` rig with the textured vase, 3-5 % of the red channel's pixels differ by
more than 12 DN and 17-48 % of the rows have more than 40 such pixels (3 angles x 2 lasers); the
background's red channel averages 66 DN."""


def webcam_effects(names: Iterable[str]) -> WebcamEffects:
    """The effects named (each at :data:`WEBCAM`'s strength), the others off.

    Raises
    ------
    WebcamEffectsError
        For a name not in :data:`EFFECTS`.
    """
    chosen = tuple(dict.fromkeys(names))
    bad = [n for n in chosen if n not in EFFECT_FIELDS]
    if bad:
        raise WebcamEffectsError(f"effects: unknown {', '.join(map(repr, bad))}; expected some of {', '.join(EFFECTS)}")
    values = {key: getattr(WEBCAM, key) for n in chosen for key in EFFECT_FIELDS[n]}
    return replace(WebcamEffects(), **values, names=chosen)


# ---------------------------------------------------------------------------- sensor stages

def bayer_mosaic(image: np.ndarray) -> np.ndarray:
    """One colour per pixel of a BGR image, RGGB pattern (red at even rows and columns), (H, W)."""
    h, w = image.shape[:2]
    out = np.empty((h, w), image.dtype)
    out[0::2, 0::2] = image[0::2, 0::2, 2]
    out[0::2, 1::2] = image[0::2, 1::2, 1]
    out[1::2, 0::2] = image[1::2, 0::2, 1]
    out[1::2, 1::2] = image[1::2, 1::2, 0]
    return out


def demosaic(mosaic: np.ndarray) -> np.ndarray:
    """OpenCV's bilinear demosaicing of an RGGB ``uint8`` mosaic, (H, W, 3) BGR."""
    return cv2.cvtColor(mosaic, cv2.COLOR_BayerRGGB2BGR)


def jpeg_encode(image: np.ndarray, quality: int) -> np.ndarray:
    """A BGR ``uint8`` image as a JPEG stream with 4:2:2 chroma (an MJPEG webcam frame), (N,) uint8."""
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality),
                                            cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422])
    if not ok or data is None:  # pragma: no cover - OpenCV encodes any uint8 BGR image
        raise WebcamEffectsError("OpenCV could not JPEG-encode the frame")
    return np.asarray(data)


def jpeg_roundtrip(image: np.ndarray, quality: int) -> np.ndarray:
    """Encode (:func:`jpeg_encode`) and decode again: what an MJPEG webcam delivers, (H, W, 3) uint8."""
    decoded = cv2.imdecode(jpeg_encode(image, quality), cv2.IMREAD_COLOR)
    if decoded is None:  # pragma: no cover - OpenCV decodes what it encoded
        raise WebcamEffectsError("OpenCV could not decode its own JPEG stream")
    return decoded


def wide_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """A Gaussian blur of ``sigma`` px done at a quarter of the resolution (a halo, not detail)."""
    h, w = image.shape[:2]
    f = 4
    small = cv2.resize(image, (max(w // f, 1), max(h // f, 1)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / f)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def bloom(image: np.ndarray, *, level: float, fraction: float, sigma: float) -> np.ndarray:
    """Add ``fraction`` of the light above ``level`` spread over ``sigma`` px around it (in place)."""
    excess = np.maximum(image - np.float32(level), np.float32(0.0))
    if excess.any():
        image += cv2.GaussianBlur(excess, (0, 0), sigma) * np.float32(fraction)
    return image



def simulation_effects(noise: str, names: Iterable[str] = ()) -> WebcamEffects:
    """The effects of a simulated camera named by ``[simulation] noise`` and ``effects``.

    ``noise = "webcam"`` is :data:`WEBCAM` (then ``names`` must be empty: the preset has them
    all); otherwise the effects ``names`` (:func:`webcam_effects`), none by default.

    Raises
    ------
    WebcamEffectsError
        For an unknown effect, or effects given with the webcam preset.
    """
    chosen = tuple(names)
    if noise == "webcam":
        if chosen:
            raise WebcamEffectsError("effects: noise = \"webcam\" already has every effect; give effects with noise default or none")
        return WEBCAM
    return webcam_effects(chosen)
