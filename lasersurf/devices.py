"""The configured rig opened: the board and the camera of a :class:`~lasersurf.config.ScannerConfig`.

``lasersurf scan`` and ``lasersurf calibrate`` open a real rig the same way, here: the board's
port is opened first (a missing or busy port fails before the camera is touched) and the board
connected, then the camera is opened and configured; both are closed (camera first, then the
board: lasers and motor off) however the block ends.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from lasersurf.acquisition.board import Board, BoardError, open_board
from lasersurf.acquisition.camera import CameraSettings, OpenCVCamera
from lasersurf.acquisition.clock import Clock, SystemClock
from lasersurf.config import ConfigError, ScannerConfig

log = logging.getLogger("lasersurf")


@dataclass(frozen=True)
class Devices:
    """An opened rig: its board, its camera and the clock both run on."""

    board: Board
    camera: OpenCVCamera
    clock: Clock


@contextmanager
def open_rig(config: ScannerConfig, *, connect: bool = True, clock: Clock | None = None) -> Iterator[Devices]:
    """Open the board and the camera of ``config`` for the duration of a ``with`` block.

    Parameters
    ----------
    config : ScannerConfig
        Its ``[board]`` (port, dialect, baud rate, reply timeout) and ``[camera]`` (device, size,
        exposure, rotation, stale frames) tables.
    connect : bool
        Run the board's handshake (not when resuming: the board is probed instead; nothing here
        connects it then).
    clock : Clock, optional
        The clock of both devices (default the system clock).
    """
    board_cfg, cam_cfg = config.board, config.camera
    if board_cfg.port is None:
        raise ConfigError("no board port: give --port (USB boards appear as /dev/ttyUSB* or /dev/ttyACM*) "
                          "or [board] port in the configuration")
    clock = clock if clock is not None else SystemClock()
    board = open_board(board_cfg.port, board=board_cfg.dialect, baudrate=board_cfg.baudrate,
                       timeout=board_cfg.reply_timeout_s, clock=clock, connect=connect)
    try:
        camera = OpenCVCamera(cam_cfg.device, clock=clock, stale_frames=cam_cfg.stale_frames,
                              rotation=cam_cfg.rotation)
        camera.open()
        try:
            camera.configure(CameraSettings(width=cam_cfg.width, height=cam_cfg.height, exposure=cam_cfg.exposure_s))
            yield Devices(board, camera, clock)
        finally:
            camera.close()
    except BaseException:
        try:
            board.close()
        except BoardError as close_error:
            log.error("%s", close_error)  # keep the original error; report the failed shutdown
        raise
    board.close()
