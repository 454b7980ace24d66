"""Running the web view: listen, open the rig, serve with uvicorn until Ctrl-C, close the rig safely."""

from __future__ import annotations

import logging
import socket
from pathlib import Path

import uvicorn

from lasersurf.config import ConfigError, ScannerConfig
from lasersurf.triangulation.rig import RigModel
from lasersurf.web.app import create_app
from lasersurf.web.rig import open_live_rig
from lasersurf.web.security import is_loopback
from lasersurf.web.service import LiveService

log = logging.getLogger("lasersurf")


def listen(host: str, port: int) -> socket.socket:
    """A listening TCP socket (one-line error if the address is taken or not this machine's)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise ConfigError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    sock.listen(64)
    sock.set_inheritable(True)
    return sock


def address(host: str, port: int, token: str | None) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/" + (f"?token={token}" if token else "")


def serve(config: ScannerConfig, *, simulate: bool, rig: RigModel | None, host: str, port: int, token: str | None,
          token_generated: bool, data_dir: Path, config_path: Path | None, max_fps: float) -> int:
    """Serve until interrupted; the rig is closed (lasers and motor off) whatever happens."""
    sock = listen(host, port)
    try:
        live_rig = open_live_rig(config, simulate=simulate, rig=rig)
    except BaseException:
        sock.close()
        raise
    service = LiveService(live_rig, config, data_dir=data_dir, config_path=config_path, max_fps=max_fps)
    app = create_app(service, token=token, loopback_only=token is None and is_loopback(host))
    bound = sock.getsockname()[1]
    print(address(host, bound, token), flush=True)
    info = live_rig.info()
    log.info("serving the %s rig (%s, camera %s, %d x %d) on %s; scans in %s; Ctrl-C to stop",
             "simulated" if info.simulated else "real", info.board, info.camera, info.width, info.height,
             address(host, bound, None), data_dir)
    if token_generated:
        log.info("listening beyond this machine: every request needs the token printed above")
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", ws="websockets-sansio", lifespan="on",
                                           timeout_graceful_shutdown=5))
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:  # uvicorn shut down gracefully on Ctrl-C, then re-raised it: the normal end
        pass
    finally:
        service.shutdown()  # also when uvicorn never ran the lifespan (idempotent)
        sock.close()
    return 0
