"""Who may drive the boat (docs/security.md): the token, read_open, Origin checks, the viewer's
per-client unlock, and the bind-address rule of ``usv-console serve``.

The REST tests use an *unstarted* runtime: a snapshot is only published when a command
succeeds, so "a refused request changed nothing" is checked exactly (same snapshot object).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import httpx
import numpy as np
import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.routing import APIRoute
    from fastapi.testclient import TestClient
    from starlette.testclient import WebSocketDenialResponse
    from starlette.websockets import WebSocketDisconnect

from _helpers import free_port as _free_port

from console.api.app import create_app, map_ros_files
from console.api.auth import (
    MIN_TOKEN_CHARS,
    OPEN_COMMANDS,
    SAFE_METHODS,
    TOKEN_ENV,
    AuthConfigError,
    AuthPolicy,
    bearer_token,
    decide_auth,
    is_loopback,
)
from console.config import Config, ConfigError, ServerConfig, config_from_dict
from console.live.runtime import ConsoleRuntime

TOKEN = "correct-horse-battery-staple-42"
ROOT = Path(__file__).resolve().parents[1]
FREE = (10.0, 3.0)  # open water in the scenario's map
OBSTACLE_AT = (12.0, 3.0)


def auth_hdr(token: str = TOKEN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def command_routes(app) -> list[tuple[str, str]]:
    """Every (method, path) of the app that can change something: all but GET/HEAD/OPTIONS."""
    out = set()
    for r in app.routes:
        if isinstance(r, APIRoute):
            out |= {(m, r.path) for m in r.methods - SAFE_METHODS}
    return sorted(out)


def read_routes(app) -> list[str]:
    return sorted(r.path for r in app.routes
                  if isinstance(r, APIRoute) and "GET" in r.methods and r.path.startswith("/api/"))


# The routes as the app declares them (create_app only stores the runtime): a new command
# route becomes a new test case here, which fails until it has an example in EXAMPLES.
COMMANDS = command_routes(create_app(None))  # type: ignore[arg-type]
READS = read_routes(create_app(None))  # type: ignore[arg-type]


def _map_upload(rt: ConsoleRuntime) -> dict:
    yml, pgm = map_ros_files(rt.snapshot().map, "prior")
    return {"files": {"yaml": ("map.yaml", yml, "application/x-yaml"),
                      "pgm": ("map.pgm", pgm, "image/x-portable-graymap")}}


EXAMPLES = {
    ("POST", "/api/goal"): lambda rt: {"json": {"x": FREE[0], "y": FREE[1]}},
    ("POST", "/api/mission"): lambda rt: {"json": {"waypoints": [list(FREE), [12.0, 4.0]]}},
    ("POST", "/api/mission/control"): lambda rt: {"json": {"action": "abort"}},
    ("POST", "/api/teleop"): lambda rt: {"json": {"velocity": [0.0, 0.0]}},
    ("POST", "/api/obstacles"): lambda rt: {"json": {"kind": "box", "center": [14.0, 3.0]}},
    ("DELETE", "/api/obstacles/{oid}"): lambda rt: {},
    ("POST", "/api/scenario"): lambda rt: {"json": {"name": "known-static"}},
    ("POST", "/api/backend"): lambda rt: {"json": {"backend": "sim"}},
    ("POST", "/api/stop"): lambda rt: {},
    ("POST", "/api/resume"): lambda rt: {},
    ("POST", "/api/pause"): lambda rt: {"json": {"paused": True}},
    ("POST", "/api/speed"): lambda rt: {"json": {"factor": 2.0}},
    ("POST", "/api/reset"): lambda rt: {},
    ("POST", "/api/seek"): lambda rt: {"json": {"t": 0.0}},
    ("POST", "/api/recording"): lambda rt: {"json": {"on": True}},
    ("PUT", "/api/map"): _map_upload,
    ("PATCH", "/api/config/dw"): lambda rt: {"json": {"alpha": 0.2}},
    ("PUT", "/api/zones"): lambda rt: {"json": {"zones": [
        {"kind": "keep_out", "polygon": [[14.0, 5.0], [15.0, 5.0], [15.0, 6.0]]}]}},
    ("DELETE", "/api/zones"): lambda rt: {},
    ("POST", "/api/survey"): lambda rt: {"json": {"action": "start", "drive": "teleop"}},
}


def _fill(path: str, oid: int, name: str = "none.mcap") -> str:
    return path.replace("{oid}", str(oid)).replace("{name}", name)


@pytest.fixture
def rt(tmp_path):
    r = ConsoleRuntime("open-water", speed=0, recordings=tmp_path / "recordings")
    yield r
    r.shutdown()


def _client(rt, policy: AuthPolicy | None) -> TestClient:
    return TestClient(create_app(rt, auth=policy))


def _state(rt) -> tuple:
    """Everything a command could change: the snapshot object (a new one on every applied
    command), the DW parameters, and the runtime's stop flag."""
    return rt.snapshot(), rt.dw_config(), rt.snapshot().stopped


# ------------------------------------------------------------------------------ commands
def test_every_command_route_has_an_example():
    assert set(COMMANDS) == set(EXAMPLES), (
        "a command route without an example (add it to EXAMPLES) or an example of a route "
        f"that is gone: {sorted(set(COMMANDS) ^ set(EXAMPLES))}")
    # the ones issue #10 names
    for m, p in [("POST", "/api/goal"), ("POST", "/api/mission"), ("POST", "/api/obstacles"),
                 ("POST", "/api/backend"), ("PATCH", "/api/config/dw"), ("PUT", "/api/map"),
                 ("POST", "/api/scenario"), ("POST", "/api/stop"), ("POST", "/api/resume")]:
        assert (m, p) in COMMANDS


GATED = [c for c in COMMANDS if c not in OPEN_COMMANDS]


def test_only_stop_is_open():
    assert OPEN_COMMANDS == {("POST", "/api/stop")}
    assert set(OPEN_COMMANDS) <= set(COMMANDS)


@pytest.mark.parametrize("method,path", GATED, ids=[f"{m} {p}" for m, p in GATED])
@pytest.mark.parametrize("read_open", [True, False])
def test_command_needs_the_token(rt, method, path, read_open):
    assert (method, path) in EXAMPLES, f"no example request for {method} {path}: add one"
    oid = rt.add_obstacle(kind="box", center=OBSTACLE_AT, virtual=True)
    url = _fill(path, oid)
    kw = EXAMPLES[(method, path)](rt)
    with _client(rt, AuthPolicy(token=TOKEN, read_open=read_open)) as c:
        wrong = [{}, auth_hdr("wrong"), auth_hdr(TOKEN[:-1] + "x"), auth_hdr(TOKEN + "x"),
                 {"Authorization": TOKEN}, {"Authorization": f"Basic {TOKEN}"},
                 {"Authorization": "Bearer"}, {"Authorization": "Bearer wrong-\xfcn\xefcode-token".encode("latin-1")}]
        for headers in wrong:
            before = _state(rt)
            r = c.request(method, url, headers=headers, **kw)
            assert r.status_code == 401, (method, url, headers, r.status_code, r.text)
            assert r.headers["www-authenticate"].startswith("Bearer")
            assert isinstance(r.json()["detail"], str) and r.json()["detail"]
            after = _state(rt)
            assert after[0] is before[0] and after[1:] == before[1:], "a refused command changed something"
        # the token in the query string is for the WebSocket only
        before = _state(rt)
        r = c.request(method, url + f"?token={TOKEN}", **kw)
        assert r.status_code == 401 and _state(rt)[0] is before[0]
        # with the token it works
        r = c.request(method, url, headers=auth_hdr(), **kw)
        assert 200 <= r.status_code < 300, (method, url, r.status_code, r.text)


def test_commands_change_state_only_with_token(rt):
    goal0 = rt.snapshot().goal
    assert not np.allclose(goal0, FREE)
    with _client(rt, AuthPolicy(token=TOKEN)) as c:
        assert c.post("/api/goal", json={"x": FREE[0], "y": FREE[1]}).status_code == 401
        np.testing.assert_allclose(rt.snapshot().goal, goal0)
        assert c.post("/api/goal", json={"x": FREE[0], "y": FREE[1]},
                      headers=auth_hdr()).status_code == 200
        np.testing.assert_allclose(rt.snapshot().goal, FREE)
        # the emergency STOP needs no token (it can only stop); resuming does
        assert c.post("/api/stop").json() == {"stopped": True}
        assert rt.snapshot().stopped
        assert c.post("/api/resume").status_code == 401
        assert rt.snapshot().stopped
        assert c.post("/api/resume", headers=auth_hdr()).status_code == 200
        assert c.post("/api/stop", headers=auth_hdr("wrong")).json() == {"stopped": True}
        # ... but not from a foreign web page
        assert c.post("/api/stop", headers={"Origin": "http://evil.example"}).status_code == 403


def test_refused_before_the_body_is_read(rt):
    """A 401 comes before the size limit and the parsing: nothing of the body is looked at."""
    with _client(rt, AuthPolicy(token=TOKEN)) as c:
        r = c.put("/api/map", content=b"x" * (9 << 20),
                  headers={"content-type": "multipart/form-data; boundary=b"})
        assert r.status_code == 401
        r = c.post("/api/goal", content=b"{not json", headers={"content-type": "application/json"})
        assert r.status_code == 401


# ------------------------------------------------------------------------------ reads
@pytest.mark.parametrize("read_open", [True, False])
def test_reads_follow_read_open(rt, read_open):
    oid = rt.add_obstacle(kind="box", center=OBSTACLE_AT, virtual=True)
    rt.start_recording()
    name = rt.stop_recording()["last"]["name"]  # a file for GET /api/recordings/{name}
    assert "/api/state" in READS and "/api/map" in READS
    with _client(rt, AuthPolicy(token=TOKEN, read_open=read_open)) as c:
        for path in READS:
            url = _fill(path, oid, name)
            r = c.get(url)
            if read_open:
                assert r.status_code == 200, (url, r.status_code, r.text)
            else:
                assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
                assert c.get(url, headers=auth_hdr("nope-nope-nope-nope")).status_code == 401
            assert c.get(url, headers=auth_hdr()).status_code == 200
        # never behind the token: liveness, the landing page, the API documentation
        for url in ("/healthz", "/", "/docs", "/openapi.json"):
            assert c.get(url).status_code == 200, url


def test_openapi_declares_the_bearer_token(rt):
    with _client(rt, AuthPolicy(token=TOKEN)) as c:
        schema = c.get("/openapi.json").json()
    assert schema["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    for method, path in COMMANDS:
        assert schema["paths"][path][method.lower()]["security"] == [{"bearer": []}]
    assert "security" not in schema["paths"]["/api/state"]["get"]  # read_open


# ------------------------------------------------------------------------------ no token
def test_loopback_without_token_works_as_before(rt):
    pol = decide_auth("127.0.0.1", env={})
    assert not pol.required
    # as a client of a loopback console: by a loopback name (any other Host is refused)
    with TestClient(create_app(rt, auth=pol), base_url="http://127.0.0.1:8000") as c:
        assert c.post("/api/goal", json={"x": FREE[0], "y": FREE[1]}).status_code == 200
        assert c.post("/api/stop").status_code == 200
        assert c.post("/api/resume").status_code == 200
        assert c.get("/api/state").status_code == 200
        # a token sent anyway is not in the way
        assert c.post("/api/stop", headers=auth_hdr("anything")).status_code == 200
        with c.websocket_connect("ws://127.0.0.1:8000/api/telemetry") as ws:
            assert '"scenario"' in ws.receive_text()


# ------------------------------------------------------------------------------ Origin
def test_cross_origin_commands_refused_even_without_token(rt):
    with _client(rt, AuthPolicy()) as c:
        before = _state(rt)
        for origin in ("http://evil.example", "http://testserver:9999", "null",
                       "https://testserver.evil.example"):
            r = c.post("/api/stop", headers={"Origin": origin})
            assert r.status_code == 403, origin
            assert _state(rt)[0] is before[0]
        assert c.post("/api/stop", headers={"Origin": "http://testserver"}).status_code == 200
    # a token does not make a cross-site request acceptable either
    with _client(rt, AuthPolicy(token=TOKEN)) as c:
        r = c.post("/api/resume", headers={"Origin": "http://evil.example", **auth_hdr()})
        assert r.status_code == 403


def _ws_refused(c, url: str, headers: dict | None = None) -> int:
    """Open a WebSocket that must be refused; the HTTP status of the refusal (1008 -> 403)."""
    try:
        with c.websocket_connect(url, headers=headers or {}) as ws:
            ws.receive_text()
    except WebSocketDenialResponse as e:
        return e.status_code
    except WebSocketDisconnect as e:
        assert e.code == 1008
        return 403
    raise AssertionError(f"{url} {headers}: the WebSocket was accepted")


@pytest.mark.parametrize("policy", [AuthPolicy(), AuthPolicy(token=TOKEN),
                                    AuthPolicy(token=TOKEN, read_open=False)],
                         ids=["no-token", "read-open", "read-closed"])
def test_telemetry_origin(rt, policy):
    tok = {} if policy.read_open else auth_hdr()
    with _client(rt, policy) as c:
        for origin in ("http://evil.example", "http://testserver:8001", "null", "garbage"):
            assert _ws_refused(c, "/api/telemetry", {"Origin": origin, **tok}) == 403
        for headers in ({"Origin": "http://testserver"}, {}):  # same origin; a script
            with c.websocket_connect("/api/telemetry", headers={**headers, **tok}) as ws:
                assert '"seq"' in ws.receive_text()


def test_telemetry_token_when_reads_closed(rt):
    with _client(rt, AuthPolicy(token=TOKEN, read_open=False)) as c:
        assert _ws_refused(c, "/api/telemetry") == 401
        assert _ws_refused(c, "/api/telemetry?token=wrong-wrong-wrong") == 401
        assert _ws_refused(c, "/api/telemetry", auth_hdr("wrong-wrong-wrong")) == 401
        with c.websocket_connect(f"/api/telemetry?token={TOKEN}&hz=5") as ws:
            assert '"seq"' in ws.receive_text()
        with c.websocket_connect("/api/telemetry", headers=auth_hdr()) as ws:
            assert '"seq"' in ws.receive_text()
    with _client(rt, AuthPolicy(token=TOKEN, read_open=True)) as c:
        with c.websocket_connect("/api/telemetry") as ws:
            assert '"seq"' in ws.receive_text()


def test_origin_rules():
    p = AuthPolicy(ports=(8000, 8001))
    assert p.origin_allowed(None, "anything")
    assert p.origin_allowed("http://10.0.0.5:8000", "10.0.0.5:8000")
    assert p.origin_allowed("http://10.0.0.5:8001", "10.0.0.5:8000")  # the viewer's page
    assert p.origin_allowed("http://Boat.local:8000", "boat.local:8000")
    assert not p.origin_allowed("http://10.0.0.5:8002", "10.0.0.5:8000")
    assert not p.origin_allowed("http://10.0.0.6:8000", "10.0.0.5:8000")
    assert not p.origin_allowed("http://10.0.0.5:8000", None)
    assert not p.origin_allowed("file://", "10.0.0.5:8000")
    assert not p.origin_allowed("http://10.0.0.5:notaport", "10.0.0.5:8000")
    assert p.origin_allowed("http://[::1]:8000", "[::1]:8000")
    assert p.origin_allowed("https://h", "h", "https") and p.origin_allowed("http://h", "h")
    # bound to loopback: a page of another name that resolves here (DNS re-binding) is refused
    lo = AuthPolicy(loopback_origins=True, ports=(8000, 8001))
    assert lo.origin_allowed("http://127.0.0.1:8001", "127.0.0.1:8000")
    assert lo.origin_allowed("http://localhost:8000", "localhost:8000")
    assert not lo.origin_allowed("http://rebind.evil.example:8000", "rebind.evil.example:8000")


# ------------------------------------------------------------------------------ deciding
def test_decide_auth():
    assert not decide_auth("127.0.0.1", env={}).required
    assert not decide_auth("localhost", env={}).required
    assert not decide_auth("::1", env={}).required
    for host in ("0.0.0.0", "", "::", "192.168.1.20", "boat.local"):
        p = decide_auth(host, env={})
        assert p.required and p.generated, host
        assert len(p.token) >= 43 and p.token.replace("-", "").replace("_", "").isalnum()
        assert p.check(p.token) and not p.check(p.token[:-1]) and not p.check(None)
    assert decide_auth("0.0.0.0", env={}).token != decide_auth("0.0.0.0", env={}).token
    # a configured token is always required, also on loopback; the environment wins
    p = decide_auth("127.0.0.1", configured=TOKEN, env={})
    assert p.required and not p.generated and p.check(TOKEN)
    p = decide_auth("0.0.0.0", configured=TOKEN, env={TOKEN_ENV: "from-the-environment-1"})
    assert p.check("from-the-environment-1") and not p.check(TOKEN) and not p.generated
    assert decide_auth("0.0.0.0", configured=TOKEN, env={TOKEN_ENV: "  "}).check(TOKEN)
    assert not decide_auth("0.0.0.0", read_open=False, env={}).read_open
    for bad in ("short", "x" * (MIN_TOKEN_CHARS - 1), "has a space in the middle!"):
        with pytest.raises(AuthConfigError):
            decide_auth("127.0.0.1", env={TOKEN_ENV: bad})
    assert TOKEN not in repr(decide_auth("127.0.0.1", configured=TOKEN, env={}))


def test_loopback_and_bearer_parsing():
    for h in ("127.0.0.1", "127.5.0.1", "::1", "[::1]", "localhost", "LOCALHOST", "a.localhost"):
        assert is_loopback(h), h
    for h in ("0.0.0.0", "", "::", "10.0.0.1", "boat.local", "localhost.evil.example", None):
        assert not is_loopback(h), h
    assert bearer_token(f"Bearer {TOKEN}") == TOKEN
    assert bearer_token(f"bearer   {TOKEN} ") == TOKEN
    assert bearer_token(f"Basic {TOKEN}") is None and bearer_token(None) is None
    assert bearer_token("Bearer ") is None


def test_server_config_section():
    cfg = config_from_dict({"server": {"host": "0.0.0.0", "port": 8100, "token": TOKEN,
                                       "read_open": False}})
    assert cfg.server == ServerConfig("0.0.0.0", 8100, TOKEN, False)
    assert TOKEN not in repr(cfg.server)
    assert Config().server.host == "127.0.0.1" and Config().server.token == ""
    for bad in ({"token": "short"}, {"port": 0}, {"host": " "}, {"read_open": "yes"},
                {"tokn": TOKEN}):
        with pytest.raises(ConfigError):
            config_from_dict({"server": bad})


def test_server_auth_precedence():
    from console.apps.server import server_auth

    s = ServerConfig(token=TOKEN, read_open=False)
    assert server_auth("127.0.0.1", s, env={}).check(TOKEN)
    assert not server_auth("127.0.0.1", s, env={}).read_open
    assert server_auth("127.0.0.1", s, env={TOKEN_ENV: "environment-token-01"}).check(
        "environment-token-01")
    assert server_auth("127.0.0.1", s, token="explicit-token-0001",
                       env={TOKEN_ENV: "environment-token-01"}).check("explicit-token-0001")
    assert server_auth("127.0.0.1", s, read_open=True, env={}).read_open
    assert not server_auth("127.0.0.1", ServerConfig(), env={}).required


# ------------------------------------------------------------------------------ the viewer
viser = pytest.importorskip("viser")




def _free_port_pair(host: str = "127.0.0.1") -> int:
    for _ in range(50):
        p = _free_port(host)
        if p >= 65000:
            continue
        with socket.socket() as s2:
            try:
                s2.bind((host, p + 1))
            except OSError:
                continue
        return p
    raise RuntimeError("no free port pair")


class FakeClient:
    """Stands in for a viser ClientHandle: its ``gui`` is the server's (same API)."""

    def __init__(self, server, client_id: int) -> None:
        self.client_id = client_id
        self.gui = server.gui
        self.notes: list[tuple[str, str]] = []

    def add_notification(self, title, body, **kw):
        self.notes.append((title, body))


@pytest.fixture
def viewer():
    from console.web.scene import ConsoleView

    rt = ConsoleRuntime("open-water", speed=0)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    view = ConsoleView(rt, server, auth=AuthPolicy(token=TOKEN))
    view.UNLOCK_RETRY_S = 0.3
    yield rt, server, view
    view.stop()
    server.stop()
    rt.shutdown()


def _ray(xy, z=15.0):
    from console.web import viewframe as vf

    return vf.world_to_view(list(xy), z=z), (0.0, 0.0, -1.0)


def test_viewer_controls_locked_until_unlocked(viewer):
    rt, server, view = viewer
    # no shared controls at all while a token is required
    for key in ("stop", "resume", "click_mode", "scenario", "backend", "dw_preset", "pause"):
        assert key not in view.handles, key
    a, b = FakeClient(server, 1), FakeClient(server, 2)
    view._on_client_connect(a)
    view._on_client_connect(b)
    assert set(view._gates) == {1, 2} and not view._unlocked
    # a click of a locked client (or of nobody) does nothing
    snap0 = rt.snapshot()
    for client in (a, None):
        assert view.handle_click(*_ray(FREE), client=client) is None
        assert rt.snapshot() is snap0
    assert any("locked" in body for _, body in a.notes)
    assert "locked" not in view.message  # not written into everyone's message line
    # nor a click that misses the water (a ray pointing up): issue 17 item 15
    msg0 = view.message
    up = (_ray(FREE)[0], (0.0, 0.0, 1.0))
    assert view.handle_click(*up, client=b) is None
    assert view.message == msg0 and "water plane" not in view.message
    # wrong token, then the right one too soon: refused; after the hold-off: unlocked
    assert not view.try_unlock(a, "wrong-wrong-wrong-wrong")
    assert not view.try_unlock(a, TOKEN)
    assert 1 not in view._unlocked and view.unlock_refusals == 2
    time.sleep(view.UNLOCK_RETRY_S + 0.05)
    assert view.try_unlock(a, f"  {TOKEN} ")
    ctl = view._unlocked[1]
    assert 1 not in view._gates and ("unlocked", "the controls of this viewer work now") in a.notes
    # a's controls work for a
    ctl["click_mode"].value = "set goal"
    np.testing.assert_allclose(view.handle_click(*_ray(FREE), client=a), FREE)
    np.testing.assert_allclose(rt.snapshot().goal, FREE)
    # b is still locked
    goal = rt.snapshot().goal
    assert view.handle_click(*_ray((12.0, 4.0)), client=b) is None
    np.testing.assert_allclose(rt.snapshot().goal, goal)
    # a's panel refuses events of another client (should one ever reach it)
    from viser._gui_handles import GuiEvent

    for cb in ctl["stop"]._impl.update_cb:
        cb(GuiEvent(client=b, client_id=2, target=ctl["stop"]))
    assert not rt.snapshot().stopped
    for cb in ctl["stop"]._impl.update_cb:
        cb(GuiEvent(client=a, client_id=1, target=ctl["stop"]))
    assert rt.snapshot().stopped
    # gone: its panel is no longer synced
    view._on_client_disconnect(a)
    assert 1 not in view._unlocked and all(p is not ctl for p in view._panels)


def test_a_stranger_guessing_cannot_lock_the_operator_out(viewer):
    """Issue 17 item 5: the delay after a wrong token was global, so a stranger guessing
    4 times a second made the operator's right token fail 8 of 8 times. It is per client."""
    rt, server, view = viewer
    view.UNLOCK_RETRY_S = 5.0  # long: every operator try falls inside a stranger's hold-off
    stranger, operator = FakeClient(server, 11), FakeClient(server, 12)
    view._on_client_connect(stranger)
    view._on_client_connect(operator)
    ok = 0
    for i in range(8):
        view.try_unlock(stranger, f"guess-{i:02d}-xxxxxxxxxxxx")
        view.try_unlock(stranger, f"guess-{i:02d}-yyyyyyyyyyyy")  # too soon: refused too
        if i == 7:
            ok += view.try_unlock(operator, TOKEN)
    assert ok == 1 and 12 in view._unlocked and 11 not in view._unlocked
    # the stranger's own hold-off still holds for the stranger
    assert not view.try_unlock(stranger, TOKEN)
    assert any("wait" in body for _, body in stranger.notes)


def test_viewer_scenario_dropdown_takes_builtin_names_only(viewer):
    rt, server, view = viewer
    a = FakeClient(server, 7)
    view._on_client_connect(a)
    assert view.try_unlock(a, TOKEN)
    ctl = view._unlocked[7]
    sc0 = rt.snapshot().scenario
    # a client can send any string as a dropdown value: a path must not load a file
    ctl["scenario"].value = str(ROOT / "sim" / "scenarios" / "known-static.toml")
    assert view.message.startswith("⚠") and rt.snapshot().scenario == sc0
    assert ctl["scenario"].value == sc0


def test_viewer_without_token_keeps_one_shared_panel():
    from console.web.scene import ConsoleView

    rt = ConsoleRuntime("open-water", speed=0)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        view = ConsoleView(rt, server)
        assert "stop" in view.handles and view._panels == [view.handles]
        view.handles["click_mode"].value = "set goal"
        np.testing.assert_allclose(view.handle_click(*_ray(FREE), client=None), FREE)
        view.handles["scenario"].value = "/etc/hostname"
        assert view.message.startswith("⚠") and rt.snapshot().scenario == "open-water"
        view.stop()
    finally:
        server.stop()
        rt.shutdown()


# ------------------------------------------------------------------------------ real servers
def _viser_ws(port: int, origin: str | None):
    from websockets.sync.client import connect

    kw = {"origin": origin} if origin else {}
    return connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                   open_timeout=10, close_timeout=2, **kw)


def test_console_server_on_all_interfaces_generates_a_token(monkeypatch):
    from websockets.exceptions import ConnectionClosed

    from console.apps.server import ConsoleServer, access_lines

    monkeypatch.delenv(TOKEN_ENV, raising=False)
    port = _free_port_pair("0.0.0.0")
    srv = ConsoleServer(scenario="open-water", host="0.0.0.0", port=port, quiet=True, speed=1.0)
    try:
        assert srv.auth.required and srv.auth.generated
        token = srv.auth.token
        text = "\n".join(access_lines(srv))
        assert token in text and "Authorization: Bearer" in text
        srv.start()
        srv.wait_ready()
        base = f"http://127.0.0.1:{port}"  # bound to every interface; tested on loopback only
        assert httpx.get(f"{base}/api/state", timeout=5).status_code == 200  # read_open
        r = httpx.post(f"{base}/api/resume", timeout=5)
        assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
        r = httpx.post(f"{base}/api/stop", timeout=5)  # the emergency stop is open
        assert r.status_code == 200
        srv.runtime.wait_for(lambda s: s.stopped, timeout=30)
        r = httpx.post(f"{base}/api/resume", timeout=5)
        assert r.status_code == 401 and httpx.get(f"{base}/api/state", timeout=5).json()["stopped"]
        r = httpx.post(f"{base}/api/resume", headers=auth_hdr(token), timeout=5)
        assert r.status_code == 200
        # the viewer: a page of another origin is cut off, its own page is served
        with _viser_ws(srv.viewer_port, "http://evil.example") as ws:
            with pytest.raises(ConnectionClosed) as e:
                ws.recv(timeout=10)
        assert e.value.rcvd is not None and e.value.rcvd.code == 1008
        assert srv.view.refused_origins >= 1
        with _viser_ws(srv.viewer_port, f"http://127.0.0.1:{srv.viewer_port}") as ws:
            assert ws.recv(timeout=10)
    finally:
        srv.stop()


def test_console_server_loopback_needs_no_token(monkeypatch):
    from websockets.exceptions import ConnectionClosed

    from console.apps.server import ConsoleServer, access_lines

    monkeypatch.delenv(TOKEN_ENV, raising=False)
    port = _free_port_pair()
    srv = ConsoleServer(scenario="open-water", port=port, quiet=True, speed=1.0)
    try:
        assert srv.host == "127.0.0.1" and not srv.auth.required
        assert srv.auth.loopback_origins and srv.auth.ports == (port, srv.viewer_port)
        assert "no token" in access_lines(srv)[0]
        srv.start()
        srv.wait_ready()
        r = httpx.post(f"http://127.0.0.1:{port}/api/stop", timeout=5)
        assert r.status_code == 200
        # the viewer page's own origin may send commands to the API port
        r = httpx.post(f"http://127.0.0.1:{port}/api/resume", timeout=5,
                       headers={"Origin": f"http://127.0.0.1:{srv.viewer_port}"})
        assert r.status_code == 200
        with _viser_ws(srv.viewer_port, "http://evil.example") as ws:
            with pytest.raises(ConnectionClosed) as e:
                ws.recv(timeout=10)
        assert e.value.rcvd is not None and e.value.rcvd.code == 1008
    finally:
        srv.stop()


def test_serve_prints_the_generated_token():
    """`usv-console serve --host 0.0.0.0` as an operator starts it: the URL and a token."""
    port = _free_port_pair("0.0.0.0")
    env = {k: v for k, v in os.environ.items() if k != TOKEN_ENV}
    env["PYTHONUNBUFFERED"] = "1"
    proc = subprocess.Popen([sys.executable, "-m", "console", "serve", "--host", "0.0.0.0",
                             "--port", str(port)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        lines: list[str] = []
        token = None
        t0 = time.monotonic()
        while token is None and time.monotonic() - t0 < 90:
            line = proc.stdout.readline()  # type: ignore[union-attr]
            if not line:
                break
            lines.append(line)
            if line.startswith("usv-console: token "):
                token = line.split()[-1]
        assert token is not None, "".join(lines)
        assert any(f":{port}" in ln for ln in lines), "".join(lines)
        r = httpx.post(f"http://127.0.0.1:{port}/api/resume", timeout=5)
        assert r.status_code == 401
        r = httpx.post(f"http://127.0.0.1:{port}/api/resume", headers=auth_hdr(token), timeout=5)
        assert r.status_code == 200
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
@pytest.mark.xdist_group("browser")  # one Chromium at a time: two at once on 2 cores
def test_browser_unlock_then_click_sets_goal(monkeypatch):
    """In a real browser: locked viewer refuses the click; the token + unlock brings the
    controls, and then a click sets the goal."""
    pytest.importorskip("playwright")
    from playwright.sync_api import sync_playwright

    from console.apps.server import ConsoleServer

    monkeypatch.delenv(TOKEN_ENV, raising=False)
    port = _free_port_pair()
    srv = ConsoleServer(scenario="open-water", port=port, quiet=True, speed=1.0, token=TOKEN)
    srv.start()
    srv.wait_ready()
    goal0 = srv.runtime.snapshot().goal
    args = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
    try:
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=args)
            page = b.new_page(viewport={"width": 1280, "height": 800})
            # a software-rendered WebGL page on two busy cores can take tens of seconds to
            # answer; every action returns as soon as the page does
            page.set_default_timeout(120_000)
            page.goto(srv.viewer_url + "?fixedDpr=0.5", wait_until="domcontentloaded")  # a quarter of the pixels
            canvas = page.locator("canvas").first
            canvas.wait_for(state="visible")
            page.get_by_role("button", name="unlock").wait_for()
            assert page.get_by_label("click mode").count() == 0
            box = canvas.bounding_box()
            page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            time.sleep(1.0)
            np.testing.assert_allclose(srv.runtime.snapshot().goal, goal0)
            # the token field: the panel's last text input (viser does not label-link it)
            page.locator("input.mantine-TextInput-input").last.fill(TOKEN)
            time.sleep(0.5)
            page.get_by_role("button", name="unlock").click()
            page.get_by_label("click mode").first.wait_for()
            time.sleep(0.5)
            page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            t0 = time.monotonic()
            while (np.allclose(srv.runtime.snapshot().goal, goal0)
                   and time.monotonic() - t0 < 60):
                time.sleep(0.2)
            home = srv.view.home_xy
            np.testing.assert_allclose(srv.runtime.snapshot().goal, home, atol=0.5)
            out = ROOT / "out" / "test-artifacts"
            out.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out / "console-unlocked.png"))
            b.close()
    finally:
        srv.stop()


# ------------------------------------------------------------------------------ DNS rebinding
def test_a_loopback_console_refuses_a_foreign_host_on_reads_too(rt):
    """DNS rebinding (issue 17 item 11): a page of ``rebind.attacker.example`` whose name
    now resolves to 127.0.0.1 is same-origin to the browser and sends no Origin on a GET, so
    only its Host gives it away. A loopback console answers only to loopback names, for
    every request and for the telemetry socket; a console bound elsewhere is unaffected."""
    from starlette.testclient import WebSocketDenialResponse
    from starlette.websockets import WebSocketDisconnect

    lo = AuthPolicy(loopback_origins=True, ports=(8000, 8001))
    before = _state(rt)
    with TestClient(create_app(rt, auth=lo), base_url="http://rebind.attacker.example:8000") as c:
        for path in ("/api/state", "/api/map", "/api/recordings", "/"):
            r = c.get(path)
            assert r.status_code == 403 and "DNS-rebinding" in r.json()["detail"], (path, r.text)
        assert c.post("/api/goal", json={"x": 5.0, "y": 3.0}).status_code == 403
        with pytest.raises((WebSocketDisconnect, WebSocketDenialResponse)):
            with c.websocket_connect("ws://rebind.attacker.example:8000/api/telemetry") as ws:
                ws.receive_text()
    assert _state(rt)[1:] == before[1:]
    for base in ("http://127.0.0.1:8000", "http://localhost:8000", "http://[::1]:8000"):
        with TestClient(create_app(rt, auth=lo), base_url=base) as c:
            assert c.get("/api/state").status_code == 200, base
    lan = AuthPolicy(token=TOKEN, ports=(8000, 8001))  # bound to the lab network
    with TestClient(create_app(rt, auth=lan), base_url="http://boat.local:8000") as c:
        assert c.get("/api/state").status_code == 200
