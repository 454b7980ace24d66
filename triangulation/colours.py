"""Point colours a viewer shows as the object looks: white-balanced and exposed per background frame.

The background frames of a scan (laser off) are exposed for the laser line, not for colour: dark
(the simulated Ciclop's average 0.1 of full scale) and tinted by the room light and the camera's
white balance. Each frame's colours are corrected as a camera's automatic white balance and
exposure would have done, from the frame itself (so a capture's points get their final colour
the moment they are triangulated, live as on replay, and a drift of the exposure between frames
is undone):

- white balance by the frame's grey world (platform, wall and object): each channel scaled so the
  frame's mean is neutral grey (the whole frame, not the object's own points, so a red object on
  a grey platform stays red);
- exposure: one gain for all channels, putting the 99th percentile of the frame's brightest
  channel at ``target`` of full scale (between 1, never darker, and ``max_gain``; highlights
  beyond it clip).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

BRIGHT_QUANTILE = 0.99
SUBSAMPLE = 4  # every 4th pixel of every 4th row: plenty for a mean and a percentile


@dataclass(frozen=True)
class ColourBalance:
    """Per-channel gains applied to raw colours (``out = clip(raw * white * exposure)``).

    Attributes
    ----------
    white : (3,) float
        The white-balance gains, RGB (their mean is 1).
    exposure : float
        The common gain.
    """

    white: tuple[float, float, float] = (1.0, 1.0, 1.0)
    exposure: float = 1.0

    @property
    def gains(self) -> np.ndarray:
        """(3,) float, RGB."""
        return np.asarray(self.white) * self.exposure

    def apply(self, colours: np.ndarray) -> np.ndarray:
        """(N, 3) uint8 RGB -> (N, 3) uint8 RGB, corrected."""
        c = np.asarray(colours, dtype=np.float64) * self.gains
        return np.clip(np.round(c), 0, 255).astype(np.uint8)


def frame_balance(frame_rgb: np.ndarray, *, target: float = 0.9, max_gain: float = 16.0,
                  max_white: float = 4.0) -> ColourBalance:
    """The white balance and exposure that make a background frame look as the scene does.

    Parameters
    ----------
    frame_rgb : (H, W, 3) or (H, W) uint8
        The laser-off frame, RGB (grey: no white balance).
    target : float
        Where the 99th percentile of the balanced frame's brightest channel goes, fraction of 255.
    max_gain, max_white : float
        Caps of the exposure gain and of each white-balance gain (and its inverse): a black frame
        or a missing channel is not amplified into noise.
    """
    sample = np.asarray(frame_rgb)[::SUBSAMPLE, ::SUBSAMPLE]
    c = sample.reshape(-1, 3).astype(np.float64) if sample.ndim == 3 else sample.reshape(-1, 1).astype(np.float64)
    white = np.ones(3)
    if c.shape[1] == 3:
        m = c.mean(axis=0)
        if np.all(m > 0):
            white = np.clip(m.mean() / m, 1.0 / max_white, max_white)
            white /= white.mean()
        c = c * white
    brightest = functools.reduce(np.maximum, c.T)  # of each pixel's channels: 27x faster than c.max(axis=1)
    bright = float(np.quantile(brightest, BRIGHT_QUANTILE)) if len(c) else 0.0
    exposure = float(np.clip(target * 255.0 / bright, 1.0, max_gain)) if bright > 0 else 1.0
    return ColourBalance(white=(float(white[0]), float(white[1]), float(white[2])), exposure=exposure)


def balance_summary(balances: list[ColourBalance]) -> dict[str, object]:
    """What the report says of a scan's balances: the mean white balance and the exposure range."""
    if not balances:
        return {}
    white = np.mean([b.white for b in balances], axis=0)
    exposure = [b.exposure for b in balances]
    return {"white_balance_rgb": [round(float(g), 4) for g in white],
            "exposure_gain": [round(min(exposure), 4), round(max(exposure), 4)]}
