"""The ASGI application of ``lasersurf serve``: pages, JSON routes, the websocket (Starlette).

Routes (every one behind :class:`~lasersurf.web.security.Guard`)::

    GET  /                      the pages (static/index.html)
    GET  /api/state             rig, Adjust values, plan, current job
    GET  /api/sessions          data_dir/*/session with lasersurf info's lines
    GET  /api/outputs/NAME      the output files of a scan or replay
    GET  /api/files/NAME/PATH   one output file (a download)
    GET  /api/session/NAME.zip  the recorded session of NAME as a zip (frames included)
    GET  /api/rig/frame.jpg     a picture from the camera as it is now
    POST /api/rig/ACTION        laser, motor, turn, sensor, camera, safe          (controller only)
    POST /api/adjust            channel, threshold, ROI, crop, exposure...        (controller only)
    POST /api/config/save       write the Adjust values to the config file        (controller only)
    POST /api/scan/start|stop|resume, /api/replay                                 (controller only)
    WS   /ws                    hello, control, page; state, job, progress, points, frames

A POST must name the controlling page in ``X-Lasersurf-Client`` (the id its websocket was
given); others get 409. Errors are ``{"error": "one line"}`` with 400 (a value the rig or the
loader refuses), 409 (busy, not the controller) or 404.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import logging
import zipfile
from collections.abc import AsyncIterator, Callable, Mapping
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from lasersurf.web.hub import dumps
from lasersurf.web.rig import RigBusyError
from lasersurf.web.security import Guard
from lasersurf.web.service import USER_ERRORS, LiveService, ServiceError

log = logging.getLogger("lasersurf")

STATIC = Path(__file__).resolve().parent / "static"
CLIENT_HEADER = "x-lasersurf-client"
MAX_BODY = 64 * 1024
PAGES = ("rig", "adjust", "scan", "sessions")


def json_response(value: Any, status: int = 200) -> Response:
    return Response(dumps(value), status_code=status, media_type="application/json")


def error(message: str, status: int) -> Response:
    return json_response({"error": message}, status)


def create_app(service: LiveService, *, token: str | None = None, loopback_only: bool = True) -> Guard:
    """The application serving ``service`` (wrapped in the token / Host / Origin guard)."""
    hub = service.hub

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        service.start()
        try:
            yield
        finally:
            await run_in_threadpool(service.shutdown)

    async def index(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"cache-control": "no-store"})

    async def state(request: Request) -> Response:
        return json_response(await run_in_threadpool(service.snapshot))

    async def sessions(request: Request) -> Response:
        return await _call(service.sessions)

    async def outputs(request: Request) -> Response:
        return await _call(service.outputs, request.path_params["name"])

    async def file(request: Request) -> Response:
        try:
            path = service.output_file(request.path_params["name"], request.path_params["path"])
        except ServiceError as exc:
            return error(str(exc), 404)
        return FileResponse(path, filename=path.name, content_disposition_type="inline")

    async def session_zip(request: Request) -> Response:
        name = request.path_params["name"]

        def build() -> bytes:
            folder = service.output_file(name, "session/session.jsonl").parent
            buffer = io.BytesIO()
            with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as zf:  # PNGs are compressed already
                for path in sorted(folder.rglob("*")):
                    if path.is_file():
                        zf.write(path, f"{name}-session/{path.relative_to(folder).as_posix()}")
            return buffer.getvalue()

        try:
            data = await run_in_threadpool(build)
        except ServiceError as exc:
            return error(str(exc), 404)
        return Response(data, media_type="application/zip",
                        headers={"content-disposition": f'attachment; filename="{name}-session.zip"'})

    async def frame(request: Request) -> Response:
        try:
            jpeg = await run_in_threadpool(service.snapshot_jpeg)
        except RigBusyError as exc:
            return error(str(exc), 409)
        return Response(jpeg, media_type="image/jpeg", headers={"cache-control": "no-store"})

    def action(fn: Callable[[dict[str, Any]], Any]) -> Callable[[Request], Any]:
        async def endpoint(request: Request) -> Response:
            if not hub.is_controller(request.headers.get(CLIENT_HEADER)):
                return error("this page is watching: another page controls the rig (take control once it is free)"
                             if hub.controller else "this page does not control the rig: take control first", 409)
            body = await request.body()
            if len(body) > MAX_BODY:
                return error(f"request body: expected at most {MAX_BODY} bytes", 400)
            if body and "application/json" not in request.headers.get("content-type", ""):
                return error("request body: expected JSON (Content-Type: application/json)", 400)
            try:
                data = json.loads(body) if body else {}
            except ValueError:
                return error("request body: not valid JSON", 400)
            if not isinstance(data, dict):
                return error("request body: expected a JSON object", 400)
            return await _call(fn, data)

        return endpoint

    async def _call(fn: Callable[..., Any], *args: Any) -> Response:
        try:
            return json_response(await run_in_threadpool(fn, *args))
        except RigBusyError as exc:
            return error(str(exc), 409)
        except (ServiceError, *USER_ERRORS) as exc:
            return error(str(exc), 400)
        except OSError as exc:
            where = f": {exc.filename}" if exc.filename else ""
            return error(f"{exc.strerror or exc}{where}", 400)

    def rig_action(name: str) -> Callable[[dict[str, Any]], Any]:
        return lambda body: service.rig_command(name, body)

    async def websocket(ws: WebSocket) -> None:
        await ws.accept()
        client = hub.add()
        control = hub.take_control(client.id)
        sender = None
        try:
            await ws.send_text(dumps({"type": "hello", "client": client.id, "control": control,
                                      **(await run_in_threadpool(service.snapshot))}))
            cloud = service.live_cloud()
            if cloud is not None and cloud[0]["count"]:
                hub.publish_binary("cloud", cloud[0], cloud[1], to=client.id)
            sender = asyncio.ensure_future(hub.sender(client, ws.send_text, ws.send_bytes))
            if control:
                service.publish_state()
            while True:
                message = await ws.receive()
                if message["type"] == "websocket.disconnect":
                    break
                reply = _handle(client, message)
                if reply is not None:
                    await ws.send_text(dumps(reply))
        except WebSocketDisconnect:
            pass
        finally:
            if sender is not None:
                sender.cancel()
            if hub.remove(client):
                await run_in_threadpool(service.controller_left)

    def _handle(client: Any, message: Mapping[str, Any]) -> dict[str, Any] | None:
        text = message.get("text")
        if text is None:
            return {"type": "error", "message": "websocket: expected a JSON text message such as {\"op\": \"control\"}"}
        try:
            data = json.loads(text)
        except ValueError:
            return {"type": "error", "message": "websocket: not valid JSON; nothing was done"}
        op = data.get("op") if isinstance(data, dict) else None
        if op == "control":
            granted = hub.take_control(client.id)
            service.publish_state()
            return {"type": "control", "control": granted,
                    "message": "" if granted else "another page controls the rig; this one watches"}
        if op == "release":
            if hub.release(client.id):
                service.controller_left()
            return {"type": "control", "control": False, "message": "released"}
        if op == "page":
            page = data.get("page")
            if page not in PAGES:
                return {"type": "error", "message": f"websocket: page: expected one of {', '.join(PAGES)}, got {page!r}"}
            client.adjust = page == "adjust"
            service.adjust.wake()
            return None
        if op == "ping":
            return {"type": "pong"}
        return {"type": "error",
                "message": f"websocket: op: expected control, release, page or ping, got {op!r}; nothing was done"}

    routes = [
        Route("/", index),
        Route("/api/state", state),
        Route("/api/sessions", sessions),
        Route("/api/outputs/{name}", outputs),
        Route("/api/files/{name}/{path:path}", file),
        Route("/api/session/{name}.zip", session_zip),
        Route("/api/rig/frame.jpg", frame),
        *[Route(f"/api/rig/{name}", action(rig_action(name)), methods=["POST"])
          for name in ("laser", "motor", "turn", "sensor", "camera", "safe")],
        Route("/api/adjust", action(service.set_adjust), methods=["POST"]),
        Route("/api/config/save", action(service.save_config), methods=["POST"]),
        Route("/api/scan/start", action(service.start_scan), methods=["POST"]),
        Route("/api/scan/stop", action(lambda body: service.stop()), methods=["POST"]),
        Route("/api/scan/resume", action(service.resume), methods=["POST"]),
        Route("/api/replay", action(service.replay), methods=["POST"]),
        WebSocketRoute("/ws", websocket),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, lifespan=lifespan)
    return Guard(app, token=token, loopback_only=loopback_only)
