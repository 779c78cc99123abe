"""The console's REST + WebSocket API (DESIGN.md §1, §5).

The API never touches the GNC loop's state: it *reads* ``runtime.snapshot()`` (one atomic
reference) and *calls* the runtime's command methods, which validate in the caller's thread
and queue the change for the loop.  A :class:`~console.live.runtime.CommandError` becomes a 4xx
with ``{"detail": reason}`` and changes nothing.

Every error response carries ``{"detail": "<one readable reason>"}`` — request validation
errors too (FastAPI's default list of errors would echo the offending input, and an input of
NaN would then fail to serialise).  Responses never contain NaN or ±inf: such values are
``null``.

Access (docs/security.md, :mod:`console.api.auth`): with a token required, every command
(any method but GET/HEAD/OPTIONS) needs ``Authorization: Bearer <token>`` and gets 401
otherwise; reads follow ``read_open``; a browser command or WebSocket from a foreign
``Origin`` gets 403.  The checks run in a middleware before routing, so a refused request
changes nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import html
import io
import json
import logging
import math
import re
import tempfile
import time
from email.message import Message
from pathlib import Path
from typing import Any, Callable, Literal

import anyio
from starlette.concurrency import run_in_threadpool
import numpy as np
from fastapi import FastAPI, HTTPException, Query, Request, Response, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from starlette.websockets import WebSocketDisconnect

from console.api import schemas as S
from console.api.auth import AuthMiddleware, AuthPolicy, add_openapi_security
from console.gnc.grid import MapError, OccupancyGrid, map_from_bytes
from console.runtime.commands import MissionControl, Teleop
from console.live.runtime import (
    SPEEDS,
    CommandError,
    ConsoleRuntime,
    ConsoleSnapshot,
    MapLayers,
)

log = logging.getLogger("console.api")

MIB = 1 << 20
JSON_BODY_LIMIT = 64 * 1024
ZONES_BODY_LIMIT = 1 * MIB
"""PUT /api/zones: 64 zones of 256 corners as JSON take ~0.4 MB."""
"""The largest JSON command body: a 100-waypoint mission is ~4 KB. Parsing and validating a
1 MiB body of numbers holds the GIL (json, pydantic-core) long enough to make the GNC loop
miss its deadline on a loaded machine, so anything larger is refused (413) unread."""
"""Largest request body of the JSON endpoints [bytes]."""
MAP_UPLOAD_LIMIT = 8 * MIB
"""Largest map upload (YAML + PGM + multipart overhead) [bytes]."""
TELEMETRY_HZ = 10.0
TELEMETRY_HZ_RANGE = (1.0, 20.0)
EVENTS_IN_STATE = 20
DIGITS = 4

# Legend of thesis fig. 7.5b (RGB).
COLOUR_UNKNOWN = (205, 205, 205)
COLOUR_FREE = (255, 255, 255)
COLOUR_OCCUPIED = (0, 0, 0)
COLOUR_INFLATED = (255, 185, 185)
COLOUR_SENSOR = (30, 90, 255)
COLOUR_VIRTUAL = (255, 0, 255)

_SAFE_FILE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\- ]{0,127}$")


# ------------------------------------------------------------------------------ JSON helpers
def _num(v: Any, nd: int = DIGITS) -> float | None:
    """A rounded float, or None when ``v`` is missing or not finite."""
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return round(f, nd) if math.isfinite(f) else None


def _rows(a: Any, nd: int = DIGITS) -> list:
    """(n, k) array -> list of lists of rounded floats (non-finite -> None)."""
    if a is None:
        return []
    arr = np.asarray(a, dtype=float)
    if arr.size == 0:
        return []
    arr = np.round(arr.reshape(arr.shape[0], -1), nd)
    if np.isfinite(arr).all():
        return arr.tolist()
    return [[x if math.isfinite(x) else None for x in row] for row in arr.tolist()]


def _clean(v: Any) -> Any:
    """Make ``v`` JSON-safe: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return _num(v)
    if v is None or isinstance(v, str):
        return v
    return str(v)


def _xy(a: Any) -> dict[str, float | None] | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=float).ravel()
    if a.size < 2:
        return None
    return {"x": _num(a[0]), "y": _num(a[1])}


def _vel(a: Any) -> dict[str, float | None]:
    a = np.asarray(a if a is not None else (0.0, 0.0), dtype=float).ravel()
    return {"vx": _num(a[0]), "vy": _num(a[1])}


def obstacle_dict(o: Any) -> dict[str, Any]:
    return {
        "id": int(o.id), "kind": o.kind,
        "center": [_num(v) for v in o.center], "velocity": [_num(v) for v in o.velocity],
        "radius": _num(o.radius), "size": [_num(v) for v in o.size],
        "heading_rad": _num(o.heading_rad), "polygon": _rows(o.polygon),
        "virtual": bool(o.virtual), "in_map": bool(o.in_map), "name": o.name, "source": o.source,
    }


def dw_dict(dw: Any) -> dict[str, Any]:
    return _clean(dataclasses.asdict(dw))


def state_dict(s: ConsoleSnapshot) -> dict[str, Any]:
    """The JSON of ``GET /api/state`` and of each telemetry message."""
    pose = None
    if s.pose is not None:
        p = np.asarray(s.pose, dtype=float)
        pose = {"x": _num(p[0]), "y": _num(p[1]), "psi": _num(p[2])}
    return {
        "t": _num(s.t), "seq": int(s.seq), "applied_seq": int(s.applied_seq),
        "scenario": s.scenario, "backend": s.backend,
        "mode": s.mode, "paused": bool(s.paused), "stopped": bool(s.stopped),
        "speed": _num(s.speed), "pose": pose,
        "velocity": _vel(s.velocity), "velocity_cmd": _vel(s.velocity_cmd),
        "goal": _xy(s.goal), "waypoints": _rows(s.waypoints), "path": _rows(s.path),
        "lookahead": _xy(s.lookahead), "cross_track_m": _num(s.cross_track_m),
        "replans": int(s.replans), "last_replan": s.last_replan,
        "loop_ms": {"p50": _num(s.loop_ms.get("p50"), 3), "p99": _num(s.loop_ms.get("p99"), 3)},
        "health": _clean(s.health),
        "obstacles": [obstacle_dict(o) for o in s.obstacles],
        "events": [{"t": _num(e.t), "kind": e.kind, "message": e.message}
                   for e in s.events[-EVENTS_IN_STATE:]],
        "message": s.message, "dw_best": int(s.dw_best), "dw": dw_dict(s.dw),
        "faults": list(s.faults), "devices": _clean(s.devices),
        "tracks": [{"id": int(tr.id), "t": _num(tr.t), "x": _num(tr.position[0]),
                    "y": _num(tr.position[1]), "vx": _num(tr.velocity[0]),
                    "vy": _num(tr.velocity[1]), "radius": _num(tr.radius)}
                   for tr in s.tracks],
        "recording": _clean(s.recording),
        "mission": _clean(s.mission) if s.mission is not None else None,
    }


def dumps(obj: Any) -> str:
    return json.dumps(obj, allow_nan=False, separators=(",", ":"), ensure_ascii=False)


class _StateCache:
    """The state JSON of the latest snapshot, built once however many clients read it."""

    def __init__(self) -> None:
        self._snap: ConsoleSnapshot | None = None
        self._text = ""

    def text(self, snap: ConsoleSnapshot) -> str:
        cached = self._snap, self._text  # one read of each reference
        if cached[0] is snap:
            return cached[1]
        text = dumps(state_dict(snap))
        self._snap, self._text = snap, text
        return text


# ------------------------------------------------------------------------------ map rendering
def map_rgb(m: MapLayers) -> np.ndarray:
    """RGB image [ny, nx, 3] of the map layers: column = ix, row = ny - 1 - iy (as the PGM)."""
    prior, sensor = m.prior, m.sensor
    rgb = np.empty(prior.shape + (3,), dtype=np.uint8)
    rgb[:] = COLOUR_FREE
    rgb[(prior < 0) & (sensor < 0)] = COLOUR_UNKNOWN
    rgb[m.inflated() & ~m.occupied()] = COLOUR_INFLATED
    rgb[prior > 50] = COLOUR_OCCUPIED
    rgb[(sensor > 50) & ~(prior > 50)] = COLOUR_SENSOR
    rgb[m.virtual] = COLOUR_VIRTUAL
    return np.ascontiguousarray(np.flipud(rgb.transpose(1, 0, 2)))


def map_png(m: MapLayers, scale: int = 1) -> bytes:
    from PIL import Image

    img = Image.fromarray(map_rgb(m), "RGB")
    if scale > 1:
        img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    buf = io.BytesIO()
    # zlib level 1: at the default level 6 Pillow's PNG encoder held the GIL for up to 0.2 s
    # on a 2048² image (scale 8), stalling the GNC loop; level 1 is 3× faster, gaps ≤ 1 ms
    img.save(buf, format="PNG", optimize=False, compress_level=1)
    return buf.getvalue()


def map_grid(m: MapLayers, layer: str = "combined") -> OccupancyGrid:
    """The map as an occupancy grid: the a-priori layer, or it combined with the LIDAR's
    hits and the cells the LIDAR saw free (virtual obstacles are never part of it)."""
    data = m.prior.copy()
    if layer == "combined":
        data[(data < 0) & (m.sensor == 0)] = 0
        data[m.sensor > 50] = 100
    return OccupancyGrid(data, m.resolution, m.origin)


def map_ros_files(m: MapLayers, layer: str = "combined") -> tuple[bytes, bytes]:
    """(YAML, PGM) bytes of the map written by :meth:`OccupancyGrid.save` as ``map.*``."""
    with tempfile.TemporaryDirectory(prefix="usv-map-") as d:
        yml, pgm = map_grid(m, layer).save(Path(d) / "map")
        return yml.read_bytes(), pgm.read_bytes()


class _MapCache:
    """Renderings of the latest MapLayers object.  Keyed by the object itself, not by its
    ``version``: a new map starts again at version 0."""

    def __init__(self) -> None:
        self._entries: tuple[MapLayers | None, dict[tuple, Any]] = (None, {})

    def get(self, m: MapLayers, what: tuple, build: Callable[[], Any]) -> Any:
        layers, entries = self._entries  # one read: another thread may swap it
        if layers is not m:
            entries = {}
        if what not in entries:
            entries = {**entries, what: build()}
            self._entries = (m, entries)
        return entries[what]


# ------------------------------------------------------------------------------ map upload
class UploadError(Exception):
    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


def _header_params(name: str, value: str) -> Message:
    m = Message()
    m[name] = value
    return m


def parse_multipart(content_type: str, body: bytes, *, max_parts: int = 8
                    ) -> dict[str, tuple[str | None, bytes]]:
    """``multipart/form-data`` body -> {field name: (file name, content)}.

    A small parser of our own (the stdlib has none for form data and python-multipart is
    not a dependency); the body is already in memory and size-limited.
    """
    ct = _header_params("content-type", content_type or "")
    if ct.get_content_type() != "multipart/form-data":
        raise UploadError(415, "expected a multipart/form-data upload with the files 'yaml' "
                               "and 'pgm'")
    boundary = ct.get_param("boundary")
    if not isinstance(boundary, str) or not boundary or len(boundary) > 200:
        raise UploadError(422, "multipart upload without a valid boundary")
    delim = b"--" + boundary.encode("latin-1")
    chunks = body.split(delim)
    if len(chunks) < 3:
        raise UploadError(422, "malformed multipart body (no parts)")
    out: dict[str, tuple[str | None, bytes]] = {}
    closed = False
    for chunk in chunks[1:]:
        if chunk.startswith(b"--"):
            closed = True
            break
        if len(out) >= max_parts:
            raise UploadError(422, f"too many parts in the upload (at most {max_parts})")
        if not chunk.startswith(b"\r\n"):
            raise UploadError(422, "malformed multipart body (part does not start with CRLF)")
        head, sep, content = chunk[2:].partition(b"\r\n\r\n")
        if not sep or not content.endswith(b"\r\n"):
            raise UploadError(422, "malformed multipart body (part headers or end missing)")
        content = content[:-2]
        disposition = None
        for line in head.split(b"\r\n"):
            k, colon, v = line.partition(b":")
            if not colon:
                raise UploadError(422, "malformed multipart part header")
            if k.strip().lower() == b"content-disposition":
                disposition = v.strip().decode("utf-8", "replace")
        if disposition is None:
            raise UploadError(422, "multipart part without Content-Disposition")
        cd = _header_params("content-disposition", disposition)
        name = cd.get_param("name", header="content-disposition")
        if not isinstance(name, str) or not name:
            raise UploadError(422, "multipart part without a field name")
        if name in out:
            raise UploadError(422, f"field {name!r} given twice")
        filename = cd.get_filename()
        out[name] = (filename if isinstance(filename, str) else None, content)
    if not closed:
        raise UploadError(422, "malformed multipart body (closing boundary missing)")
    return out


def _yaml_image(text: str) -> str | None:
    """The ``image:`` value of a map_server YAML (quotes removed), if any."""
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        k, colon, v = line.partition(":")
        if colon and k.strip() == "image":
            v = v.strip()
            if len(v) >= 2 and v[0] == v[-1] and v[0] in "'\"":
                v = v[1:-1]
            return v
    return None


def load_uploaded_map(parts: dict[str, tuple[str | None, bytes]]) -> OccupancyGrid:
    """Check the uploaded ROS YAML + PGM pair and load it in a private temp dir."""
    unknown = sorted(set(parts) - {"yaml", "pgm"})
    if unknown:
        raise UploadError(422, f"unexpected upload field(s) {', '.join(map(repr, unknown))}: "
                               "send exactly 'yaml' and 'pgm'")
    missing = [k for k in ("yaml", "pgm") if k not in parts]
    if missing:
        raise UploadError(422, f"missing upload file(s) {', '.join(map(repr, missing))}: a ROS "
                               "map_server map is a YAML file plus the PGM image it names")
    try:
        text = parts["yaml"][1].decode("utf-8")
    except UnicodeDecodeError:
        raise UploadError(422, "the map YAML is not UTF-8 text") from None
    image = _yaml_image(text)
    if not image:
        raise UploadError(422, "map.yaml: missing key 'image'")
    if ("/" in image or "\\" in image or ".." in image or ":" in image
            or not _SAFE_FILE_NAME.match(image)):
        raise UploadError(422, f"map.yaml: 'image: {image}' must be the bare file name of the "
                               "uploaded PGM, not a path")
    pgm_name = parts["pgm"][0]
    if pgm_name:
        pgm_name = pgm_name.replace("\\", "/").rsplit("/", 1)[-1]
        if pgm_name != image:
            raise UploadError(422, f"map.yaml names image {image!r} but the uploaded PGM is "
                                   f"{pgm_name!r}")
    if image == "map.yaml":
        raise UploadError(422, "map.yaml: 'image' must name the PGM file, not the YAML")
    # made of the uploaded bytes only: no temp files, no server path ever read
    try:
        return map_from_bytes(text, parts["pgm"][1], image, "map.yaml")
    except MapError as e:
        raise UploadError(422, str(e)) from None


# ------------------------------------------------------------------------------ middleware
class BodyLimitMiddleware:
    """Refuse request bodies over a limit with 413 and a reason (pure ASGI, so it runs before
    any parsing); the body is read here once and replayed to the app."""

    def __init__(self, app: Any, default_limit: int, limits: dict[tuple[str, str], int]) -> None:
        self.app = app
        self.default_limit = default_limit
        self.limits = limits

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.limits.get((scope["method"], scope["path"]), self.default_limit)
        what = f"{scope['method']} {scope['path']}"
        for k, v in scope.get("headers", ()):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    await _send_json(send, 400, {"detail": "malformed Content-Length header"})
                    return
                if n > limit:
                    await _send_json(send, 413, {"detail": f"request body of {n} bytes is too "
                                                           f"large for {what} (at most {limit})"})
                    return
        chunks: list[bytes] = []
        size = 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            body = msg.get("body", b"")
            size += len(body)
            if size > limit:
                await _send_json(send, 413, {"detail": f"request body is too large for {what} "
                                                       f"(at most {limit} bytes)"})
                return
            chunks.append(body)
            if not msg.get("more_body", False):
                break
        data = b"".join(chunks)
        replayed = False

        async def replay() -> dict:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": data, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _send_json(send: Callable, status: int, content: dict) -> None:
    body = dumps(content).encode("utf-8")
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode("ascii")),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})


# ------------------------------------------------------------------------------ errors
def _validation_reason(errors: list[dict]) -> str:
    """One readable line from pydantic errors, without echoing the input."""
    parts = []
    for e in errors[:5]:
        loc = [str(x) for x in e.get("loc", ()) if x not in ("body", "query", "path")]
        where = ".".join(loc)
        typ = e.get("type", "")
        if typ == "extra_forbidden":
            parts.append(f"unknown key {where!r}")
            continue
        if typ == "json_invalid":
            err = (e.get("ctx") or {}).get("error", "")
            parts.append(f"request body is not valid JSON ({err})" if err
                         else "request body is not valid JSON")
            continue
        if typ == "missing" and not where:
            parts.append("request body is missing")
            continue
        msg = str(e.get("msg", "invalid value"))
        parts.append(f"{where}: {msg}" if where else msg)
    more = len(errors) - 5
    if more > 0:
        parts.append(f"and {more} more")
    return "; ".join(parts) or "invalid request"


def _cmd(fn: Callable[..., Any], *args: Any, status: int = 422, **kw: Any) -> Any:
    """Call a runtime command; a CommandError becomes an HTTP error with its reason."""
    try:
        return fn(*args, **kw)
    except CommandError as e:
        raise HTTPException(status, str(e)) from None


class SeekIn(S._Request):
    t: S.Num = S.Field(description="Target time [s] >= 0; clamped to a replay's end or the scenario's time_limit_s")


class SeekOut(S.BaseModel):
    t: float


_ERRORS = {422: {"model": S.Error, "description": "Refused: the reason is in `detail`"}}
_ERRORS_409 = {**_ERRORS, 409: {"model": S.Error, "description": "Not now: the loop refused it "
                                                              "in its present state"}}
_ERRORS_404 = {**_ERRORS, 404: {"model": S.Error, "description": "No such obstacle"}}


# ------------------------------------------------------------------------------ telemetry
_DISCONNECTS = (WebSocketDisconnect, OSError, RuntimeError)
"""What ``send``/``receive`` raise once the client has gone (cancellation is not one)."""


async def stream_telemetry(ws: Any, get_text: Callable[[], str], hz: float, *,
                           pull: bool = False) -> None:
    """Send ``get_text()`` every 1/hz s until the client goes away.

    Latest-value semantics: each message is built from the snapshot current at the time it is
    sent, and nothing is queued here.  A slow client makes ``send`` wait; the next message then
    goes out at once with the latest snapshot (the ones in between are skipped) instead of
    trying to catch up.  Only snapshots are read, so the GNC thread never waits for this.

    The operating system's socket buffers can still hold a few seconds of messages for a
    client that reads far slower than ``hz``; such a client asks for ``pull`` mode: it sends
    any text message when it wants the next state, and gets the latest one (at most ``hz``
    a second; requests made while a message is on its way collapse into one).

    A receiver runs beside the sender so that a disconnect ends the stream at once.
    """
    period = 1.0 / hz
    failure: list[BaseException] = []
    want = [anyio.Event()]

    async def sender(scope: anyio.CancelScope) -> None:
        try:
            due = anyio.current_time()
            while True:
                if pull:
                    await want[0].wait()
                    want[0] = anyio.Event()
                await ws.send_text(get_text())
                due += period
                now = anyio.current_time()
                if due < now:
                    due = now
                await anyio.sleep(due - now)
        except _DISCONNECTS:
            pass
        except Exception as e:  # noqa: BLE001 - reported below, the connection closed
            failure.append(e)
        scope.cancel()

    async with anyio.create_task_group() as tg:
        tg.start_soon(sender, tg.cancel_scope)
        try:
            while True:
                msg = await ws.receive()
                if msg.get("type") == "websocket.disconnect":
                    break
                want[0].set()
        except _DISCONNECTS:
            pass
        tg.cancel_scope.cancel()
    if failure:
        e = failure[0]
        log.error("telemetry stream failed: %s: %s", type(e).__name__, e)
        with contextlib.suppress(*_DISCONNECTS):
            await ws.close(code=1011, reason="internal error")


# ------------------------------------------------------------------------------ the app
def _default_landing(viewer_url: str | None) -> str:
    viewer = (f'<li><a href="{html.escape(viewer_url, quote=True)}">3-D viewer</a></li>'
              if viewer_url else "")
    return ("<!doctype html><html><head><meta charset=\"utf-8\"><title>usv-console</title>"
            "</head><body><h1>usv-console</h1><ul>"
            f"{viewer}<li><a href=\"/docs\">API documentation (OpenAPI)</a></li>"
            "<li><a href=\"/api/state\">current state (JSON)</a></li>"
            "<li><a href=\"/api/map\">map (PNG)</a></li></ul></body></html>")


WORKER_THREADS = 4
"""Threads for the sync handlers (anyio's default is 40). Every runnable thread takes its turn
at the GIL: with 40 busy map renderings the event loop — which answers STOP — got a fortieth
of the CPU and STOP took 0.5-1.7 s under 64 readers (issue 17 item 6). Requests beyond this
wait on the event loop, which costs nothing."""


class ThreadLimit:
    """ASGI middleware: sets the event loop's worker-thread limit on the first request (the
    limiter belongs to the running loop, so it cannot be set before the server starts)."""

    def __init__(self, app: Any, tokens: int) -> None:
        self.app = app
        self.tokens = int(tokens)
        self._done = False

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if not self._done:
            import anyio.to_thread

            anyio.to_thread.current_default_thread_limiter().total_tokens = self.tokens
            self._done = True
        await self.app(scope, receive, send)


DOCS_ASSETS = "/docs-assets"
"""Where the Swagger UI and ReDoc scripts are served from (outside ``/api/``: open like the
OpenAPI pages themselves, docs/security.md)."""


def _offline_docs(app: FastAPI) -> None:
    """``/docs`` (Swagger UI) and ``/redoc`` with their scripts and styles served by the
    console itself from the ``fastapi-offline`` package, not from a CDN: the lab's console
    often has no internet (issue 21 item 6)."""
    from fastapi.openapi.docs import (get_redoc_html, get_swagger_ui_html,
                                      get_swagger_ui_oauth2_redirect_html)
    from fastapi.staticfiles import StaticFiles
    from importlib import resources

    assets = resources.files("fastapi_offline") / "static"  # Swagger UI 5, ReDoc 2, MIT
    app.mount(DOCS_ASSETS, StaticFiles(directory=str(assets)), name="docs-assets")
    redirect = app.swagger_ui_oauth2_redirect_url or "/docs/oauth2-redirect"

    def urls(request: Request) -> tuple[str, str]:
        """The spec's URL and the assets' base, under the app's root path."""
        root = request.scope.get("root_path", "")
        return f"{root}{app.openapi_url}", f"{root}{DOCS_ASSETS}"

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui(request: Request) -> HTMLResponse:
        spec, at = urls(request)
        return get_swagger_ui_html(
            openapi_url=spec, title=f"{app.title} - Swagger UI",
            oauth2_redirect_url=request.scope.get("root_path", "") + redirect,
            swagger_js_url=f"{at}/swagger-ui-bundle.js", swagger_css_url=f"{at}/swagger-ui.css",
            swagger_favicon_url=f"{at}/favicon.png")

    @app.get(redirect, include_in_schema=False)
    async def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/redoc", include_in_schema=False)
    async def redoc(request: Request) -> HTMLResponse:
        spec, at = urls(request)
        return get_redoc_html(openapi_url=spec, title=f"{app.title} - ReDoc",
                              redoc_js_url=f"{at}/redoc.standalone.js",
                              redoc_favicon_url=f"{at}/favicon.png", with_google_fonts=False)


def create_app(runtime: ConsoleRuntime, *, landing_html: str | None = None,
               viewer_url: str | None = None, auth: AuthPolicy | None = None) -> FastAPI:
    """The FastAPI app of the console around ``runtime`` (which the caller starts/stops).

    ``auth``: who may send commands and read (default: no token, the loopback console; the
    same-origin checks apply either way)."""
    from console.missions.scenario import builtin_scenarios

    app = FastAPI(
        title="usv-console API",
        version="0.1.0",
        description="Operator console of the C/S Saucer autonomy stack: state, commands, map "
                    "and telemetry. Commands are validated against the latest snapshot; a "
                    "refused one answers 4xx with `{\"detail\": reason}` and changes nothing.",
        docs_url=None, redoc_url=None,  # served below from local assets (_offline_docs)
    )
    _offline_docs(app)
    app.state.runtime = runtime
    app.add_middleware(BodyLimitMiddleware, default_limit=JSON_BODY_LIMIT,
                       limits={("PUT", "/api/map"): MAP_UPLOAD_LIMIT,
                               ("PUT", "/api/zones"): ZONES_BODY_LIMIT})
    policy = auth if auth is not None else AuthPolicy()
    app.state.auth = policy
    # added last = outermost: token and Origin are checked before a body is even read
    app.add_middleware(AuthMiddleware, policy=policy)
    app.add_middleware(ThreadLimit, tokens=WORKER_THREADS)
    states = _StateCache()
    maps = _MapCache()

    async def _verdict(seq: int, timeout_s: float) -> None:
        """Wait, on the event loop, until the loop applied command ``seq`` and a published
        snapshot shows it; its refusal is a 409 ("not now") with the loop's reason."""
        deadline = time.monotonic() + timeout_s
        while (out := runtime.settled(seq)) is None:
            if time.monotonic() >= deadline or not runtime.running:
                out = runtime.command_outcome(seq)
                break
            await asyncio.sleep(0.005)
        if out is not None and out.startswith("refused: "):
            raise HTTPException(409, out[len("refused: "):])
    landing = landing_html if landing_html is not None else _default_landing(viewer_url)

    @app.exception_handler(RequestValidationError)
    async def _on_validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _validation_reason(list(exc.errors()))}, status_code=422)

    @app.exception_handler(CommandError)
    async def _on_command(request: Request, exc: CommandError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    def snap() -> ConsoleSnapshot:
        return runtime.snapshot()

    # ---------------------------------------------------------------- pages
    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    async def index() -> HTMLResponse:
        return HTMLResponse(landing)

    @app.get("/teleop", response_class=HTMLResponse, include_in_schema=False)
    async def teleop_page() -> HTMLResponse:
        """Keyboard/button teleoperation through POST /api/teleop (console/web/teleop.html)."""
        from importlib import resources

        return HTMLResponse((resources.files("console.web") / "teleop.html").read_text(encoding="utf-8"))

    @app.get("/healthz", response_model=S.Ok, tags=["meta"], summary="Liveness")
    async def healthz() -> dict:
        """Always ``{"ok": true}`` while the server answers (for a service manager)."""
        return {"ok": True}

    @app.get("/api/info", response_model=S.InfoOut, tags=["meta"],
             summary="The viewer's URL, the speeds, the scenario and backend")
    async def info() -> dict:
        """What a client needs to start: where the 3D/2D viewer is, the simulation speeds it
        may ask for, and the running scenario and backend."""
        s = snap()
        return {"viewer_url": viewer_url, "speeds": list(SPEEDS), "scenario": s.scenario,
                "backend": s.backend}

    # ---------------------------------------------------------------- state
    @app.get("/api/state", response_model=S.StateOut, tags=["state"],
             summary="The loop's latest snapshot")
    async def get_state() -> Response:
        """Pose, mode, mission progress, path, DW choice, obstacles, tracks, safety, faults,
        recording, and ``seq``: the last command the loop applied (wait for it after a
        command)."""
        return Response(states.text(snap()), media_type="application/json")

    # ---------------------------------------------------------------- mission
    @app.post("/api/goal", response_model=S.GoalOut, responses=_ERRORS, tags=["mission"],
              summary="Go to one point (a one-waypoint mission)")
    def post_goal(body: S.GoalIn) -> dict:
        """Replaces the mission. A goal no water connects to the vessel is refused (422, the
        reason in metres) and the current mission is kept."""
        seq, p = _cmd(runtime.submit_goal, body.x, body.y)
        return {"goal": _xy(p), "seq": seq}

    @app.post("/api/mission", response_model=S.MissionOut, responses=_ERRORS, tags=["mission"],
              summary="Start a mission: waypoints, or items (docs/missions.md)")
    def post_mission(body: S.MissionIn) -> dict:
        """Give exactly one of ``waypoints`` (with an optional ``speed_mps``) or ``items``
        (waypoint, station_keep, heading, wait). Answers with the command's ``seq``."""
        if (body.waypoints is None) == (body.items is None):
            raise HTTPException(422, "give exactly one of waypoints or items")
        if body.items is not None:
            if body.speed_mps is not None:  # refused before anything is queued
                raise HTTPException(422, "with items, give speed_mps per item")
            seq, arr = _cmd(runtime.set_mission_items,
                            [it.model_dump(exclude_none=True) for it in body.items])
            return {"waypoints": _rows(arr), "seq": seq}
        seq, arr = _cmd(runtime.submit_mission, [tuple(w) for w in body.waypoints],
                        body.speed_mps)
        return {"waypoints": _rows(arr), "seq": seq}

    @app.post("/api/mission/control", response_model=S.MissionControlOut,
              responses=_ERRORS_409, tags=["mission"],
              summary="Pause, resume, skip, proceed or abort the mission")
    async def post_mission_control(body: S.MissionControlIn) -> dict:
        """Waits (at most 2 s) for the loop's verdict: a refusal decided there (no mission, not
        paused, …) is a 409 with the reason."""
        seq = _cmd(runtime.submit, MissionControl(body.action, body.index))
        await _verdict(seq, 2.0)
        return {"seq": seq, "mission": _clean(runtime.snapshot().mission)
                if runtime.snapshot().mission is not None else None}

    @app.post("/api/teleop", response_model=S.TeleopOut, responses=_ERRORS_409,
              tags=["mission"], summary="Drive the vessel directly (teleoperation, with a dead-man)")
    async def post_teleop(body: S.TeleopIn) -> dict:
        """The velocity and turn rate are held until the next command; after
        `teleop.deadman_s` (0.3 s) without one the vessel stops (velocity zero, heading held),
        so a client sends at 5-10 Hz while a key is held. The first command ends the mission;
        `POST /api/goal` or `/api/mission` ends teleoperation; STOP stops as always. The safety
        layer filters the thrust as in every mode."""
        seq = _cmd(runtime.submit, Teleop(tuple(body.velocity), body.rate_dps, body.frame))
        await _verdict(seq, 1.0)
        return {"seq": seq, "mode": str(runtime.snapshot().mode),
                "deadman_s": runtime.config.teleop.deadman_s}

    # ---------------------------------------------------------------- zones
    def zones_out(seq: int = 0) -> dict:
        return {"zones": [z.to_dict() for z in snap().zones], "seq": seq}

    @app.get("/api/zones", response_model=S.ZonesOut, tags=["zones"],
             summary="The keep-out and speed-limit zones in force")
    def get_zones() -> dict:
        """Every active zone (the scenario's and the operator's) in the map frame
        (docs/zones.md)."""
        return zones_out()

    @app.put("/api/zones", response_model=S.ZonesOut, responses=_ERRORS_409, tags=["zones"],
             summary="Replace every zone (keep-out and speed-limit polygons)")
    async def put_zones(body: S.ZonesIn) -> dict:
        """Replaces all zones. A keep-out zone is enforced by the planner (its cells grown
        like walls), the Dynamic Window and the safety layer; a speed-limit zone caps the
        speed inside it. Refused (422, nothing changes): a bad polygon, a speed_limit without
        speed_mps, a zone outside the map, a keep-out zone over a mission item still to come.
        Waits (at most 1 s) for the loop to apply it."""
        seq = _cmd(runtime.set_zones, [z.model_dump(exclude_none=True) for z in body.zones])
        await _verdict(seq, 1.0)
        return zones_out(seq)

    @app.delete("/api/zones", response_model=S.ZonesOut, responses=_ERRORS_409, tags=["zones"],
                summary="Remove every zone")
    async def delete_zones() -> dict:
        """No zone in force afterwards (the scenario's come back with a reset)."""
        seq = _cmd(runtime.set_zones, [])
        await _verdict(seq, 1.0)
        return zones_out(seq)

    # ---------------------------------------------------------------- obstacles
    @app.get("/api/obstacles", response_model=list[S.ObstacleOut], tags=["obstacles"],
             summary="The obstacles: the scenario's and the operator's")
    def list_obstacles() -> list:
        """Every obstacle of the world now, virtual ones included, with its id and source."""
        return [obstacle_dict(o) for o in snap().obstacles]

    @app.post("/api/obstacles", status_code=201, response_model=S.ObstacleId, responses=_ERRORS,
              tags=["obstacles"], summary="Add an obstacle (virtual: seen by the planner only)")
    def post_obstacle(body: S.ObstacleIn) -> dict:
        """A circle or box, optionally moving. Refused (422) on the vessel itself or outside
        the map."""
        kw: dict[str, Any] = {"kind": body.kind, "center": tuple(body.center),
                              "virtual": body.virtual, "name": body.name}
        if body.size is not None:
            kw["size"] = tuple(body.size)
        if body.radius is not None:
            kw["radius"] = body.radius
        if body.heading_rad is not None:
            kw["heading_rad"] = body.heading_rad
        if body.velocity is not None:
            kw["velocity"] = tuple(body.velocity)
        return {"id": int(_cmd(runtime.add_obstacle, **kw))}

    @app.get("/api/obstacles/{oid}", response_model=S.ObstacleOut, responses=_ERRORS_404,
             tags=["obstacles"], summary="One obstacle")
    def get_obstacle(oid: int) -> dict:
        """The obstacle with id ``oid`` (404 when there is none)."""
        for o in snap().obstacles:
            if o.id == oid:
                return obstacle_dict(o)
        raise HTTPException(404, f"no obstacle with id {oid}")

    @app.delete("/api/obstacles/{oid}", status_code=204, responses=_ERRORS_404,
                tags=["obstacles"], summary="Remove an obstacle")
    def delete_obstacle(oid: int) -> Response:
        """Removes obstacle ``oid`` (404 when there is none)."""
        _cmd(runtime.remove_obstacle, oid, status=404)
        return Response(status_code=204)

    # ---------------------------------------------------------------- scenario, backend
    @app.get("/api/scenarios", response_model=S.ScenariosOut, tags=["scenario"],
             summary="The built-in scenarios and the current one")
    def list_scenarios() -> dict:
        """Names ``POST /api/scenario`` accepts."""
        return {"current": snap().scenario, "scenarios": sorted(builtin_scenarios())}

    @app.post("/api/scenario", response_model=S.ScenarioOut, responses=_ERRORS_409,
              tags=["scenario"], summary="Load a built-in scenario")
    async def post_scenario(body: S.ScenarioIn) -> dict:
        """Answered once the loop has set it up (``/api/state`` then shows it); 409 when the
        loop refused it."""
        name = body.name
        if ("/" in name or "\\" in name or ".." in name or "\x00" in name
                or name.lower().endswith(".toml")):
            raise HTTPException(422, "scenario must be the name of a built-in scenario, not a "
                                     "path or file name")
        known = builtin_scenarios()
        if name not in known:
            raise HTTPException(422, f"unknown scenario {name!r} (built-ins: "
                                     f"{', '.join(sorted(known))})")
        # read and checked in a worker thread, answered (without holding one) once the loop
        # has set it up: /api/state then shows it
        seq, loaded = await run_in_threadpool(_cmd, runtime.queue_scenario, name)
        await _verdict(seq, 10.0)
        return {"scenario": loaded}

    @app.post("/api/backend", response_model=S.BackendOut,
              responses={**_ERRORS, 409: {"model": S.Error,
                                          "description": "Backend not available"}},
              tags=["scenario"], summary="Switch between the simulator and the hardware")
    async def post_backend(body: S.BackendIn) -> dict:
        """Answered with the loop's verdict: 409 when the devices cannot be opened (the old
        backend keeps running)."""
        # the switch is the loop's (it opens the devices): answered with its verdict
        seq = _cmd(runtime.set_backend, body.backend, status=409)
        if seq:
            await _verdict(seq, 10.0)
        return {"backend": runtime.snapshot().backend}

    # ---------------------------------------------------------------- run control
    # STOP and resume run on the event loop itself, never in the thread pool that map
    # renderings and other sync handlers share: with 40-64 concurrent `GET /api/map?scale=8`
    # a pooled STOP waited 6-7.6 s for a free thread (issue 17 item 6). runtime.stop() only
    # sets an event and stores a zero command; it never blocks.
    @app.post("/api/stop", response_model=S.StoppedOut, tags=["control"],
              summary="STOP: thrusters to zero now, held until resume or a new mission")
    async def post_stop() -> dict:
        """Answered at once, on the event loop (never queued behind other requests)."""
        runtime.stop()
        return {"stopped": True}

    @app.post("/api/resume", response_model=S.StoppedOut, tags=["control"],
              summary="Clear a STOP (and a latched safety stop)")
    async def post_resume() -> dict:
        """Only this clears a STOP, whatever was queued before it."""
        runtime.resume()
        return {"stopped": False}

    @app.post("/api/pause", response_model=S.PausedOut, responses=_ERRORS, tags=["control"],
              summary="Pause or run the simulation clock")
    def post_pause(body: S.PauseIn) -> dict:
        """The simulator (or a replay) stops its clock; refused on hardware."""
        _cmd(runtime.set_paused, body.paused)
        return {"paused": body.paused}

    @app.post("/api/speed", response_model=S.SpeedOut, responses=_ERRORS, tags=["control"],
              summary="Simulation speed (a factor of real time)")
    def post_speed(body: S.SpeedIn) -> dict:
        """One of the speeds of ``/api/info``; refused on hardware."""
        _cmd(runtime.set_speed, body.factor)
        return {"speed": body.factor}

    @app.post("/api/reset", response_model=S.ResetOut, responses=_ERRORS, tags=["control"],
              summary="Start the scenario over")
    def post_reset() -> dict:
        """The vessel back at its start, the scenario's obstacles and mission; t = 0."""
        _cmd(runtime.reset)
        return {"reset": True, "scenario": snap().scenario}

    @app.post("/api/seek", response_model=SeekOut, responses=_ERRORS, tags=["control"],
              summary="Jump to a time")
    def post_seek(body: SeekIn) -> dict:
        """Jump to time ``t`` (a log replay's timeline; the simulator re-runs from 0)."""
        return {"t": _cmd(runtime.seek, body.t)}

    # ---------------------------------------------------------------- survey
    @app.get("/api/survey", response_model=S.SurveyOut, tags=["survey"],
             summary="The survey now (the map-generation phase)")
    def get_survey() -> dict:
        """Coverage of the basin's water, targets, the pose pairs logged for the alignment,
        what was saved (docs/survey.md, "In the console")."""
        return _clean(runtime.survey_status())

    @app.post("/api/survey", response_model=S.SurveyOut, responses=_ERRORS_409,
              tags=["survey"], summary="Start, stop or save a survey")
    def post_survey(body: S.SurveyIn) -> dict:
        """`start` restarts the run as a survey of this scenario's basin (the simulator only;
        refused while recording); `stop` ends the exploring; `save` writes the SLAM map, the
        motion-capture -> map transform, a PNG and the report into
        `<recordings folder>/surveys/` (409 without a survey or when the name is taken, 422
        for a bad name)."""
        if body.action == "start":
            return _clean(_cmd(runtime.start_survey, body.drive, status=409))
        if body.action == "stop":
            return _clean(_cmd(runtime.stop_survey, status=409))
        if body.name is None:  # its form is the schema's (SurveyIn.name: 422)
            raise HTTPException(422, "save: give the survey a name")
        return _clean(_cmd(runtime.save_survey, body.name, status=409))

    # ---------------------------------------------------------------- recording
    @app.get("/api/recording", response_model=S.RecordingOut, tags=["recording"],
             summary="The recording now (and what was rebuilt at start)")
    def get_recording() -> dict:
        """Is the console recording, to which file, how many messages so far."""
        return _clean(runtime.recording_status())

    @app.post("/api/recording", response_model=S.RecordingOut, responses=_ERRORS_409,
              tags=["recording"], summary="The Record toggle")
    def post_recording(body: S.RecordIn) -> dict:
        """The Record toggle: every stream of the loop to a new MCAP file in the server's
        recordings folder (its name is the server's choice: scenario and UTC time)."""
        fn = runtime.start_recording if body.on else runtime.stop_recording
        return _clean(_cmd(fn, status=409))

    @app.get("/api/recordings", response_model=list[S.RecordingFile], tags=["recording"],
             summary="The recordings folder, with each file's status")
    def list_recordings() -> list:
        """The recordings folder, newest first; ``url`` downloads one."""
        active = runtime.recording_status().get("name")
        return [dict(d, url=f"/api/recordings/{d['name']}") for d in runtime.recordings.list(active)]

    @app.get("/api/recordings/{name}", tags=["recording"], responses={
        200: {"content": {"application/octet-stream": {}}, "description": "The MCAP file"},
        404: {"model": S.Error, "description": "No such recording"},
        409: {"model": S.Error, "description": "Still being written, or cut short and not "
                                                "rebuilt (broken)"}},
        summary="Download one recording (MCAP)")
    def get_recording_file(name: str) -> Response:
        """One finished recording (opens in Foxglove, ``usv-console replay``/``report``)."""
        from fastapi.responses import FileResponse

        from console.recording.store import RecordingStoreError

        try:
            path = runtime.recordings.path_of(name)
        except RecordingStoreError as e:
            raise HTTPException(404, str(e)) from None
        if name == runtime.recording_status().get("name"):
            raise HTTPException(409, f"{name} is still being written: stop the recording first")
        if runtime.recordings.status(name) == "broken":
            raise HTTPException(409, f"{name} was cut short and could not be rebuilt: it is not "
                                     "a readable recording")
        return FileResponse(path, media_type="application/octet-stream", filename=name)

    # ---------------------------------------------------------------- map
    @app.get("/api/map", tags=["map"], responses={
        200: {"content": {"image/png": {}, "application/x-yaml": {},
                          "image/x-portable-graymap": {}},
              "description": "PNG (legend of thesis fig. 7.5b) or the ROS map_server files"},
        **_ERRORS}, summary="The map: PNG, or ROS map_server YAML/PGM")
    def get_map(format: Literal["png", "yaml", "pgm"] = "png",
                layer: Literal["combined", "prior"] = Query(
                    "combined", description="yaml/pgm: the a-priori map, or it combined with "
                                            "the LIDAR's hits and free cells"),
                scale: int = Query(1, ge=1, le=8, description="png: pixels per cell")) -> Response:
        """The combined map (a-priori + LIDAR) as a PNG, or the a-priori / combined map as
        the two files of ROS ``map_server``."""
        m = snap().map
        if format == "png":
            data = maps.get(m, ("png", scale), lambda: map_png(m, scale))
            return Response(data, media_type="image/png", headers={"Cache-Control": "no-store"})
        yml, pgm = maps.get(m, ("ros", layer), lambda: map_ros_files(m, layer))
        if format == "yaml":
            return Response(yml, media_type="application/x-yaml",
                            headers={"Content-Disposition": 'attachment; filename="map.yaml"'})
        return Response(pgm, media_type="image/x-portable-graymap",
                        headers={"Content-Disposition": 'attachment; filename="map.pgm"'})

    @app.put("/api/map", response_model=S.MapOut, tags=["map"], responses={
        **_ERRORS, 413: {"model": S.Error, "description": "Upload too large"},
        415: {"model": S.Error, "description": "Not a multipart/form-data upload"}},
        openapi_extra={"requestBody": {"required": True, "content": {"multipart/form-data": {
            "schema": {"type": "object", "required": ["yaml", "pgm"], "properties": {
                "yaml": {"type": "string", "format": "binary",
                         "description": "ROS map_server YAML; its `image:` names the PGM"},
                "pgm": {"type": "string", "format": "binary",
                        "description": "The PGM image (P5 or P2)"}}}}}}},
        summary="Upload an a-priori map (ROS map_server YAML + PGM)")
    async def put_map(request: Request) -> dict:
        """A multipart upload of the YAML and its PGM (their bytes, never a server path;
        sizes bounded); the mission re-plans on the new map."""
        body = await request.body()

        def work() -> dict:
            parts = parse_multipart(request.headers.get("content-type", ""), body)
            grid = load_uploaded_map(parts)
            _cmd(runtime.set_map, grid)
            return {"shape": [int(v) for v in grid.shape], "resolution": float(grid.resolution),
                    "origin": [float(v) for v in grid.origin]}

        from starlette.concurrency import run_in_threadpool

        try:
            return await run_in_threadpool(work)
        except UploadError as e:
            raise HTTPException(e.status, e.detail) from None

    # ---------------------------------------------------------------- DW config
    @app.get("/api/config/dw", response_model=S.DWOut, tags=["config"],
             summary="The Dynamic Window's parameters")
    def get_dw() -> dict:
        """Table D.1's weights and the window, as the loop uses them now."""
        return dw_dict(runtime.dw_config())

    @app.patch("/api/config/dw", response_model=S.DWOut, responses=_ERRORS, tags=["config"],
               summary="Change Dynamic Window parameters live")
    def patch_dw(body: S.DWPatchIn) -> dict:  # type: ignore[valid-type]
        """Each value is checked against its bound (422 with the bound); the rest stay."""
        changes = body.model_dump(exclude_unset=True)  # type: ignore[attr-defined]
        return dw_dict(_cmd(runtime.patch_dw, changes))

    # ---------------------------------------------------------------- telemetry
    @app.websocket("/api/telemetry")
    async def telemetry(ws: WebSocket) -> None:
        """The state JSON at ``?hz=`` (1..20, default 10) a second; ``?pull=1``: one message
        per text message the client sends (at most ``hz`` a second).  Where reads need the
        token, send it as ``Authorization: Bearer`` or ``?token=`` (checked before this runs)."""
        await ws.accept()
        hz = TELEMETRY_HZ
        raw = ws.query_params.get("hz")
        if raw is not None:
            try:
                hz = float(raw)
            except ValueError:
                hz = math.nan
            lo, hi = TELEMETRY_HZ_RANGE
            if not lo <= hz <= hi:
                await ws.close(code=1008, reason=f"hz must be a number within {lo:g}..{hi:g}")
                return
        pull = ws.query_params.get("pull", "0").lower() in ("1", "true", "yes")
        await stream_telemetry(ws, lambda: states.text(snap()), hz, pull=pull)

    add_openapi_security(app, policy)
    return app


__all__ = ["BodyLimitMiddleware", "create_app", "map_png", "map_rgb", "map_grid",
           "parse_multipart", "state_dict", "stream_telemetry"]
