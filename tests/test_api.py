"""REST + WebSocket API of the live console (console/api/app.py) against a real runtime.

Most tests use an *unstarted* runtime (commands apply at once, snapshots only change when a
command succeeds), so "bad input changed nothing" can be checked exactly; the ones about
rates, telemetry and the loop use a started one.
"""

from __future__ import annotations

import asyncio
import io
import json
import math
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from console.api.app import JSON_BODY_LIMIT, create_app, map_rgb, stream_telemetry
from console.api.schemas import StateOut
from console.gnc.grid import OccupancyGrid
from console.live.runtime import ConsoleRuntime
from console.missions.maps import empty, mclab

WALL = (10.0, -0.05)          # a wall cell of the mclab map
FREE = (10.0, 3.0)            # open water
JSON_HDR = {"content-type": "application/json"}
CORE = ("seq", "scenario", "mode", "paused", "stopped", "speed", "goal", "waypoints",
        "obstacles", "message", "dw", "backend")


def strict_json(text: str):
    """json.loads that fails on NaN / Infinity tokens."""
    def bad(tok):
        raise AssertionError(f"non-finite number {tok} in a response")
    return json.loads(text, parse_constant=bad)


@pytest.fixture
def idle():
    rt = ConsoleRuntime("open-water", speed=0)
    with TestClient(create_app(rt)) as c:
        yield rt, c
    rt.shutdown()


@pytest.fixture
def live():
    from _helpers import live_api_client

    yield from live_api_client()


def core(c) -> dict:
    """The state fields a command could change (and ``seq`` while the loop is not running:
    then a snapshot is only published when a command succeeds)."""
    s = strict_json(c.get("/api/state").text)
    running = c.app.state.runtime.running
    if running and s["message"].startswith("SAFETY STOP"):
        # the safety layer's own line comes and goes with the loop (a loaded machine can make
        # the watchdog trip and recover meanwhile): not something a refused command changed
        s["message"] = ""
    return {k: s[k] for k in CORE if not (running and k == "seq")}


def refused(c, method: str, path: str, *, status=422, **kw) -> str:
    """Send a bad request; assert the status, a reason, and that nothing changed."""
    before = core(c)
    r = c.request(method, path, **kw)
    assert r.status_code == status, (path, kw, r.status_code, r.text)
    detail = strict_json(r.text)["detail"]
    assert isinstance(detail, str) and detail
    assert core(c) == before
    return detail


# ------------------------------------------------------------------------------ pages, state
def test_landing_health_docs(idle):
    rt, c = idle
    r = c.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert 'href="/docs"' in r.text
    assert c.get("/healthz").json() == {"ok": True}
    assert c.get("/docs").status_code == 200
    paths = c.get("/openapi.json").json()["paths"]
    for p in ("/api/state", "/api/goal", "/api/mission", "/api/obstacles", "/api/obstacles/{oid}",
              "/api/scenario", "/api/backend", "/api/stop", "/api/resume", "/api/pause",
              "/api/speed", "/api/reset", "/api/map", "/api/config/dw"):
        assert p in paths, p
    assert "multipart/form-data" in paths["/api/map"]["put"]["requestBody"]["content"]
    with TestClient(create_app(rt, landing_html="<h1>console</h1>")) as c2:
        assert c2.get("/").text == "<h1>console</h1>"
    with TestClient(create_app(rt, viewer_url="http://localhost:8080")) as c3:
        assert "http://localhost:8080" in c3.get("/").text
        assert c3.get("/api/info").json()["viewer_url"] == "http://localhost:8080"


def test_state_shape(idle):
    rt, c = idle
    s = strict_json(c.get("/api/state").text)
    StateOut.model_validate(s)
    assert s["scenario"] == "open-water" and s["backend"] == "sim"
    assert s["pose"] is None and s["mode"] == "waiting"
    assert s["goal"] == {"x": 20.0, "y": 3.2} and s["waypoints"] == [[20.0, 3.2]]
    assert set(s["loop_ms"]) == {"p50", "p99"}
    assert s["dw"]["w_v"] + s["dw"]["w_t"] == pytest.approx(1.0)
    assert s["events"] and set(s["events"][0]) == {"t", "kind", "message"}


def test_state_never_emits_nan(idle):
    import dataclasses

    rt, c = idle
    s0 = rt.snapshot()
    bad = dataclasses.replace(
        s0, t=math.inf, pose=np.array([math.nan, 1.0, -math.inf]), cross_track_m=math.nan,
        path=np.array([[1.0, math.nan], [2.0, 3.123456789]]), lookahead=np.array([math.inf, 0.0]),
        velocity=np.array([math.nan, 0.0]), health={**s0.health, "x": math.nan})
    rt.snapshot = lambda: bad  # type: ignore[method-assign]
    s = strict_json(c.get("/api/state").text)
    assert s["t"] is None and s["pose"] == {"x": None, "y": 1.0, "psi": None}
    assert s["cross_track_m"] is None and s["path"] == [[1.0, None], [2.0, 3.1235]]
    assert s["lookahead"] == {"x": None, "y": 0.0} and s["health"]["x"] is None
    with c.websocket_connect("/api/telemetry") as ws:
        assert strict_json(ws.receive_text())["t"] is None


def test_state_of_a_running_loop(live):
    rt, c = live
    rt.wait_for(lambda s: s.pose is not None and len(s.path) > 0 and s.t > 1.0, timeout=30)
    s = strict_json(c.get("/api/state").text)
    StateOut.model_validate(s)
    assert s["mode"] == "following" and s["path"] and s["t"] > 0
    assert set(s["pose"]) == {"x", "y", "psi"} and s["lookahead"] is not None
    assert all(len(str(v)) < 12 for v in s["path"][0])  # rounded


# ------------------------------------------------------------------------------ goal, mission
def test_goal(idle):
    rt, c = idle
    r = c.post("/api/goal", json={"x": 12, "y": 2.5})
    assert r.status_code == 200 and r.json()["goal"] == {"x": 12.0, "y": 2.5}
    seq = r.json()["seq"]
    assert isinstance(seq, int) and seq > 0
    # a script waits on the sequence number, not on a time
    assert rt.wait_applied(seq, timeout_s=10.0) == "applied"
    assert c.get("/api/state").json()["seq"] >= seq
    assert core(c)["goal"] == {"x": 12.0, "y": 2.5}


@pytest.mark.parametrize("body", [
    '{"x": NaN, "y": 1}', '{"x": 1, "y": Infinity}', '{"x": -Infinity, "y": 1}',
    '{"x": 1e999, "y": 1}', '{"x": 1e308, "y": 1}', '{"x": -1e300, "y": 3}',
    '{"x": "10", "y": 3}', '{"x": true, "y": 3}', '{"x": null, "y": 3}', '{"x": 10}',
    '{"x": 10, "y": 3, "z": 1}', '[10, 3]', '{"x": [10], "y": 3}', "not json", "",
    '{"x": 100, "y": 100}', '{"x": 10, "y": 20}', '{"x": 10.0, "y": -0.05}',
    '{"x": ' + "9" * 400 + ', "y": 3}',
])
def test_goal_refused(idle, body):
    rt, c = idle
    detail = refused(c, "POST", "/api/goal", content=body, headers=JSON_HDR)
    if body == '{"x": 10.0, "y": -0.05}':
        assert "inside an obstacle" in detail
    if body == '{"x": 100, "y": 100}':
        assert "outside the map" in detail


def test_goal_integer_with_too_many_digits(idle):
    rt, c = idle
    refused(c, "POST", "/api/goal", content='{"x": ' + "9" * 5000 + ', "y": 3}',
            headers=JSON_HDR, status=400)


def test_goal_inside_an_obstacle(idle):
    rt, c = idle
    oid = c.post("/api/obstacles", json={"kind": "box", "center": [8, 2], "size": [1, 1]}).json()["id"]
    assert "inside obstacle" in refused(c, "POST", "/api/goal", json={"x": 8.1, "y": 2.1})
    assert "inside an obstacle" in refused(c, "POST", "/api/goal", json={"x": WALL[0], "y": WALL[1]})
    assert c.delete(f"/api/obstacles/{oid}").status_code == 204
    assert c.post("/api/goal", json={"x": 8.1, "y": 2.1}).status_code == 200


def test_mission(idle):
    rt, c = idle
    wps = [[5, 3], [8, 1.5], [12, 4]]
    r = c.post("/api/mission", json={"waypoints": wps, "speed_mps": 0.3})
    assert r.status_code == 200 and r.json()["waypoints"] == [[5.0, 3.0], [8.0, 1.5], [12.0, 4.0]]
    s = core(c)
    assert s["waypoints"] == r.json()["waypoints"] and s["goal"] == {"x": 12.0, "y": 4.0}
    assert rt.config.los.speed_mps == pytest.approx(0.3)
    assert c.post("/api/mission", json={"waypoints": [[6, 3]] * 100}).status_code == 200


@pytest.mark.parametrize("body", [
    {"waypoints": []}, {"waypoints": [[5, 3]] * 101}, {"waypoints": [[5, 3, 0]]},
    {"waypoints": [[5]]}, {"waypoints": [[5, 3], [100, 3]]}, {"waypoints": [[5, 3], list(WALL)]},
    {"waypoints": [[5, 3]], "speed_mps": 5.0}, {"waypoints": [[5, 3]], "speed_mps": 0},
    {"waypoints": [[5, 3]], "speed_mps": "fast"}, {"waypoints": "5,3"}, {"waypoints": [5, 3]},
    {"waypoints": [[5, 3]], "speed": 0.2}, {},
])
def test_mission_refused(idle, body):
    rt, c = idle
    refused(c, "POST", "/api/mission", json=body)


@pytest.mark.parametrize("body", [
    '{"waypoints": [[5, NaN]]}', '{"waypoints": [[5, 3]], "speed_mps": Infinity}',
    '{"waypoints": [[1e400, 3]]}',
])
def test_mission_refused_non_finite(idle, body):
    rt, c = idle
    refused(c, "POST", "/api/mission", content=body, headers=JSON_HDR)


def test_giant_arrays_and_bodies(idle):
    rt, c = idle
    refused(c, "POST", "/api/mission", json={"waypoints": [[5.0, 3.0]] * 5000})
    big = json.dumps({"waypoints": [[5.123456, 3.123456]] * 100_000})
    assert len(big) > JSON_BODY_LIMIT
    assert "too large" in refused(c, "POST", "/api/mission", content=big, headers=JSON_HDR,
                                  status=413)

    def chunks():  # no Content-Length: counted while streaming
        for _ in range(40):
            yield b" " * 65536

    assert "too large" in refused(c, "POST", "/api/goal", content=chunks(), headers=JSON_HDR,
                                  status=413)


# ------------------------------------------------------------------------------ obstacles
def test_obstacles_crud(idle):
    rt, c = idle
    assert c.get("/api/obstacles").json() == []
    r = c.post("/api/obstacles", json={"kind": "box", "center": [8, 2], "size": [0.8, 0.4],
                                       "heading_rad": 0.5, "name": "raft"})
    assert r.status_code == 201
    a = r.json()["id"]
    b = c.post("/api/obstacles", json={"kind": "circle", "center": [12, 4], "radius": 0.4,
                                       "velocity": [0, -0.1], "virtual": False}).json()["id"]
    assert a != b
    lst = c.get("/api/obstacles").json()
    assert [o["id"] for o in lst] == [a, b]
    o = c.get(f"/api/obstacles/{a}").json()
    assert o["kind"] == "box" and o["center"] == [8.0, 2.0] and o["virtual"] is True
    assert o["name"] == "raft" and o["source"] == "operator" and len(o["polygon"]) == 4
    o = c.get(f"/api/obstacles/{b}").json()
    assert o["radius"] == 0.4 and o["virtual"] is False and o["velocity"] == [0.0, -0.1]
    assert core(c)["obstacles"] == lst
    assert c.delete(f"/api/obstacles/{a}").status_code == 204
    assert [o["id"] for o in c.get("/api/obstacles").json()] == [b]
    assert "no obstacle" in refused(c, "DELETE", f"/api/obstacles/{a}", status=404)
    assert "no obstacle" in refused(c, "GET", f"/api/obstacles/{a}", status=404)
    refused(c, "DELETE", "/api/obstacles/999999999999999999999", status=404)
    refused(c, "GET", "/api/obstacles/abc")
    refused(c, "DELETE", "/api/obstacles/1.5")


@pytest.mark.parametrize("body", [
    {"kind": "polygon", "center": [8, 2]}, {"center": [8, 2]}, {"kind": "box"},
    {"kind": "box", "center": [80, 2]}, {"kind": "box", "center": [8]},
    {"kind": "box", "center": [8, 2], "size": [-1, 1]}, {"kind": "box", "center": [8, 2], "size": [50, 1]},
    {"kind": "circle", "center": [8, 2], "radius": 0}, {"kind": "circle", "center": [8, 2], "radius": 1e9},
    {"kind": "box", "center": [8, 2], "velocity": [5, 0]}, {"kind": "box", "center": [8, 2], "virtual": "yes"},
    {"kind": "box", "center": [8, 2], "name": "x" * 65}, {"kind": "box", "center": [8, 2], "colour": "red"},
    {"kind": "box", "center": ["8", 2]},
])
def test_obstacle_refused(idle, body):
    rt, c = idle
    refused(c, "POST", "/api/obstacles", json=body)


def test_obstacle_refused_non_finite(idle):
    rt, c = idle
    for body in ('{"kind": "box", "center": [NaN, 2]}',
                 '{"kind": "circle", "center": [8, 2], "radius": Infinity}',
                 '{"kind": "box", "center": [8, 2], "heading_rad": NaN}'):
        refused(c, "POST", "/api/obstacles", content=body, headers=JSON_HDR)


def test_obstacles_in_a_running_loop(live):
    rt, c = live
    oid = c.post("/api/obstacles", json={"kind": "box", "center": [15, 3], "size": [1, 1]}).json()["id"]
    rt.wait_for(lambda s: any(o.id == oid for o in s.obstacles), timeout=30)
    assert c.get(f"/api/obstacles/{oid}").status_code == 200
    assert c.delete(f"/api/obstacles/{oid}").status_code == 204
    rt.wait_for(lambda s: not s.obstacles, timeout=30)
    assert c.get(f"/api/obstacles/{oid}").status_code == 404


# ------------------------------------------------------------------------------ scenario, backend
def test_scenario(idle):
    rt, c = idle
    names = c.get("/api/scenarios").json()["scenarios"]
    assert "open-water" in names and "thesis-7.3-static" in names
    r = c.post("/api/scenario", json={"name": "thesis-7.3-static"})
    assert r.status_code == 200 and r.json() == {"scenario": "thesis-7.3-static"}
    assert core(c)["scenario"] == "thesis-7.3-static"


@pytest.mark.parametrize("name", [
    "../sim/scenarios/open-water", "sim/scenarios/open-water.toml", "open-water.toml",
    "OPEN-WATER.TOML", "..", "a\\b", "/etc/passwd", "nonexistent", "README.md", "pyproject.toml",
    "", "x" * 200,
])
def test_scenario_refused(idle, name):
    rt, c = idle
    refused(c, "POST", "/api/scenario", json={"name": name})


def test_scenario_refused_types(idle):
    rt, c = idle
    for body in ({"name": 1}, {"name": None}, {}, {"name": "open-water", "file": "x"}):
        refused(c, "POST", "/api/scenario", json=body)


def test_backend(idle):
    rt, c = idle
    assert c.post("/api/backend", json={"backend": "sim"}).json() == {"backend": "sim"}
    assert "hardware" in refused(c, "POST", "/api/backend", json={"backend": "hardware"}, status=409)
    for body in ({"backend": "tcp"}, {"backend": 1}, {}):
        refused(c, "POST", "/api/backend", json=body)


# ------------------------------------------------------------------------------ run control
def test_stop_resume_pause_speed_reset(idle):
    rt, c = idle
    assert c.post("/api/stop").json() == {"stopped": True}
    assert core(c)["stopped"] is True and "STOP" in core(c)["message"]
    assert c.post("/api/resume").json() == {"stopped": False}
    assert core(c)["stopped"] is False
    assert c.post("/api/pause", json={"paused": True}).json() == {"paused": True}
    assert core(c)["paused"] is True
    assert c.post("/api/pause", json={"paused": False}).json() == {"paused": False}
    assert c.post("/api/speed", json={"factor": 2}).json() == {"speed": 2.0}
    assert core(c)["speed"] == 2.0
    c.post("/api/obstacles", json={"kind": "box", "center": [8, 2]})
    c.post("/api/goal", json={"x": 6, "y": 2})
    r = c.post("/api/reset")
    assert r.status_code == 200 and r.json() == {"reset": True, "scenario": "open-water"}
    s = core(c)
    assert s["obstacles"] == [] and s["goal"] == {"x": 20.0, "y": 3.2}


@pytest.mark.parametrize("path,body", [
    ("/api/pause", {"paused": "yes"}), ("/api/pause", {"paused": 1}), ("/api/pause", {}),
    ("/api/speed", {"factor": -1}), ("/api/speed", {"factor": 100}), ("/api/speed", {"factor": 0.05}),
    ("/api/speed", {"factor": "fast"}), ("/api/speed", {"factor": True}), ("/api/speed", {}),
])
def test_run_control_refused(idle, path, body):
    rt, c = idle
    refused(c, "POST", path, json=body)


def test_speed_refused_non_finite(idle):
    rt, c = idle
    for tok in ("NaN", "Infinity", "-Infinity", "1e999"):
        refused(c, "POST", "/api/speed", content='{"factor": %s}' % tok, headers=JSON_HDR)


# ------------------------------------------------------------------------------ map
def test_map_png(idle):
    from PIL import Image

    rt, c = idle
    r = c.get("/api/map")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    img = np.asarray(Image.open(io.BytesIO(r.content)).convert("RGB"))
    m = rt.snapshot().map
    nx, ny = m.shape
    assert img.shape == (ny, nx, 3)

    def px(x, y):
        ix, iy = (np.floor((np.array([x, y]) - m.origin) / m.resolution)).astype(int)
        return tuple(img[ny - 1 - iy, ix])

    assert px(*WALL) == (0, 0, 0)                    # occupied: black
    assert px(*FREE) == (255, 255, 255)              # free: white
    assert px(10.0, 0.15) == (255, 185, 185)         # within the 0.4 m inflation: light red
    assert px(10.0, -5.0) == (205, 205, 205)         # unexplored: grey
    assert px(24.0, 3.0) == (255, 255, 255) and px(24.55, 3.0) == (0, 0, 0)  # far wall in x
    big = c.get("/api/map?scale=2")
    assert Image.open(io.BytesIO(big.content)).size == (2 * nx, 2 * ny)
    for q in ("format=jpg", "scale=0", "scale=100", "layer=sensor"):
        refused(c, "GET", f"/api/map?{q}")


def test_map_rgb_legend(idle):
    import dataclasses

    rt, c = idle
    m = rt.snapshot().map
    sensor = m.sensor.copy()
    virtual = m.virtual.copy()
    sensor[150, 120] = 100
    virtual[160, 120] = True
    m2 = dataclasses.replace(m, sensor=sensor, virtual=virtual, _cache={})
    img = map_rgb(m2)
    ny = m.shape[1]
    assert tuple(img[ny - 1 - 120, 150]) == (30, 90, 255)   # sensor hit: blue
    assert tuple(img[ny - 1 - 120, 160]) == (255, 0, 255)   # virtual obstacle: magenta


def test_map_yaml_pgm_roundtrip(idle, tmp_path):
    rt, c = idle
    y = c.get("/api/map?format=yaml")
    p = c.get("/api/map?format=pgm")
    assert y.status_code == p.status_code == 200
    assert "image: map.pgm" in y.text and p.content.startswith(b"P5")
    (tmp_path / "map.yaml").write_bytes(y.content)
    (tmp_path / "map.pgm").write_bytes(p.content)
    g = OccupancyGrid.load(tmp_path / "map.yaml")
    ref = mclab()
    assert g.shape == ref.shape and g.origin == pytest.approx(ref.origin)
    assert np.array_equal(g.data, ref.data)


def _ros_pair(grid: OccupancyGrid, tmp_path: Path, name: str = "lab") -> tuple[bytes, bytes]:
    yml, pgm = grid.save(tmp_path / name)
    return yml.read_bytes(), pgm.read_bytes()


def _upload(c, yaml_bytes, pgm_bytes, yaml_name="lab.yaml", pgm_name="lab.pgm"):
    files = {}
    if yaml_bytes is not None:
        files["yaml"] = (yaml_name, yaml_bytes, "application/x-yaml")
    if pgm_bytes is not None:
        files["pgm"] = (pgm_name, pgm_bytes, "image/x-portable-graymap")
    return c.put("/api/map", files=files)


def _block_map() -> OccupancyGrid:
    d = np.zeros((120, 80), dtype=np.int8)
    d[60:70, 30:50] = 100
    d[:, :5] = -1
    return OccupancyGrid(d, 0.1, (-1.0, -2.0))


def test_map_upload_live(live, tmp_path):
    rt, c = live
    rt.wait_for(lambda s: s.map.version > 0, timeout=30)
    y, p = _ros_pair(_block_map(), tmp_path)
    r = _upload(c, y, p)
    assert r.status_code == 200, r.text
    assert r.json() == {"shape": [120, 80], "resolution": 0.1, "origin": [-1.0, -2.0]}
    rt.wait_for(lambda s: s.map.shape == (120, 80), timeout=30)
    assert np.array_equal(rt.snapshot().map.prior, _block_map().data)
    assert c.get("/api/map").status_code == 200
    # the goal check uses the new map
    assert "inside an obstacle" in refused(c, "POST", "/api/goal", json={"x": 5.45, "y": 1.45})


def test_map_upload_idle(idle, tmp_path):
    rt, c = idle
    y, p = _ros_pair(_block_map(), tmp_path)
    assert _upload(c, y, p).status_code == 200
    assert rt.snapshot().map.shape == (120, 80)
    assert np.array_equal(rt.snapshot().map.prior, _block_map().data)


def test_map_upload_twice_without_a_scan(idle, tmp_path):
    rt, c = idle
    y, p = _ros_pair(_block_map(), tmp_path)
    assert _upload(c, y, p).status_code == 200
    y, p = _ros_pair(empty(), tmp_path, "empty")
    assert _upload(c, y, p, "empty.yaml", "empty.pgm").status_code == 200
    assert rt.snapshot().map.shape == (256, 256)


def test_map_upload_refused(idle, tmp_path):
    rt, c = idle
    png_before = c.get("/api/map").content
    y, p = _ros_pair(empty(), tmp_path)

    def bad(yb, pb, status=422, **kw):
        d = refused(c, "PUT", "/api/map", status=status,
                    files={k: v for k, v in (("yaml", (kw.get("yn", "lab.yaml"), yb)),
                                             ("pgm", (kw.get("pn", "lab.pgm"), pb)))
                           if v[1] is not None})
        assert "/tmp" not in d and str(tmp_path) not in d
        return d

    assert "missing" in bad(y, None)
    assert "missing" in bad(None, p)
    assert "path" in bad(y.replace(b"image: lab.pgm", b"image: /etc/passwd"), p)
    assert "path" in bad(y.replace(b"image: lab.pgm", b"image: ../lab.pgm"), p)
    assert "path" in bad(y.replace(b"image: lab.pgm", b"image: sub/lab.pgm"), p)
    assert "other.pgm" in bad(y, p, pn="other.pgm")
    assert "image" in bad(y.replace(b"image: lab.pgm\n", b""), p)
    assert "PGM" in bad(y, b"GIF89a not a pgm")
    assert "truncated" in bad(y, p[:-100])
    assert "resolution" in bad(y.replace(b"resolution: 0.1", b"resolution: abc"), p)
    assert "resolution" in bad(y.replace(b"resolution: 0.1", b"resolution: -1"), p)
    assert "UTF-8" in bad(b"\xff\xfe\x00bad", p)
    # not multipart at all
    refused(c, "PUT", "/api/map", json={"yaml": "x"}, status=415)
    refused(c, "PUT", "/api/map", content=b"--x\r\nbroken", status=422,
            headers={"content-type": "multipart/form-data; boundary=x"})
    # too large: a 3000 x 3000 PGM is 9 MB
    huge = b"P5\n3000 3000\n255\n" + b"\xfe" * (3000 * 3000)
    assert "too large" in bad(y, huge, status=413)
    assert c.get("/api/map").content == png_before


def test_an_uploaded_map_is_its_bytes_never_a_server_path(idle, tmp_path, monkeypatch):
    """Issue 17 item 4: the upload check read the first ``image:`` line and the loader the
    last, so ``image: lab.pgm`` then ``image: /etc/hostname`` loaded a server file. A key
    given twice is refused, and the map is built from the uploaded bytes: the test makes
    every file read fail, and a good upload still loads while a bad one reads nothing."""
    import builtins

    rt, c = idle
    y, p = _ros_pair(empty(), tmp_path)
    png_before = c.get("/api/map").content
    twice = y.replace(b"image: lab.pgm\n", b"image: lab.pgm\nimage: /etc/hostname\n")
    r = c.put("/api/map", files={"yaml": ("lab.yaml", twice), "pgm": ("lab.pgm", p)})
    assert r.status_code == 422 and "given twice" in r.json()["detail"], r.text
    assert c.get("/api/map").content == png_before
    reads: list[str] = []
    real_open = builtins.open

    def no_files(file, *a, **kw):
        reads.append(str(file))
        raise PermissionError(f"the upload must not read {file}")

    monkeypatch.setattr(builtins, "open", no_files)
    monkeypatch.setattr(Path, "read_bytes", lambda self: no_files(self))
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **kw: no_files(self))
    try:
        r = _upload(c, y, p)
    finally:
        monkeypatch.setattr(builtins, "open", real_open)
    assert r.status_code == 200, r.text
    assert reads == [], reads


# ------------------------------------------------------------------------------ DW config
def test_dw_config(idle):
    rt, c = idle
    d = c.get("/api/config/dw").json()
    assert d["preset"] == "simulations" and d["w_v"] == 0.8 and d["accel_steps"] == 11
    r = c.patch("/api/config/dw", json={"alpha": 0.3, "accel_steps": 9})
    assert r.status_code == 200 and r.json()["alpha"] == 0.3 and r.json()["accel_steps"] == 9
    assert c.get("/api/config/dw").json()["alpha"] == 0.3
    assert core(c)["dw"]["alpha"] == 0.3
    r = c.patch("/api/config/dw", json={"preset": "experiments"})
    assert r.json()["preset"] == "experiments" and r.json()["w_v"] == 0.15
    assert c.patch("/api/config/dw", json={"w_v": 0.6, "w_t": 0.4}).json()["w_t"] == 0.4


@pytest.mark.parametrize("body", [
    {"bogus": 1}, {"alpha": "0.3"}, {"alpha": None}, {"w_v": 0.5}, {"accel_steps": 2.5},
    {"accel_steps": 1}, {"enabled": "no"}, {"beta1": 1.0}, {"preset": "fast"}, {"step_s": 5},
    [1, 2],
])
def test_dw_config_refused(idle, body):
    rt, c = idle
    before = c.get("/api/config/dw").json()
    refused(c, "PATCH", "/api/config/dw", json=body)
    assert c.get("/api/config/dw").json() == before


@pytest.mark.parametrize("body, needle", [
    ({"extension_s": 200000}, "dw.extension_s: must be <= 10 (allowed range [0, 10]), got 200000"),
    ({"alpha": -5}, "dw.alpha: must be >= 0"),
    ({"gamma": -5}, "dw.gamma: must be >= 0"),
    ({"beta1": 1e12}, "dw.beta1: must be <= 10000"),
    ({"colregs_weight": 1e12}, "dw.colregs_weight: must be <= 10000"),
    ({"w_v": -5, "w_t": 6}, "dw.w_v: must be >= 0"),
    ({"accel_steps": 2}, "dw.accel_steps: must be >= 3 (allowed range [3, 41])"),
    ({"edge_candidates": 10**6}, "dw.edge_candidates: must be <= 64"),
    ({"step_s": 0.01, "const_phase_s": 10.0, "extension_s": 10.0},
     "dw.extension_s: (accel_phase_s + const_phase_s + extension_s) / step_s must be <= 1000"),
    ({"preset": "experiments", "extension_s": 1e9}, "dw.extension_s"),
])
def test_dw_config_out_of_bounds_names_the_field(idle, body, needle):
    rt, c = idle
    before = c.get("/api/config/dw").json()
    detail = refused(c, "PATCH", "/api/config/dw", json=body)
    assert needle in detail, detail
    assert c.get("/api/config/dw").json() == before and rt.dw_config() == rt.config.dw


def test_dw_config_refused_non_finite(idle):
    rt, c = idle
    refused(c, "PATCH", "/api/config/dw", content='{"gamma": NaN}', headers=JSON_HDR)
    refused(c, "PATCH", "/api/config/dw", content='{"gamma": 1e999}', headers=JSON_HDR)


# ------------------------------------------------------------------------------ telemetry
def _count(ws, seconds: float) -> list[dict]:
    out = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        out.append(strict_json(ws.receive_text()))
    return out


def test_telemetry_rate(live):
    rt, c = live
    keys = set(strict_json(c.get("/api/state").text))
    with c.websocket_connect("/api/telemetry") as ws:
        msgs = _count(ws, 1.0)
    assert 7 <= len(msgs) <= 14, len(msgs)
    assert set(msgs[-1]) == keys
    assert msgs[-1]["seq"] > msgs[0]["seq"] and msgs[-1]["t"] > msgs[0]["t"]
    with c.websocket_connect("/api/telemetry?hz=4") as ws:
        msgs = _count(ws, 1.0)
    assert 3 <= len(msgs) <= 6, len(msgs)
    # the server is still fine after clients went away
    assert c.get("/healthz").json() == {"ok": True}


@pytest.mark.parametrize("hz", ["0", "21", "abc", "nan", "inf", "-5"])
def test_telemetry_bad_rate(idle, hz):
    from starlette.websockets import WebSocketDisconnect

    rt, c = idle
    with c.websocket_connect(f"/api/telemetry?hz={hz}") as ws:
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_text()
    assert e.value.code == 1008


def test_loop_keeps_its_rate_with_a_slow_client():
    rt = ConsoleRuntime("open-water", speed=1.0)
    rt.start()
    try:
        with TestClient(create_app(rt)) as c:
            rt.wait_for(lambda s: s.pose is not None, timeout=30)
            with c.websocket_connect("/api/telemetry?hz=20") as ws:
                s0, w0 = rt.snapshot(), time.monotonic()
                for _ in range(2):
                    ws.receive_text()
                    time.sleep(1.0)
                s1, w1 = rt.snapshot(), time.monotonic()
        wall = w1 - w0
        assert wall >= 2.0
        assert s1.t - s0.t >= 0.8 * wall, (s1.t - s0.t, wall)
        assert s1.t - s0.t <= 1.2 * wall + 0.3
        assert s1.loop_ms["p99"] < 100.0, s1.loop_ms
        assert rt.error is None
    finally:
        rt.shutdown()


def test_stream_skips_snapshots_for_a_slow_client():
    """Latest-value semantics: a client whose send takes 0.25 s gets at most one message per
    send time, each the value current when it was sent, none queued. Checked on what was
    sent against the producer's value at the end of the previous send, not on wall-clock
    rates, so a loaded machine (slower sleeps) cannot fail it."""
    state = {"v": 0}

    class SlowSocket:
        def __init__(self):
            self.sent: list[tuple[int, int, int]] = []  # (value, state at start, at end)
            self._closed = asyncio.Event()

        async def send_text(self, text):
            start = state["v"]
            await asyncio.sleep(0.25)
            self.sent.append((int(text), start, state["v"]))

        async def receive(self):
            await self._closed.wait()
            return {"type": "websocket.disconnect", "code": 1000}

    async def main():
        ws = SlowSocket()
        loop = asyncio.get_running_loop()

        async def producer():  # a snapshot every 10 ms
            while True:
                state["v"] += 1
                await asyncio.sleep(0.01)

        prod = asyncio.ensure_future(producer())
        t0 = loop.time()
        task = asyncio.ensure_future(stream_telemetry(ws, lambda: str(state["v"]), 10.0))
        while len(ws.sent) < 4:
            await asyncio.sleep(0.05)
        elapsed = loop.time() - t0
        ws._closed.set()
        await asyncio.wait_for(task, 30.0)  # ends cleanly on disconnect
        prod.cancel()
        return ws.sent, elapsed

    sent, elapsed = asyncio.run(main())
    assert len(sent) <= elapsed / 0.25 + 1, (len(sent), elapsed)  # no burst of queued sends
    for value, start, _ in sent:
        assert value == start, sent  # built when it was sent, not earlier
    for (_, _, end_prev), (value, _, _) in zip(sent, sent[1:]):
        assert value >= end_prev, sent  # the newest value after a slow send: nothing queued
    vals = [v for v, _, _ in sent]
    assert all(b > a for a, b in zip(vals, vals[1:])) and vals[-1] - vals[0] > len(vals), vals


def test_telemetry_pull_mode_gets_the_latest_state():
    """A client that reads once a second in pull mode always gets a fresh state."""
    rt = ConsoleRuntime("open-water", speed=1.0)
    rt.start()
    try:
        with TestClient(create_app(rt)) as c:
            with c.websocket_connect("/api/telemetry?pull=1") as ws:
                ages = []
                for _ in range(3):
                    ws.send_text("next")
                    msg = strict_json(ws.receive_text())
                    ages.append(rt.snapshot().t - msg["t"])
                    time.sleep(0.6)
    finally:
        rt.shutdown()
    assert max(ages) <= 0.45, ages  # at most ~2 guidance ticks old: not queued while asleep

