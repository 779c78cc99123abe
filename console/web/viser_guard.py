"""Bounds on the viewer's server (issue 17 items 3 and 11): viser listens with
``websockets.asyncio.server.serve(max_size=50 MiB)`` and no ``Host`` check, both hard-coded
in ``viser/infra/_infra.py``.

* **Frame size.** A single unauthenticated client's 1-16 MB msgpack frame of empty arrays
  froze the whole process for 2.3-16 s (viser decodes frames on its event loop, holding the
  GIL). Every message a viewer client really sends (GUI values, clicks, the camera) is under
  a few kB, so :func:`install` caps frames at :data:`MAX_FRAME_BYTES`. A larger frame is
  refused by ``websockets`` from its header, before any byte of it is read or decoded (close
  code 1009), and its client is disconnected.
* **Host.** A console on loopback refuses a viewer request (page or WebSocket) whose
  ``Host`` is another name (DNS rebinding; the REST API's check, ``console/api/auth.py``).

:func:`install` wraps viser's reference to ``websockets`` with a proxy whose ``serve`` adds
these two rules and passes everything else through. It is idempotent and process-wide, and
must run before ``viser.ViserServer`` is made (``console/apps/server.py`` does).
"""

from __future__ import annotations

import http
import inspect
from typing import Any, Callable

__all__ = ["MAX_FRAME_BYTES", "install", "installed"]

MAX_FRAME_BYTES = 16 * 1024
"""The largest WebSocket message the viewer accepts [bytes]: 16 KiB, about 10x the largest
message a viser client sends in the console; a frame of this size decodes in < 10 ms."""

_state: dict[str, Any] = {"loopback_only": None}


class _Proxy:
    """An object that answers like ``module`` except for the attributes given."""

    def __init__(self, module: Any, **override: Any) -> None:
        self.__dict__["_module"] = module
        self.__dict__.update(override)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["_module"], name)


def installed() -> bool:
    import viser.infra._infra as infra

    return isinstance(infra.websockets, _Proxy)


def _host_ok(request: Any) -> bool:
    from console.api.auth import _host_hostport, is_loopback

    if not _state["loopback_only"]:
        return True
    host = request.headers.get("Host")
    if host is None:
        return True  # a script (every browser sends one)
    hp = _host_hostport(host, "http")
    return hp is not None and is_loopback(hp[0])


def install(*, loopback_only: bool) -> None:
    """Cap the viewer's frames and (``loopback_only``) check ``Host``; see the module
    docstring.  A second call only updates ``loopback_only``."""
    import viser.infra._infra as infra
    import websockets

    _state["loopback_only"] = bool(loopback_only)
    if installed():
        return
    real_serve: Callable[..., Any] = websockets.asyncio.server.serve

    def serve(handler: Any, *args: Any, **kw: Any) -> Any:
        kw["max_size"] = MAX_FRAME_BYTES
        inner = kw.get("process_request")

        async def process_request(connection: Any, request: Any) -> Any:
            if not _host_ok(request):
                return connection.respond(
                    http.HTTPStatus.FORBIDDEN,
                    "Host is not this console: a console on loopback answers only to "
                    "localhost, 127.0.0.1 or [::1] (a DNS-rebinding guard, docs/security.md)\n")
            if inner is None:
                return None
            out = inner(connection, request)
            return await out if inspect.isawaitable(out) else out

        kw["process_request"] = process_request
        return real_serve(handler, *args, **kw)

    server_mod = _Proxy(websockets.asyncio.server, serve=serve)
    asyncio_mod = _Proxy(websockets.asyncio, server=server_mod)
    infra.websockets = _Proxy(websockets, asyncio=asyncio_mod)
