"""The pages in a real browser: Debian's chromium, headless, driven by Playwright, on ``lasersurf serve --simulate``.

Screenshots go to each test's tmp folder (``adjust.png``, ``scan-running.png``, ``scan-done.png``,
``sessions.png``, ``watcher.png``).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
# what works on these machines (no network but loopback, root, no GPU): see the env notes
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
CONFIG = Path(__file__).resolve().parents[3] / "configs" / "sim-small.toml"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    data = tmp_path_factory.mktemp("served")
    proc = subprocess.Popen([sys.executable, "-m", "lasersurf", "serve", "--simulate", "--config", str(CONFIG),
                             "--port", "0", "--data", str(data / "scans")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        if not url.startswith("http://127.0.0.1:"):
            proc.kill()
            pytest.fail(f"lasersurf serve did not start: {proc.stderr.read()}")
        yield url, data / "scans"
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            assert proc.wait(timeout=60) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
            stderr = proc.stderr.read()
            proc.stderr.close()
        assert "rig closed: lasers and motor off" in stderr, stderr


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    if not CHROMIUM.exists():
        pytest.fail("the browser tests need Debian's chromium at /usr/bin/chromium: run scripts/setup.sh "
                    "(it installs it with apt-get) or apt-get install chromium")
    from playwright.sync_api import sync_playwright

    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(profile), executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 1400, "height": 900}, accept_downloads=True)
        try:
            yield context
        finally:
            context.close()


@pytest.fixture
def page(browser, server) -> Iterator[object]:
    pg = browser.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    yield pg
    pg.close()
    assert errors == [], errors  # no script error in the page


def number(page, selector: str) -> int:
    return int(page.inner_text(selector))


def test_adjust_page_shows_the_overlay_updating(page, server, tmp_path: Path) -> None:
    url, _ = server
    page.goto(url + "#adjust")
    page.wait_for_selector("#role.on", timeout=30000)  # the only page: it controls the rig
    page.wait_for_function("Number(document.querySelector('#frame-seq').dataset.seq || 0) >= 3", timeout=60000)
    first = int(page.get_attribute("#frame-seq", "data-seq"))
    page.wait_for_function(f"Number(document.querySelector('#frame-seq').dataset.seq) >= {first + 10}", timeout=60000)
    assert page.evaluate("document.querySelector('#adjust-img').naturalWidth") == 480
    rows = int(page.get_attribute("#figures", "data-rows"))
    assert rows > 100 and f"rows found {rows} / 640" in page.inner_text("#figures")
    fps = page.inner_text("#fps")
    page.screenshot(path=str(tmp_path / "adjust.png"))
    # a threshold above the laser's brightness: the overlay says so on the next frames
    page.fill("#adj-threshold-n", "250")
    page.press("#adj-threshold-n", "Enter")
    page.wait_for_function("document.querySelector('#figures').dataset.rows === '0'", timeout=30000)
    assert "no laser line found" in page.inner_text("#figures")
    page.screenshot(path=str(tmp_path / "adjust-threshold-250.png"))
    page.fill("#adj-threshold-n", "12")
    page.press("#adj-threshold-n", "Enter")
    page.wait_for_function("Number(document.querySelector('#figures').dataset.rows) > 100", timeout=30000)
    print(f"adjust page: {fps} as shown by the page")


def test_scan_page_grows_the_cloud_and_downloads_the_report(page, server, tmp_path: Path) -> None:
    url, scans = server
    page.goto(url + "#scan")
    page.wait_for_selector("#role.on", timeout=30000)
    page.evaluate("""() => { window.__points = [];
        new MutationObserver(() => window.__points.push(Number(document.querySelector('#points').textContent)))
          .observe(document.querySelector('#points'), {childList: true, characterData: true, subtree: true}); }""")
    page.fill("#scan-steps", "24")
    page.fill("#scan-name", "browser-vase")
    page.click("#scan-start")
    page.wait_for_function("Number(document.querySelector('#points').textContent) > 1500", timeout=120000)
    running = page.get_attribute("#job-state", "data-state")
    page.screenshot(path=str(tmp_path / "scan-running.png"))
    page.wait_for_selector("#job-state[data-state=done]", timeout=300000)
    page.wait_for_function("document.querySelector('#preview').naturalWidth > 0", timeout=60000)
    page.wait_for_selector("#downloads a", timeout=30000)
    page.screenshot(path=str(tmp_path / "scan-done.png"), full_page=True)
    seen = page.evaluate("window.__points")
    report = json.loads((scans / "browser-vase" / "report.json").read_text())
    total = sum(report["scan"]["points_per_laser"].values())
    grew = sorted(set(seen))
    assert running in ("running", "done") and len(grew) >= 10 and grew == sorted(grew)
    assert seen == sorted(seen) and seen[-1] == number(page, "#points") == total  # grew to the cloud's size
    # the 3-D view drew the points: the canvas is not just its background
    shot = cv2.imdecode(np.frombuffer(page.locator("#viewer").screenshot(), np.uint8), cv2.IMREAD_COLOR)
    lit = (np.abs(shot.astype(int) - shot[2, 2].astype(int)).sum(axis=2) > 60).mean()
    assert lit > 0.01, lit
    with page.expect_download() as info:
        page.click("#downloads a:text-is('report.json')")
    saved = tmp_path / "report.json"
    info.value.save_as(saved)
    assert json.loads(saved.read_text()) == report
    page.goto(url + "#sessions")
    page.wait_for_selector(".session[data-name='browser-vase']", timeout=30000)
    assert "24 of 24 steps complete" in page.inner_text(".session[data-name='browser-vase'] pre")
    page.screenshot(path=str(tmp_path / "sessions.png"), full_page=True)


def test_a_second_page_watches(browser, server, tmp_path: Path) -> None:
    url, _ = server
    first, second = browser.new_page(), browser.new_page()
    try:
        first.goto(url + "#rig")
        first.wait_for_selector("#role.on", timeout=30000)
        second.goto(url + "#rig")
        second.wait_for_selector("#role.watch", timeout=30000)
        assert second.is_disabled("#motor") and second.is_disabled("#all-off")
        assert second.is_visible("#take-control") is False  # the control is taken
        second.screenshot(path=str(tmp_path / "watcher.png"))
        first.close()  # the controller leaves: the watcher may take control
        second.wait_for_selector("#take-control:not([hidden])", timeout=30000)
        second.click("#take-control")
        second.wait_for_selector("#role.on", timeout=30000)
        assert not second.is_disabled("#motor")
    finally:
        for pg in (first, second):
            if not pg.is_closed():
                pg.close()
