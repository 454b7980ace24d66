"""Serve a mock board on a pseudo-terminal, so any program can open it as a device.

``PtyServer(firmware).start()`` creates the pty (raw, at the firmware's baud rate), returns the
slave path (e.g. ``/dev/pts/7``) and serves from a thread until :meth:`PtyServer.stop`;
:meth:`PtyServer.serve_forever` serves in the calling thread instead (the CLI uses it).

Like a USB serial line to an Arduino: a program opening the device resets a board with
``auto_reset`` (it then prints its hello after its boot time), and a program that sets another
line speed than the firmware's gets garbled bytes both ways. The server keeps no handle on the
slave side, so it sees when the last program closes it. With a virtual clock the server keeps
polling, so whoever advances the clock moves the board.
"""

from __future__ import annotations

import errno
import os
import select
import termios
import threading
import time
import tty

from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.serial_handlers.protocol_sim import MockBoard, garble

POLL = 0.002  # s of wall time between looks at the firmware's scheduled output
# The serving loop sleeps with time.sleep, never Event.wait: it runs on the main thread under
# `lasersurf sim-board`, and a KeyboardInterrupt (Ctrl-C) raised inside Event.wait can leave the
# event's lock held, so that stop() then hangs in Event.set (seen under load: 3 of 12 test runs).
BAUD_CONSTANTS = {9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400,
                  57600: termios.B57600, 115200: termios.B115200, 230400: termios.B230400}
_SPEEDS = {code: rate for rate, code in BAUD_CONSTANTS.items()}


class PtyServerError(SimulatorError):
    """The pseudo-terminal could not be created or served."""


class PtyServer:
    """A pseudo-terminal whose far end is a mock board.

    Parameters
    ----------
    firmware : MockBoard
        The board to serve (its clock drives the replies; its ``baudrate`` is the line speed).
    baudrate : int, optional
        Speed set on the pty at creation (default: the firmware's).
    """

    def __init__(self, firmware: MockBoard, *, baudrate: int | None = None) -> None:
        rate = firmware.baudrate if baudrate is None else baudrate
        if rate not in BAUD_CONSTANTS:
            raise PtyServerError(f"baud rate must be one of {sorted(BAUD_CONSTANTS)}, got {rate}")
        self.firmware = firmware
        self.baudrate = rate
        self._master: int | None = None
        self.path: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.opens = 0  # how many times a program opened the device
        self.bytes_in = 0  # bytes passed from the device to the firmware so far

    def open(self) -> str:
        """Create the pty (raw mode, the baud rate set) and return its device path."""
        if self._master is not None:
            raise PtyServerError(f"pty already open at {self.path}")
        master, slave = os.openpty()
        try:
            tty.setraw(slave)
            attrs = termios.tcgetattr(slave)
            attrs[4] = attrs[5] = BAUD_CONSTANTS[self.baudrate]
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
            self.path = os.ttyname(slave)
        finally:
            os.close(slave)  # no handle of ours on the slave: we see the client's opens and closes
        os.set_blocking(master, False)
        self._master = master
        return self.path

    def start(self) -> str:
        """Open the pty and serve it from a daemon thread; returns the device path."""
        path = self.open()
        self._thread = threading.Thread(target=self.serve_forever, name=f"pty-server {path}", daemon=True)
        self._thread.start()
        return path

    def _line_speed(self) -> int | None:
        assert self._master is not None
        try:
            return _SPEEDS.get(termios.tcgetattr(self._master)[4])
        except termios.error:
            return None

    def serve_forever(self) -> None:
        """Pass bytes between the pty and the firmware until :meth:`stop` or a disconnect fault."""
        if self._master is None:
            self.open()
        master = self._master
        assert master is not None
        client = False  # a program has the slave open
        try:
            while not self._stop.is_set():
                readable, _, _ = select.select([master], [], [], POLL)
                data = b""
                if readable:
                    try:
                        data = os.read(master, 4096)
                        opened = True
                    except BlockingIOError:  # readable, yet nothing there by the time we read
                        opened = True
                    except OSError as exc:  # EIO: no program has the slave open
                        if exc.errno != errno.EIO:
                            raise
                        opened = False
                else:
                    opened = True  # nothing to read and no hang-up: a program has it open
                if opened and not client:
                    self.opens += 1
                    self.firmware.port_opened()  # DTR rises as the port opens: an Arduino resets
                client = opened
                wrong_speed = client and self._line_speed() not in (None, self.firmware.baudrate)
                if data:
                    self.firmware.write(garble(data) if wrong_speed else data)
                    self.bytes_in += len(data)
                if not self.firmware.connected:
                    break  # the disconnect fault: hang up the line
                out = self.firmware.read()
                if out and client:
                    client = self._send(master, garble(out) if wrong_speed else out)
                if not client:
                    time.sleep(POLL)  # a hung-up master is always readable: do not spin
        finally:
            self._close_fds()

    def _send(self, master: int, data: bytes) -> bool:
        """Write ``data`` to the pty; False if the program closed it meanwhile (the bytes go nowhere)."""
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(master, view):]
            except BlockingIOError:  # the program reads slower than the board talks: wait for room
                time.sleep(POLL)
                if self._stop.is_set():
                    return False
            except OSError as exc:
                if exc.errno == errno.EIO:
                    return False
                raise
        return True

    def stop(self) -> None:
        """Stop serving and remove the pty (waits for the serving thread)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._close_fds()

    def _close_fds(self) -> None:
        if self._master is not None:
            try:
                os.close(self._master)
            except OSError:
                pass
        self._master = None

    def __enter__(self) -> PtyServer:
        if self._master is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
