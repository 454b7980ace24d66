"""The web view's routes and websocket in-process: control, rig commands, Adjust, refusals, safety."""

from __future__ import annotations

import json

import numpy as np
import pytest
from starlette.testclient import TestClient

from lasersurf.config import load_config
from lasersurf.detecting import OverlayDetector
from lasersurf.triangulation.laser_line import detect_line
from lasersurf.web.app import create_app
from lasersurf.web.service import LiveService


def lasers(service: LiveService) -> frozenset[int]:
    """What the mock firmware has on (the board's truth, not what the server remembers)."""
    return service.rig.simulated.firmware.table_state().lasers_on


def motor(service: LiveService) -> bool:
    return service.rig.simulated.firmware.table_state().motor_enabled


def test_first_page_controls_the_rig_second_watches(client: TestClient, service: LiveService, web) -> None:
    with client.websocket_connect(web.ws) as first, client.websocket_connect(web.ws) as second:
        hello1, hello2 = first.receive_json(), second.receive_json()
        assert hello1["type"] == hello2["type"] == "hello"
        assert hello1["control"] is True and hello2["control"] is False
        assert hello1["rig"]["simulated"] and hello1["rig"]["width"] == 480 and hello1["rig"]["height"] == 640
        r = web.post(client, "/api/rig/laser", {"index": 1, "on": True}, as_client=hello1["client"])
        assert r.status_code == 200, r.text
        assert r.json()["state"]["lasers_on"] == [1] and lasers(service) == {1}
        # the watcher may not act, and nothing changes
        r = web.post(client, "/api/rig/laser", {"index": 2, "on": True}, as_client=hello2["client"])
        assert r.status_code == 409 and "watching" in r.json()["error"]
        r = web.post(client, "/api/rig/turn", {"degrees": 30}, as_client=None)
        assert r.status_code == 409
        assert lasers(service) == {1} and service.rig.board.angle_deg == 0.0
        second.send_json({"op": "control"})
        reply = web.receive_until(second, lambda m, _: m.get("type") == "control")[0]
        assert reply["control"] is False and "another page controls" in reply["message"]
    # the controller went away: its laser is off, and the motor
    assert lasers(service) == frozenset() and not motor(service)
    assert service.hub.controller is None


def test_watcher_takes_control_once_it_is_free(client: TestClient, web) -> None:
    with client.websocket_connect(web.ws) as a, client.websocket_connect(web.ws) as b:
        ha, hb = a.receive_json(), b.receive_json()
        assert ha["control"] and not hb["control"]
        a.send_json({"op": "release"})
        assert web.receive_until(a, lambda m, _: m.get("type") == "control")[0]["control"] is False
        b.send_json({"op": "control"})
        assert web.receive_until(b, lambda m, _: m.get("type") == "control")[0]["control"] is True
        r = web.post(client, "/api/rig/motor", {"on": True}, as_client=hb["client"])
        assert r.status_code == 200 and r.json()["state"]["motor"] is True


def test_rig_commands_drive_the_board(client: TestClient, service: LiveService, web) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        r = web.post(client, "/api/rig/turn", {"degrees": 45}, as_client=me)
        assert r.status_code == 200 and r.json()["angle_deg"] == pytest.approx(45.0)
        state = service.rig.simulated.firmware.table_state()
        assert state.angle_deg == pytest.approx(45.0) and state.motor_enabled
        dark = web.post(client, "/api/rig/sensor", {"channel": 0}, as_client=me).json()["value"]
        web.post(client, "/api/rig/laser", {"index": 1, "on": True}, as_client=me)
        lit = web.post(client, "/api/rig/sensor", {"channel": 0}, as_client=me).json()["value"]
        assert lit > dark  # the mock LDR sees the laser
        r = web.post(client, "/api/rig/camera", {"exposure_s": 0.05, "gain": 1.5}, as_client=me)
        assert r.json()["settings"]["exposure"] == 0.05 and r.json()["settings"]["gain"] == 1.5
        picture = client.get("/api/rig/frame.jpg")
        assert picture.status_code == 200 and picture.content[:2] == b"\xff\xd8"
        r = web.post(client, "/api/rig/safe", {}, as_client=me)
        assert r.json()["problems"] == [] and lasers(service) == frozenset() and not motor(service)
        for body, words in (({"index": 3, "on": True}, "laser: expected one of [1, 2]"),
                            ({"index": "1", "on": True}, "index: expected a number"),
                            ({"on": True}, "index: a value is required")):
            r = web.post(client, "/api/rig/laser", body, as_client=me)
            assert r.status_code == 400 and words in r.json()["error"], r.text
        r = web.post(client, "/api/rig/turn", {"degrees": 1e9}, as_client=me)
        assert r.status_code == 400 and "degrees in -3600..3600" in r.json()["error"]
        r = web.post(client, "/api/rig/camera", {"device": "/dev/video0"}, as_client=me)
        assert r.status_code == 400 and "one camera" in r.json()["error"]
        r = web.post(client, "/api/rig/dance", {}, as_client=me)
        assert r.status_code in (404, 405)
        assert lasers(service) == frozenset()


def test_malformed_websocket_messages_get_an_error_and_change_nothing(client: TestClient, service: LiveService,
                                                                      web) -> None:
    with client.websocket_connect(web.ws) as ws:
        ws.receive_json()
        for send, words in ((lambda: ws.send_text("{not json"), "not valid JSON"),
                            (lambda: ws.send_bytes(b"\x00\x01"), "expected a JSON text message"),
                            (lambda: ws.send_json(["control"]), "op: expected control"),
                            (lambda: ws.send_json({"op": "laser_on"}), "op: expected control"),
                            (lambda: ws.send_json({"op": "page", "page": "../etc"}), "page: expected one of")):
            send()
            reply = web.receive_until(ws, lambda m, _: m.get("type") == "error")[0]
            assert words in reply["message"]
        ws.send_json({"op": "ping"})
        assert web.receive_until(ws, lambda m, _: m.get("type") in ("pong", "error"))[0]["type"] == "pong"
        assert service.hub.controller is not None  # still connected, still the controller
    assert lasers(service) == frozenset() and not motor(service)


def test_post_bodies_are_checked(client: TestClient, web) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        headers = {"X-Lasersurf-Client": me, "Origin": web.origin}
        r = client.post("/api/rig/motor", content=b"on=1", headers={**headers, "Content-Type": "application/x-www-form-urlencoded"})
        assert r.status_code == 400 and "expected JSON" in r.json()["error"]
        r = client.post("/api/rig/motor", content=b"{", headers={**headers, "Content-Type": "application/json"})
        assert r.status_code == 400 and "not valid JSON" in r.json()["error"]
        r = client.post("/api/rig/motor", content=b"[1]", headers={**headers, "Content-Type": "application/json"})
        assert r.status_code == 400 and "expected a JSON object" in r.json()["error"]


def test_adjust_streams_overlays_with_the_scans_detection(client: TestClient, service: LiveService, web) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        r = web.post(client, "/api/adjust", {"laser": 1, "background": "each"}, as_client=me)
        assert r.status_code == 200, r.text
        ws.send_json({"op": "page", "page": "adjust"})
        header, jpeg = web.receive_until(ws, lambda m, p: m.get("type") == "frame")
        assert jpeg[:2] == b"\xff\xd8" and header["width"] == 480 and header["height"] == 640
        rows = header["figures"]["rows"]
        assert rows > 100 and header["lines"][0].startswith(f"rows found {rows} / 640")
        # the same detection on frames taken the same way, independently of the stream
        ws.send_json({"op": "page", "page": "rig"})
        service.adjust.wake()
        rig = service.rig
        bg, frame = rig.capture(0), rig.capture(1)
        mask = OverlayDetector(service.config, rig.rig).mask(1)[0]
        expect = len(detect_line(frame, bg, config=service.config.detection, mask=mask))
        assert abs(expect - rows) <= 0.05 * rows  # sensor noise differs between the two takes
        ws.send_json({"op": "page", "page": "adjust"})
        r = web.post(client, "/api/adjust", {"detection": {"threshold": 250.0}}, as_client=me)
        assert r.json()["detection"]["threshold"] == 250.0
        header, _ = web.receive_until(ws, lambda m, p: m.get("type") == "frame" and m["figures"]["threshold"] == 250.0)
        assert header["figures"]["rows"] == 0 and "no laser line found" in header["lines"]
        roi = [300, 500, 100, 300]
        r = web.post(client, "/api/adjust", {"detection": {"threshold": 12.0, "roi": roi}, "background": "held"},
                     as_client=me)
        assert r.json()["detection"]["roi"] == roi and r.json()["background"] == "held"
        header, _ = web.receive_until(ws, lambda m, p: m.get("type") == "frame" and m["figures"]["threshold"] == 12.0
                                      and m["background"] == "held")
        assert 0 < header["figures"]["rows"] <= 200
        assert service.adjust.fps is not None and service.adjust.fps > 0
    assert lasers(service) == frozenset()  # the controller left Adjust (and the server): lasers off


@pytest.mark.parametrize(("body", "words"), [
    ({"detection": {"threshold": -1}}, "[detection] threshold: expected"),
    ({"detection": {"channel": "green"}}, "[detection] channel: expected"),
    ({"detection": {"roi": [5, 1, 0, 10]}}, "roi"),
    ({"detection": {"colour": "red"}}, "unknown key 'colour'"),
    ({"crop": {"diameter": -5}}, "diameter"),
    ({"exposure_s": 20}, "exposure_s"),
    ({"background": "sometimes"}, "background: expected one of held, each, none"),
    ({"laser": 4}, "laser: expected one of [1, 2]"),
    ({"speed": 3}, "unknown keys ['speed']"),
])
def test_adjust_refuses_values_the_loader_refuses(client: TestClient, service: LiveService, web, body, words) -> None:
    before = service.config
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        r = web.post(client, "/api/adjust", body, as_client=me)
        assert r.status_code == 400 and words in r.json()["error"], r.text
    assert service.config == before


def test_saved_config_is_read_by_the_cli(client: TestClient, service: LiveService, web, tmp_path) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        web.post(client, "/api/adjust", {"detection": {"threshold": 20.0, "channel": "max", "otsu": True,
                                                        "roi": [10, 600, 20, 460]},
                                         "crop": {"diameter": 150.0, "height": 120.0, "z_min": 1.0},
                                         "exposure_s": 0.04}, as_client=me)
        r = web.post(client, "/api/config/save", {"name": "adjusted.toml"}, as_client=me)
        assert r.status_code == 200, r.text
        path = r.json()["path"]
        for bad in ("../evil.toml", "x.txt", 5):
            r = web.post(client, "/api/config/save", {"name": bad}, as_client=me)
            assert r.status_code == 400 and "ending in .toml" in r.json()["error"]
    loaded = load_config(path)
    assert loaded.detection == service.config.detection and loaded.detection.threshold == 20.0
    assert loaded.detection.roi == (10, 600, 20, 460) and loaded.detection.channel == "max"
    assert loaded.crop.diameter == 150.0 and loaded.plan.exposure_s == 0.04
    assert loaded.simulation == service.config.simulation  # the simulated rig it was adjusted on
    from lasersurf.cli import main

    frames = tmp_path / "f"
    frames.mkdir()
    import cv2

    bg, frame = service.rig.capture(0), service.rig.capture(1)
    cv2.imwrite(str(frames / "bg.png"), bg)
    cv2.imwrite(str(frames / "l1.png"), frame)
    assert main(["-q", "detect", str(frames / "l1.png"), "--background", str(frames / "bg.png"), "--config", path,
                 "-o", str(tmp_path / "o.png")]) == 0


def test_cross_origin_and_foreign_hosts_are_refused(client: TestClient, service: LiveService, web) -> None:
    with client.websocket_connect(web.ws) as ws:
        me = ws.receive_json()["client"]
        for origin in ("http://evil.example", "http://127.0.0.1:9999", "null", "https://127.0.0.1:8765"):
            r = web.post(client, "/api/rig/laser", {"index": 1, "on": True}, as_client=me, origin=origin)
            assert r.status_code == 403 and "cross-origin request refused" in r.json()["error"], origin
        assert lasers(service) == frozenset()
        # a page of another site cannot open the websocket (it would watch the camera)
        from starlette.testclient import WebSocketDenialResponse

        with pytest.raises(WebSocketDenialResponse) as denied:
            with client.websocket_connect(web.ws, headers={"Origin": "http://evil.example"}):
                pass
        assert denied.value.status_code == 403
        # DNS rebinding: another site's name pointed at 127.0.0.1
        r = client.get("/api/state", headers={"Host": "evil.example:8765"})
        assert r.status_code == 403 and "127.0.0.1 and localhost only" in r.json()["error"]
        assert client.get("/api/state", headers={"Host": "localhost:8765"}).status_code == 200
        r = web.post(client, "/api/rig/laser", {"index": 1, "on": True}, as_client=me)  # same origin: fine
        assert r.status_code == 200 and lasers(service) == {1}


def test_token_is_checked_on_every_request_and_the_websocket(service: LiveService, web) -> None:
    from starlette.testclient import WebSocketDenialResponse

    app = create_app(service, token="s3cret-token", loopback_only=False)
    with TestClient(app, base_url="http://192.0.2.10:8765") as client:
        for headers in ({}, {"Authorization": "Bearer wrong-token"}):
            r = client.get("/api/state", headers=headers)
            assert r.status_code == 401 and "token" in r.json()["error"]
        assert client.get("/", params={"token": "nope"}).status_code == 401
        with pytest.raises(WebSocketDenialResponse) as denied:
            with client.websocket_connect("ws://192.0.2.10:8765/ws"):
                pass
        assert denied.value.status_code == 401
        assert client.get("/api/state", headers={"Authorization": "Bearer s3cret-token"}).status_code == 200
        page = client.get("/", params={"token": "s3cret-token"})  # the printed address: sets the cookie
        assert page.status_code == 200 and "HttpOnly" in page.headers["set-cookie"]
        assert "SameSite=Strict" in page.headers["set-cookie"]
        assert client.get("/api/state").status_code == 200  # the cookie carries it now
        with client.websocket_connect("ws://192.0.2.10:8765/ws") as ws:
            me = ws.receive_json()["client"]
            r = web.post(client, "/api/rig/laser", {"index": 1, "on": True}, as_client=me, origin="http://192.0.2.10:8765")
            assert r.status_code == 200 and lasers(service) == {1}
        client.cookies.clear()
        r = client.post("/api/rig/laser", json={"index": 2, "on": True})
        assert r.status_code == 401
    assert lasers(service) == frozenset()


def test_shutdown_switches_lasers_and_motor_off_under_a_connected_controller(service: LiveService, web) -> None:
    """What the lifespan runs when the server exits (the process test sends a real SIGINT)."""
    with TestClient(create_app(service), base_url=web.base) as client:
        with client.websocket_connect(web.ws) as ws:
            me = ws.receive_json()["client"]
            web.post(client, "/api/rig/laser", {"index": 2, "on": True}, as_client=me)
            web.post(client, "/api/rig/motor", {"on": True}, as_client=me)
            assert lasers(service) == {2} and motor(service)
            service.shutdown()
            assert lasers(service) == frozenset() and not motor(service)
            r = web.post(client, "/api/rig/laser", {"index": 1, "on": True}, as_client=me)
            assert r.status_code == 409 and "closed" in r.json()["error"]
    assert lasers(service) == frozenset()


def test_state_and_json_are_plain_json(client: TestClient) -> None:
    state = client.get("/api/state").json()
    assert state["plan"]["steps"] == 24 and state["adjust"]["detection"]["threshold"] == 12.0
    assert state["job"] is None and json.loads(json.dumps(state)) == state
    assert np.isfinite(state["state"]["angle_deg"])
