"""Serve a :class:`MockFirmware` on a pseudo-terminal, so any program can open it as a device.

``PtyServer(firmware).start()`` creates the pty (raw, 115200 8N1), returns the slave path
(e.g. ``/dev/pts/7``) and serves from a thread until :meth:`PtyServer.stop`;
:meth:`PtyServer.serve_forever` serves in the calling thread instead (the CLI uses it).
With a virtual clock the server keeps polling, so whoever advances the clock moves the board.
"""

from __future__ import annotations

import errno
import os
import select
import termios
import threading
import tty

from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.firmware import MockFirmware

POLL = 0.002  # s of wall time between looks at the firmware's scheduled output
BAUD_CONSTANTS = {9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400,
                  57600: termios.B57600, 115200: termios.B115200, 230400: termios.B230400}


class PtyServerError(SimulatorError):
    """The pseudo-terminal could not be created or served."""


class PtyServer:
    """A pseudo-terminal whose far end is a mock horus-fw board.

    Parameters
    ----------
    firmware : MockFirmware
        The board to serve (its clock drives the replies).
    baudrate : int
        Speed set on the pty (a pty has no real line speed; programs may check it).
    """

    def __init__(self, firmware: MockFirmware, *, baudrate: int = 115200) -> None:
        if baudrate not in BAUD_CONSTANTS:
            raise PtyServerError(f"baud rate must be one of {sorted(BAUD_CONSTANTS)}, got {baudrate}")
        self.firmware = firmware
        self.baudrate = baudrate
        self._master: int | None = None
        self._slave: int | None = None
        self.path: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def open(self) -> str:
        """Create the pty (raw mode, the baud rate set) and return its device path."""
        if self._master is not None:
            raise PtyServerError(f"pty already open at {self.path}")
        master, slave = os.openpty()
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        attrs[4] = attrs[5] = BAUD_CONSTANTS[self.baudrate]
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        return self.path

    def start(self) -> str:
        """Open the pty and serve it from a daemon thread; returns the device path."""
        path = self.open()
        self._thread = threading.Thread(target=self.serve_forever, name=f"pty-server {path}", daemon=True)
        self._thread.start()
        return path

    def serve_forever(self) -> None:
        """Pass bytes between the pty and the firmware until :meth:`stop` or a disconnect fault."""
        if self._master is None:
            self.open()
        master = self._master
        assert master is not None
        try:
            while not self._stop.is_set():
                readable, _, _ = select.select([master], [], [], POLL)
                if readable:
                    try:
                        data = os.read(master, 4096)
                    except OSError as exc:  # EIO: no client has the slave open right now
                        if exc.errno != errno.EIO:
                            raise
                        data = b""
                    if data:
                        self.firmware.write(data)
                if not self.firmware.connected:
                    break  # the disconnect fault: hang up the line
                out = self.firmware.read()
                if out:
                    os.write(master, out)
        finally:
            self._close_fds()

    def stop(self) -> None:
        """Stop serving and remove the pty (waits for the serving thread)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._close_fds()

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def __enter__(self) -> PtyServer:
        if self._master is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
