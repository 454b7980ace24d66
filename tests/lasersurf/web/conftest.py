"""Fixtures of the web view's tests: the simulated rig (one renderer per module), the service, a client."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from starlette.testclient import TestClient

from lasersurf.config import load_config
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.rig_session import simulated_scanner
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import ciclop_small
from lasersurf.triangulation.rig import RigModel
from lasersurf.web.app import create_app
from lasersurf.web.hub import CLOUD, FRAME, POINTS
from lasersurf.web.rig import LiveRig
from lasersurf.web.service import LiveService

CONFIG = Path(__file__).resolve().parents[3] / "configs" / "sim-small.toml"
BASE = "http://127.0.0.1:8765"
ORIGIN = BASE


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    config = load_config(CONFIG)
    return Renderer(Scene(object=make_object(config.simulation.object, config.simulation.object_size_mm)), ciclop_small())


def live_rig(renderer: Renderer) -> LiveRig:
    scanner = simulated_scanner(renderer=renderer)
    return LiveRig(board=scanner.board, camera=scanner.camera, clock=scanner.clock,
                   rig=RigModel.from_dict(scanner.rig_dict()), simulated=scanner, discard_frames=1)


@pytest.fixture
def service(renderer: Renderer, tmp_path: Path) -> Iterator[LiveService]:
    svc = LiveService(live_rig(renderer), load_config(CONFIG), data_dir=tmp_path / "scans", max_fps=30)
    yield svc
    svc.shutdown()


@pytest.fixture
def client(service: LiveService) -> Iterator[TestClient]:
    with TestClient(create_app(service), base_url=BASE) as c:
        yield c


def post(client: TestClient, path: str, body: dict[str, Any] | None = None, *, as_client: str | None,
         origin: str | None = ORIGIN) -> Any:
    headers = {"X-Lasersurf-Client": as_client or ""}
    if origin is not None:
        headers["Origin"] = origin
    return client.post(path, json=body or {}, headers=headers)


def receive_until(ws: Any, want: Callable[[dict[str, Any], bytes | None], bool], *, limit: int = 5000,
                  seconds: float = 120.0) -> tuple[dict[str, Any], bytes | None]:
    """Read messages until ``want(message, payload)``; binary ones are decoded (header, payload)."""
    deadline = time.monotonic() + seconds
    for _ in range(limit):
        if time.monotonic() > deadline:
            break
        message = ws.receive()
        if message.get("text") is not None:
            doc, payload = json.loads(message["text"]), None
        else:
            doc, payload = decode(message["bytes"])
        if want(doc, payload):
            return doc, payload
    raise AssertionError("the expected message did not come")


def decode(data: bytes) -> tuple[dict[str, Any], bytes]:
    kind = data[0]
    n = int.from_bytes(data[1:5], "little")
    header = json.loads(data[5 : 5 + n])
    assert header["type"] == {FRAME: "frame", POINTS: "points", CLOUD: "cloud"}[kind]
    return header, data[5 + n :]


def wait_job(service: LiveService, *, seconds: float = 180.0) -> Any:
    job = service.job
    assert job is not None and job.thread is not None
    job.thread.join(seconds)
    assert not job.thread.is_alive(), "the job did not end"
    return job


@pytest.fixture
def web() -> SimpleNamespace:
    """The helpers above, for the test modules (conftest modules are not importable by name)."""
    return SimpleNamespace(post=post, receive_until=receive_until, decode=decode, wait_job=wait_job, base=BASE,
                           ws="ws://127.0.0.1:8765/ws",
                           origin=ORIGIN, config=CONFIG, live_rig=live_rig)
