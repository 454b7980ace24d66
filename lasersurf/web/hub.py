"""The connected pages: who controls the rig, who watches, and the messages they are sent.

Every page holds one websocket. The first page to ask becomes the *controller* (its requests may
change the rig's state); the others watch. Messages come from worker threads (the Adjust
stream, a scan's consumers) and are handed to the event loop; each page has its own queue, in
which at most one camera frame waits (a slow page gets fewer frames, never a growing backlog),
while the other messages (points, progress, state) all arrive, in order.

Binary messages are ``kind`` (1 byte: 1 camera frame, 2 points, 3 whole cloud), the header's
length (4 bytes, little-endian), the header (JSON, UTF-8) and the payload.
"""

from __future__ import annotations

import asyncio
import json
import math
import secrets
import struct
import threading
from dataclasses import dataclass, field
from typing import Any

FRAME, POINTS, CLOUD = 1, 2, 3
KINDS = {"frame": FRAME, "points": POINTS, "cloud": CLOUD}


def clean_json(value: Any) -> Any:
    """A JSON-safe copy: NaN and infinities become None (browsers' JSON has neither)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): clean_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean_json(v) for v in value]
    return value


def dumps(value: Any) -> str:
    return json.dumps(clean_json(value), separators=(",", ":"), allow_nan=False)


def binary_message(kind: int, header: dict[str, Any], payload: bytes) -> bytes:
    head = dumps(header).encode("utf-8")
    return struct.pack("<BI", kind, len(head)) + head + payload


@dataclass(eq=False)
class Client:
    """One connected page."""

    id: str
    queue: asyncio.Queue = field(default_factory=asyncio.Queue)
    adjust: bool = False  # wants the Adjust page's camera frames
    frames_waiting: int = 0


class Hub:
    """Connected pages, the controller, and thread-safe publishing to them."""

    def __init__(self) -> None:
        self.clients: dict[str, Client] = {}
        self.controller: str | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ pages (on the event loop)

    def add(self) -> Client:
        if self.loop is None:
            self.loop = asyncio.get_running_loop()
        client = Client(secrets.token_hex(8))
        with self._lock:
            self.clients[client.id] = client
        return client

    def remove(self, client: Client) -> bool:
        """Forget a page; True if it was the controller (control is then free)."""
        with self._lock:
            self.clients.pop(client.id, None)
            was = self.controller == client.id
            if was:
                self.controller = None
        return was

    def take_control(self, client_id: str) -> bool:
        """Make ``client_id`` the controller if nobody is; whether it is the controller now."""
        with self._lock:
            if self.controller is None and client_id in self.clients:
                self.controller = client_id
            return self.controller == client_id

    def release(self, client_id: str) -> bool:
        with self._lock:
            if self.controller == client_id:
                self.controller = None
                return True
            return False

    def is_controller(self, client_id: str | None) -> bool:
        with self._lock:
            return client_id is not None and client_id == self.controller

    @property
    def controller_on_adjust(self) -> bool:
        """The controlling page shows Adjust (and so wants the camera frames)."""
        with self._lock:
            client = self.clients.get(self.controller) if self.controller else None
            return client is not None and client.adjust

    # ------------------------------------------------------------------ messages (any thread)

    def publish(self, message: dict[str, Any], *, to: str | None = None) -> None:
        """Send a JSON message to every page (or to page ``to``)."""
        self._hand(dumps(message), frame=False, to=to)

    def publish_binary(self, kind: str, header: dict[str, Any], payload: bytes, *, to: str | None = None) -> None:
        """Send a binary message (``frame`` goes only to pages on Adjust, at most one waiting each)."""
        self._hand(binary_message(KINDS[kind], {"type": kind, **header}, payload), frame=kind == "frame", to=to)

    def _hand(self, data: str | bytes, *, frame: bool, to: str | None) -> None:
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        try:
            if _on_loop(loop):
                self._fanout(data, frame, to)
            else:
                loop.call_soon_threadsafe(self._fanout, data, frame, to)
        except RuntimeError:  # the loop closed meanwhile (server shutting down)
            pass

    def _fanout(self, data: str | bytes, frame: bool, to: str | None) -> None:
        with self._lock:
            clients = [self.clients[to]] if to in self.clients else ([] if to else list(self.clients.values()))
        for client in clients:
            if frame:
                if not client.adjust or client.frames_waiting >= 1:
                    continue
                client.frames_waiting += 1
            client.queue.put_nowait((data, frame))

    async def sender(self, client: Client, send_text: Any, send_bytes: Any) -> None:
        """Send a page its queued messages until cancelled (or its connection is gone)."""
        try:
            while True:
                data, frame = await client.queue.get()
                if frame:
                    client.frames_waiting -= 1
                if isinstance(data, bytes):
                    await send_bytes(data)
                else:
                    await send_text(data)
        except asyncio.CancelledError:
            raise
        except Exception:  # the page went away mid-send: its receiving side ends the connection
            return


def _on_loop(loop: asyncio.AbstractEventLoop) -> bool:
    try:
        return asyncio.get_running_loop() is loop
    except RuntimeError:
        return False
