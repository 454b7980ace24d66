"""Who may talk to the server: the token, the Host and the Origin of every request and websocket.

An ASGI middleware in front of every route:

- **Token** (when the server has one; any bind other than loopback needs it): taken from the
  ``Authorization: Bearer`` header, the ``token`` query parameter or the ``lasersurf_token``
  cookie; a page opened with ``?token=`` gets the cookie (HttpOnly, SameSite=Strict), so its own
  requests and websocket carry it. A missing or wrong token is refused with 401.
- **Host**: on a loopback bind without a token, only ``127.0.0.1``, ``localhost`` and ``[::1]``
  are accepted as the Host, so a page of another site whose name was made to resolve to
  127.0.0.1 (DNS rebinding) is refused.
- **Origin**: a state-changing request (POST, PUT, PATCH, DELETE) and every websocket
  handshake that carries an ``Origin`` must come from the server's own origin; another site's
  page is refused with 403. (Requests without an Origin come from programs, not browsers.)
"""

from __future__ import annotations

import hmac
import ipaddress
import json
from collections.abc import Awaitable, Callable, MutableMapping
from http.cookies import SimpleCookie
from typing import Any
from urllib.parse import parse_qs, urlsplit

Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]

COOKIE = "lasersurf_token"
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
UNSAFE_METHODS = ("POST", "PUT", "PATCH", "DELETE")


def is_loopback(host: str) -> bool:
    """Whether a bind address is this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _hostname(host_header: str) -> str:
    """The name part of a Host header (``[::1]:8765`` -> ``::1``, ``localhost:80`` -> ``localhost``)."""
    if host_header.startswith("["):
        return host_header[1 : host_header.find("]")] if "]" in host_header else host_header
    return host_header.rsplit(":", 1)[0] if host_header.count(":") == 1 else host_header


class Guard:
    """The middleware (see the module docstring).

    Parameters
    ----------
    app : ASGI application
    token : str, optional
        The token every request must carry (None: no token, loopback only).
    loopback_only : bool
        Accept only loopback names as the Host (a loopback bind without a token).
    """

    def __init__(self, app: Any, *, token: str | None, loopback_only: bool) -> None:
        self.app = app
        self.token = token
        self.loopback_only = loopback_only

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        host = headers.get("host", "")
        if self.loopback_only and _hostname(host) not in LOOPBACK_NAMES:
            await self._refuse(scope, receive, send, 403,
                               f"host {host!r} refused: this server answers to 127.0.0.1 and localhost only")
            return
        set_cookie = False
        if self.token is not None:
            given, from_query = self._token(scope, headers)
            if given is None or not hmac.compare_digest(given.encode(), self.token.encode()):
                what = "missing" if given is None else "wrong"
                await self._refuse(scope, receive, send, 401,
                                   f"{what} token: open the address the server printed (http://HOST:PORT/?token=...) "
                                   "or send 'Authorization: Bearer TOKEN'")
                return
            set_cookie = from_query
        origin = headers.get("origin")
        unsafe = scope["type"] == "websocket" or scope.get("method", "GET") in UNSAFE_METHODS
        if unsafe and origin is not None and not self._same_origin(origin, host, scope):
            await self._refuse(scope, receive, send, 403,
                               f"cross-origin request refused: origin {origin!r} is not this server's")
            return
        if set_cookie and scope["type"] == "http":
            send = self._with_cookie(send)
        await self.app(scope, receive, send)

    def _token(self, scope: Scope, headers: dict[str, str]) -> tuple[str | None, bool]:
        auth = headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            return auth[7:].strip(), False
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        if "token" in query:
            return query["token"][-1], True
        if "cookie" in headers:
            cookie = SimpleCookie()
            try:
                cookie.load(headers["cookie"])
            except Exception:  # a malformed Cookie header counts as none
                return None, False
            if COOKIE in cookie:
                return cookie[COOKIE].value, False
        return None, False

    @staticmethod
    def _same_origin(origin: str, host: str, scope: Scope) -> bool:
        parts = urlsplit(origin)
        scheme = "https" if scope.get("scheme") in ("https", "wss") else "http"
        return parts.scheme == scheme and parts.netloc.lower() == host.lower()

    def _with_cookie(self, send: Send) -> Send:
        value = f"{COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict"

        async def wrapped(message: MutableMapping[str, Any]) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", value.encode())]}
            await send(message)

        return wrapped

    @staticmethod
    async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, message: str) -> None:
        body = json.dumps({"error": message}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
        if scope["type"] == "http":
            await send({"type": "http.response.start", "status": status, "headers": headers})
            await send({"type": "http.response.body", "body": body})
            return
        await receive()  # the websocket.connect message, answered by the refusal
        if "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", "status": status, "headers": headers})
            await send({"type": "websocket.http.response.body", "body": body})
        else:
            await send({"type": "websocket.close", "code": 1008, "reason": message[:120]})
