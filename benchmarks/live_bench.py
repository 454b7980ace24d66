"""The Adjust page's frame rate on the simulated 480 x 640 rig, against the camera's own rate (target >= 10 frames/s).

Run: ``.venv/bin/python -m benchmarks live_bench`` (prints figures and returns them for ``results.json``; no assertion).

- *camera*: frames/s of the simulated camera alone (one render per read): the baseline, the
  ceiling of any live view of this rig;
- *stream*: the Adjust stream's frames (capture(s), the scan's detection with the crop mask, the
  overlay, JPEG) in-process, per background mode - ``held`` (the default: one capture per frame,
  the laser-off frame taken again every 2 s), ``each`` (two changes of lasers per frame, with the
  plan's discarded frame after each) and ``none``;
- *page*: what a websocket client of a real ``lasersurf serve --simulate`` process receives
  (frames counted over 8 s, the stream's cap raised to 60 frames/s).

Three repeats each; the load of the machine is printed with the figures (it is shared).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lasersurf.config import load_config
from lasersurf.detecting import OverlayDetector
from lasersurf.web.adjust import AdjustStream
from lasersurf.web.hub import Hub
from lasersurf.web.rig import open_live_rig

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "sim-small.toml"


def _rate(fn, seconds: float = 3.0) -> float:
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n / (time.perf_counter() - t0)


def _page_rate(seconds: float = 8.0) -> float:
    from websockets.sync.client import connect

    data = tempfile.mkdtemp(prefix="live-bench-")
    proc = subprocess.Popen([sys.executable, "-m", "lasersurf", "-q", "serve", "--simulate", "--config", str(CONFIG),
                             "--port", "0", "--max-fps", "60", "--data", data],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        url = proc.stdout.readline().strip()
        with connect(url.replace("http", "ws") + "ws", max_size=None) as ws:
            json.loads(ws.recv())
            ws.send(json.dumps({"op": "page", "page": "adjust"}))
            while not isinstance(ws.recv(), bytes):  # the first frame: the stream runs
                pass
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                if isinstance(ws.recv(timeout=10), bytes):
                    n += 1
            return n / (time.perf_counter() - t0)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        proc.stdout.close()
        shutil.rmtree(data, ignore_errors=True)


def main() -> dict:
    config = load_config(CONFIG)
    rig = open_live_rig(config, simulate=True)
    figures: dict = {"target_frames_per_second": 10.0, "load": os.getloadavg()[0]}
    try:
        stream = AdjustStream(rig, Hub(), OverlayDetector(config, rig.rig), active=lambda: True)
        print(f"load {figures['load']:.1f} on {os.cpu_count()} cores")
        camera = [_rate(rig.camera.read) for _ in range(3)]
        figures["camera"] = [min(camera), max(camera)]
        print(f"camera alone   : {min(camera):5.1f} .. {max(camera):5.1f} frames/s")
        for mode in ("held", "each", "none"):
            stream.set_settings(background=mode)
            rates = [_rate(stream._frame) for _ in range(3)]
            figures[f"stream {mode}"] = {"frames_per_second": [min(rates), max(rates)],
                                         "of_camera": [min(rates) / max(camera), max(rates) / min(camera)]}
            print(f"stream {mode:7s}: {min(rates):5.1f} .. {max(rates):5.1f} frames/s "
                  f"({min(rates) / max(camera):.2f} .. {max(rates) / min(camera):.2f} x the camera)")
    finally:
        rig.close()
    pages = [_page_rate() for _ in range(3)]
    figures["page held"] = [min(pages), max(pages)]
    print(f"page (held)    : {min(pages):5.1f} .. {max(pages):5.1f} frames/s over a websocket of lasersurf serve")
    figures["load_after"] = os.getloadavg()[0]
    print(f"load {figures['load_after']:.1f}")
    return figures


if __name__ == "__main__":
    main()
