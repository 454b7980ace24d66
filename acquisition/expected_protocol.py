"""Byte-exact protocol tests of a board driver, without hardware or simulator.

Modelled on pymeasure's ``expected_protocol``: a driver is built on a scripted serial port
that knows the exact bytes the driver must send, in order, and the exact bytes the board
answers to each; anything else fails at once, and leaving the block with pairs unused fails::

    from lasersurf.acquisition.board import HorusBoard
    from lasersurf.acquisition.expected_protocol import expected_protocol

    with expected_protocol(HorusBoard, [(b"M17\\n", b"ok\\r\\n")]) as board:
        board.motor_on()

A pair is ``(sent, reply)`` or ``(sent, reply, delay)``: the reply becomes readable ``delay``
seconds (of the port's virtual clock) after the last byte of ``sent`` was written, so a test can
say "the ``ok`` comes 3 s later, when the move is done". ``sent`` may be :data:`DTR_PULSE`: the
driver lowered and raised DTR (an Arduino's reset). A driver for another board is tested the
same way (``tests/acquisition/test_board.py``, ``test_fabscan_board.py``).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import serial
from serial.serialutil import SerialBase

from lasersurf.acquisition.clock import Clock, VirtualClock

DTR_PULSE = b"<DTR low, high>"  # a `sent` that matches the driver pulsing DTR

Pair = tuple[bytes, bytes] | tuple[bytes, bytes, float]


class ProtocolMismatch(AssertionError):
    """The driver sent other bytes than the script expects (or left pairs unused)."""


class ScriptedPort(SerialBase):
    """A serial port that expects exact bytes and answers with scripted bytes.

    Parameters
    ----------
    pairs : sequence of (sent, reply) or (sent, reply, delay)
        The conversation, in order.
    clock : Clock, optional
        Time for the replies' delays (default a new :class:`VirtualClock`); the driver finds it
        as the port's ``clock`` attribute, as it does on simulated ports.
    name : str
        The port's name in the driver's messages.
    disconnect_at : int, optional
        From the pair with this index on, the port raises as an unplugged device does.
    """

    def __init__(self, pairs: Sequence[Pair], *, clock: Clock | None = None, name: str = "script://board",
                 disconnect_at: int | None = None) -> None:
        self.pairs = [(p[0], p[1], float(p[2]) if len(p) > 2 else 0.0) for p in pairs]
        self.clock = clock if clock is not None else VirtualClock()
        self.done = 0
        self.sent = bytearray()
        self.disconnect_at = disconnect_at
        self._pending: list[tuple[float, int, bytes]] = []
        self._rx = bytearray()
        self._seq = 0
        self._dtr_low = False
        super().__init__(timeout=0)
        self.port = name
        self.is_open = True

    def _gone(self) -> bool:
        return self.disconnect_at is not None and self.done >= self.disconnect_at

    def open(self) -> None:
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def _expect(self, what: bytes) -> tuple[bytes, float]:
        if self.done >= len(self.pairs):
            raise ProtocolMismatch(f"unscripted bytes sent: {what!r}")
        expected, reply, delay = self.pairs[self.done]
        return expected, delay

    def _answer(self, reply: bytes, delay: float) -> None:
        self._seq += 1
        bisect.insort(self._pending, (self.clock.now() + delay, self._seq, reply))
        self.done += 1

    def write(self, data: bytes) -> int:
        if self._gone():
            raise serial.SerialException("write failed: [Errno 5] Input/output error")
        self.sent += data
        while self.sent:
            expected, delay = self._expect(bytes(self.sent))
            if len(self.sent) < len(expected):
                if not expected.startswith(bytes(self.sent)):
                    raise ProtocolMismatch(f"sent {bytes(self.sent)!r}, script expects {expected!r} "
                                           f"(pair {self.done})")
                break
            if bytes(self.sent[: len(expected)]) != expected:
                raise ProtocolMismatch(f"sent {bytes(self.sent)!r}, script expects {expected!r} (pair {self.done})")
            del self.sent[: len(expected)]
            self._answer(self.pairs[self.done][1], delay)
        return len(data)

    def _update_dtr_state(self) -> None:
        if not self._dtr_state:
            self._dtr_low = True
        elif self._dtr_low:
            self._dtr_low = False
            expected, delay = self._expect(DTR_PULSE)
            if expected != DTR_PULSE:
                raise ProtocolMismatch(f"the driver pulsed DTR, script expects {expected!r} (pair {self.done})")
            self._answer(self.pairs[self.done][1], delay)

    def _release(self) -> None:
        now = self.clock.now()
        cut = bisect.bisect_right(self._pending, (now, math.inf, b""))
        for _, _, reply in self._pending[:cut]:
            self._rx += reply
        del self._pending[:cut]

    def read(self, size: int = 1) -> bytes:
        self._release()
        if self._gone() and not self._rx:
            raise serial.SerialException("device reports readiness to read but returned no data")
        data = bytes(self._rx[:size])
        del self._rx[:size]
        return data

    @property
    def in_waiting(self) -> int:
        self._release()
        return len(self._rx)

    def reset_input_buffer(self) -> None:
        self._release()
        self._rx.clear()

    def reset_output_buffer(self) -> None:
        pass

    def assert_done(self) -> None:
        """Raise :class:`ProtocolMismatch` unless every pair was used and nothing else was sent."""
        if self.done != len(self.pairs):
            raise ProtocolMismatch(f"script not finished: next expected {self.pairs[self.done][0]!r} "
                                   f"(pair {self.done} of {len(self.pairs)})")
        if self.sent:
            raise ProtocolMismatch(f"unmatched bytes sent: {bytes(self.sent)!r}")


@contextmanager
def expected_protocol(driver: type[Any], pairs: Sequence[Pair], *, clock: Clock | None = None,
                      name: str = "script://board", disconnect_at: int | None = None,
                      **options: Any) -> Iterator[Any]:
    """A ``driver`` on a :class:`ScriptedPort` of ``pairs``; on leaving, every pair must have been used.

    Parameters
    ----------
    driver : type
        The driver class; it is built as ``driver(port, **options)``.
    pairs : sequence of (sent, reply) or (sent, reply, delay)
        The exact conversation.
    clock, name, disconnect_at
        As for :class:`ScriptedPort`.
    **options
        Further driver options.
    """
    port = ScriptedPort(pairs, clock=clock, name=name, disconnect_at=disconnect_at)
    instance = driver(port, **options)
    yield instance
    port.assert_done()
