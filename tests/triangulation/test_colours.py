"""Colour balance of a background frame: grey world, exposure, caps."""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf.triangulation.colours import ColourBalance, balance_summary, frame_balance


def test_a_tinted_dark_frame_becomes_neutral_and_bright() -> None:
    rng = np.random.default_rng(0)
    tint = np.array([1.3, 1.0, 0.6])  # warm room light
    grey = rng.uniform(10, 25, size=(64, 64, 1))
    frame = np.clip(grey * tint, 0, 255).astype(np.uint8)
    balance = frame_balance(frame)
    out = balance.apply(frame.reshape(-1, 3)).astype(np.float64)
    assert np.allclose(out.mean(axis=0) / out.mean(), 1.0, atol=0.03)
    assert np.quantile(out.max(axis=1), 0.99) == pytest.approx(0.9 * 255, abs=6)


def test_a_red_object_on_a_grey_platform_stays_red() -> None:
    frame = np.full((64, 64, 3), 30, np.uint8)
    frame[20:30, 20:30] = [60, 10, 10]  # the object: 2 % of the frame
    balance = frame_balance(frame)
    red = balance.apply(np.array([[60, 10, 10]], np.uint8))[0]
    assert red[0] > 3 * red[1] and abs(int(red[1]) - int(red[2])) <= 1


def test_bright_frames_are_not_darkened_and_black_is_not_amplified_into_noise() -> None:
    assert frame_balance(np.full((8, 8, 3), 250, np.uint8)).exposure == 1.0
    assert frame_balance(np.zeros((8, 8, 3), np.uint8)) == ColourBalance()
    assert frame_balance(np.ones((8, 8, 3), np.uint8)).exposure == 16.0
    assert frame_balance(np.full((8, 8), 20, np.uint8)).white == (1.0, 1.0, 1.0)  # grey camera


def test_the_summary_gives_the_mean_white_balance_and_the_exposure_range() -> None:
    s = balance_summary([ColourBalance((0.9, 1.0, 1.1), 2.0), ColourBalance((1.1, 1.0, 0.9), 3.0)])
    assert s == {"white_balance_rgb": [1.0, 1.0, 1.0], "exposure_gain": [2.0, 3.0]}
    assert balance_summary([]) == {}
