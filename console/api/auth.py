"""Who may change the boat: the console's bearer token and same-origin checks (docs/security.md).

One :class:`AuthPolicy` is decided when the console starts (:func:`decide_auth`) and shared by
the REST/WebSocket app (:class:`AuthMiddleware`) and the viser view (its per-client unlock).

* Bound to a loopback address (127.0.0.1, the default) with no token configured: no token is
  needed — the lab user on the boat's laptop.
* Bound to any other address, or a token configured (``USV_CONSOLE_TOKEN``, else
  ``[server] token``): every request that changes anything needs ``Authorization: Bearer
  <token>``; without it, or with a wrong one, 401 and nothing changes.  Bound elsewhere with no
  token configured, one is generated (:func:`secrets.token_urlsafe`) and printed at start.
* Reads (GET, the telemetry WebSocket) stay open while ``read_open`` (the default); otherwise
  the ``/api/...`` reads need the token too (WebSocket: the header or ``?token=``).
* Whatever the token: a browser request that changes anything, and every WebSocket, must come
  from the console's own pages (``Origin`` = the host:port it was sent to, or the viewer's /
  API's other port); a foreign Origin gets 403 (WebSocket: refused, code 1008).  Scripts send
  no Origin and are let through.  Bound to loopback, the Origin must also be a loopback name,
  so a page of another site cannot reach the console by DNS re-binding.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import logging
import os
import re
import secrets
from dataclasses import dataclass
from typing import Any, Callable, Mapping
from urllib.parse import parse_qs, urlsplit

TOKEN_ENV = "USV_CONSOLE_TOKEN"
"""Environment variable with the token; it wins over ``[server] token``."""
MIN_TOKEN_CHARS = 16
"""Shortest token accepted from the environment or the configuration."""
GENERATED_TOKEN_BYTES = 32
"""Random bytes of a generated token (43 URL-safe characters)."""
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
"""HTTP methods that change nothing; every other method is a command."""
OPEN_COMMANDS = frozenset({("POST", "/api/stop")})
"""Commands that need no token: the emergency STOP. Like the red button on the boat, anyone
who can reach the console may press it; it can only zero the thrusters, and going on again
(resume, a new goal) needs the token (docs/security.md). The Origin check still applies."""
READ_PREFIXES = ("/api/",)
"""Reads under these paths need the token when ``read_open`` is false (the landing page,
``/healthz`` and the OpenAPI pages stay open)."""
REALM = "usv-console"
_HTTP_METHODS = frozenset({"GET", "HEAD", "OPTIONS", "POST", "PUT", "PATCH", "DELETE", "TRACE"})


_TOKEN_IN_TEXT = re.compile(r"(?i)(token=|bearer\s+)[^\s&\"'<>]+")


def redact_text(text: str) -> str:
    """``text`` with every ``token=…`` (a query string) and ``Bearer …`` value replaced."""
    return _TOKEN_IN_TEXT.sub(r"\1<redacted>", text)


class RedactTokens(logging.Filter):
    """A logging filter that rewrites a record whose message carries a token: uvicorn logs
    a WebSocket handshake with its query string (``/api/telemetry?token=…``), right or
    wrong guesses alike, and a token must never reach a log line."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            msg = record.getMessage()
        except Exception:  # noqa: BLE001 - a malformed record is logging's business
            return True
        clean = redact_text(msg)
        if clean != msg:
            record.msg, record.args = clean, ()
        return True


LOGGERS_TO_REDACT = ("uvicorn", "uvicorn.error", "uvicorn.access", "websockets.server")


def install_log_redaction() -> None:
    """Put :class:`RedactTokens` on the web server's loggers (once; idempotent)."""
    for name in LOGGERS_TO_REDACT:
        lg = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in lg.filters):
            lg.addFilter(RedactTokens())


class AuthConfigError(ValueError):
    """A token from the environment or the configuration is unusable (the message says why)."""


# ------------------------------------------------------------------------------ host names
def is_loopback(host: str | None) -> bool:
    """True for a loopback address or name: 127.0.0.0/8, ::1, ``localhost``, ``*.localhost``.
    The wildcard addresses ("", 0.0.0.0, ::) and every other name are not loopback."""
    if host is None:
        return False
    h = host.strip().lower().rstrip(".")
    if h.startswith("[") and h.endswith("]"):
        h = h[1:-1]
    if h == "localhost" or h.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def generate_token() -> str:
    return secrets.token_urlsafe(GENERATED_TOKEN_BYTES)


def check_token_text(token: str, where: str) -> str:
    """``token`` stripped, or :class:`AuthConfigError` when it is too short or has spaces."""
    t = token.strip()
    if len(t) < MIN_TOKEN_CHARS:
        raise AuthConfigError(f"{where}: a console token needs at least {MIN_TOKEN_CHARS} "
                              f"characters (got {len(t)}); e.g. python3 -c 'import secrets; "
                              f"print(secrets.token_urlsafe(32))'")
    if any(c.isspace() for c in t) or not t.isprintable():
        raise AuthConfigError(f"{where}: a console token may not contain spaces or control "
                              "characters")
    return t


# ------------------------------------------------------------------------------ the policy
@dataclass(frozen=True)
class AuthPolicy:
    """What the console asks of a client.  The default (no token) is the loopback console."""

    token: str | None = dataclasses.field(default=None, repr=False)
    """The bearer token; None: no token is needed."""
    read_open: bool = True
    """Reads (GET ``/api/...``, the telemetry WebSocket, the viewer) without the token."""
    generated: bool = False
    """The token was generated at start (and printed), not configured."""
    loopback_origins: bool = False
    """Browser requests must come from a loopback name (the console is bound to loopback)."""
    ports: tuple[int, ...] = ()
    """The console's ports (API, viewer): a page of one may talk to the other."""
    bind_host: str = "127.0.0.1"

    @property
    def required(self) -> bool:
        return self.token is not None

    def check(self, presented: str | None) -> bool:
        """True when no token is needed, or ``presented`` is the token (constant time)."""
        if self.token is None:
            return True
        if not presented:
            return False
        return secrets.compare_digest(presented.encode("utf-8"), self.token.encode("utf-8"))

    def origin_allowed(self, origin: str | None, host_header: str | None,
                       scheme: str = "http") -> bool:
        """Same-origin check of a browser request.  No ``Origin`` (a script): allowed.
        Otherwise the Origin's host must be the one the request was sent to (``Host``) and its
        port that port or another of the console's :attr:`ports`."""
        if origin is None:
            return True
        o = _origin_hostport(origin)
        h = _host_hostport(host_header, scheme)
        if o is None or h is None:
            return False
        if o[0] != h[0]:
            return False
        if o[1] != h[1] and o[1] not in self.ports:
            return False
        return not self.loopback_origins or is_loopback(o[0])


def _default_port(scheme: str) -> int:
    return 443 if scheme in ("https", "wss") else 80


def _origin_hostport(origin: str) -> tuple[str, int] | None:
    origin = origin.strip()
    if origin.lower() == "null":
        return None  # sandboxed frames, file:// pages
    try:
        u = urlsplit(origin)
        port = u.port
    except ValueError:
        return None
    if u.scheme not in ("http", "https") or not u.hostname:
        return None
    return u.hostname.lower(), port if port is not None else _default_port(u.scheme)


def _host_hostport(host: str | None, scheme: str) -> tuple[str, int] | None:
    if not host:
        return None
    try:
        u = urlsplit("//" + host.strip())
        port = u.port
    except ValueError:
        return None
    if not u.hostname:
        return None
    return u.hostname.lower(), port if port is not None else _default_port(scheme)


def decide_auth(host: str, *, configured: str = "", read_open: bool = True,
                env: Mapping[str, str] | None = None) -> AuthPolicy:
    """The policy of a console bound to ``host``.

    The token comes from ``env[USV_CONSOLE_TOKEN]`` (default: the process environment), else
    ``configured`` (``[server] token``); a configured token is always required.  With none,
    a loopback console needs no token and any other one gets a generated token
    (``generated=True``; the caller prints it)."""
    env = os.environ if env is None else env
    token: str | None = None
    from_env = env.get(TOKEN_ENV, "")
    if from_env.strip():
        token = check_token_text(from_env, TOKEN_ENV)
    elif configured.strip():
        token = check_token_text(configured, "server.token")
    loopback = is_loopback(host)
    generated = False
    if token is None and not loopback:
        token, generated = generate_token(), True
    return AuthPolicy(token=token, read_open=bool(read_open), generated=generated,
                      loopback_origins=loopback, bind_host=host)


def bearer_token(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header value, else None."""
    if not authorization:
        return None
    scheme, _, value = authorization.strip().partition(" ")
    if scheme.lower() != "bearer":
        return None
    value = value.strip()
    return value or None


# ------------------------------------------------------------------------------ middleware
def _headers(scope: Mapping[str, Any]) -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in scope.get("headers", ()):
        name = k.decode("latin-1").lower()
        if name not in out:  # the first of repeated headers
            out[name] = v.decode("latin-1")
    return out


MISSING_TOKEN = ("this console needs a token to {what}: send the header "
                 "'Authorization: Bearer <token>' (docs/security.md)")
WRONG_TOKEN = "wrong token"
FOREIGN_HOST = ("Host {host!r} is not this console: a console on loopback answers only to "
                "localhost, 127.0.0.1 or [::1] (a DNS-rebinding guard, docs/security.md)")
FOREIGN_ORIGIN = ("cross-origin request refused: Origin {origin!r} is not this console "
                  "(docs/security.md)")


class AuthMiddleware:
    """Pure ASGI: the token and Origin checks before any routing or body parsing, so a refused
    request never reaches a command and changes nothing.  Commands are recognised by method
    (anything but GET/HEAD/OPTIONS), so a new route cannot be left unprotected."""

    def __init__(self, app: Any, policy: AuthPolicy) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        kind = scope["type"]
        if kind == "http":
            refusal = self._http_refusal(scope)
            if refusal is not None:
                await _send_http(send, *refusal)
                return
        elif kind == "websocket":
            refusal = self._ws_refusal(scope)
            if refusal is not None:
                msg = await receive()  # websocket.connect, then refuse the handshake
                if msg.get("type") == "websocket.connect":
                    await _deny_ws(scope, send, *refusal)
                return
        await self.app(scope, receive, send)

    def _host_refusal(self, h: dict[str, str]) -> tuple[int, str, dict[str, str]] | None:
        """A loopback console refuses every request (reads too) whose ``Host`` is another
        name: a page of ``rebind.attacker.example`` re-pointed at 127.0.0.1 is same-origin to
        the browser, so only the Host it sends gives it away. No Host (HTTP/1.0, a script):
        allowed (DNS rebinding needs a browser, and every browser sends one)."""
        host = h.get("host")
        if not self.policy.loopback_origins or host is None:
            return None
        hp = _host_hostport(host, "http")
        if hp is not None and is_loopback(hp[0]):
            return None
        return 403, FOREIGN_HOST.format(host=host[:100]), {}

    def _http_refusal(self, scope: dict) -> tuple[int, str, dict[str, str]] | None:
        p = self.policy
        h = _headers(scope)
        refusal = self._host_refusal(h)
        if refusal is not None:
            return refusal
        command = scope["method"] not in SAFE_METHODS
        if command and not p.origin_allowed(h.get("origin"), h.get("host"),
                                            scope.get("scheme", "http")):
            return 403, FOREIGN_ORIGIN.format(origin=h.get("origin")), {}
        if not p.required or (scope["method"], scope["path"]) in OPEN_COMMANDS:
            return None
        if not command and (p.read_open or not scope["path"].startswith(READ_PREFIXES)):
            return None
        return self._token_refusal(bearer_token(h.get("authorization")),
                                   "send commands" if command else "read its state")

    def _ws_refusal(self, scope: dict) -> tuple[int, str, dict[str, str]] | None:
        p = self.policy
        h = _headers(scope)
        refusal = self._host_refusal(h)
        if refusal is not None:
            return refusal
        if not p.origin_allowed(h.get("origin"), h.get("host"), scope.get("scheme", "ws")):
            return 403, FOREIGN_ORIGIN.format(origin=h.get("origin")), {}
        if not p.required or p.read_open:
            return None
        tok = bearer_token(h.get("authorization"))
        if tok is None:
            q = parse_qs(scope.get("query_string", b"").decode("latin-1"))
            tok = (q.get("token") or [None])[-1]
        return self._token_refusal(tok, "stream telemetry (or pass ?token=)")

    def _token_refusal(self, tok: str | None, what: str) -> tuple[int, str, dict[str, str]] | None:
        if tok is None:
            return 401, MISSING_TOKEN.format(what=what), {
                "www-authenticate": f'Bearer realm="{REALM}"'}
        if not self.policy.check(tok):
            return 401, WRONG_TOKEN, {
                "www-authenticate": f'Bearer realm="{REALM}", error="invalid_token"'}
        return None


def _body(detail: str) -> bytes:
    return json.dumps({"detail": detail}, ensure_ascii=False).encode("utf-8")


async def _send_http(send: Callable, status: int, detail: str, headers: dict[str, str]) -> None:
    body = _body(detail)
    hdrs = [(b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode("ascii"))]
    hdrs += [(k.encode("latin-1"), v.encode("latin-1")) for k, v in headers.items()]
    await send({"type": "http.response.start", "status": status, "headers": hdrs})
    await send({"type": "http.response.body", "body": body})


async def _deny_ws(scope: dict, send: Callable, status: int, detail: str,
                   headers: dict[str, str]) -> None:
    """Refuse a WebSocket handshake: an HTTP ``status`` response where the server supports
    the ASGI denial-response extension, else close code 1008 (the server answers 403)."""
    if "websocket.http.response" in (scope.get("extensions") or {}):
        body = _body(detail)
        hdrs = [(b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode("ascii"))]
        hdrs += [(k.encode("latin-1"), v.encode("latin-1")) for k, v in headers.items()]
        await send({"type": "websocket.http.response.start", "status": status, "headers": hdrs})
        await send({"type": "websocket.http.response.body", "body": body, "more_body": False})
    else:
        await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})


def add_openapi_security(app: Any, policy: AuthPolicy) -> None:
    """Declare the bearer token in the OpenAPI schema (the /docs "Authorize" button sends it)
    on every operation that needs it, and the middleware's 403 (a foreign ``Origin`` on a
    command; a foreign ``Host`` on a loopback console) on every operation."""
    build = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = build()
        for ops in schema.get("paths", {}).values():
            for method, op in ops.items():
                if isinstance(op, dict) and method.upper() in _HTTP_METHODS:
                    op.setdefault("responses", {}).setdefault("403", {
                        "description": "Refused before routing: a command from a foreign "
                                       "Origin, or a foreign Host on a loopback console"})
        if not policy.required:
            app.openapi_schema = schema
            return schema
        schema.setdefault("components", {}).setdefault("securitySchemes", {})["bearer"] = {
            "type": "http", "scheme": "bearer",
            "description": "The console token (printed at start when generated)"}
        for path, ops in schema.get("paths", {}).items():
            for method, op in ops.items():
                if not isinstance(op, dict) or method.upper() not in _HTTP_METHODS:
                    continue
                command = method.upper() not in SAFE_METHODS
                if command or (not policy.read_open and path.startswith(READ_PREFIXES)):
                    op["security"] = [{"bearer": []}]
                    op.setdefault("responses", {})["401"] = {
                        "description": "Missing or wrong token"}
        app.openapi_schema = schema
        return schema

    app.openapi = openapi


__all__ = ["AuthConfigError", "AuthMiddleware", "AuthPolicy", "MIN_TOKEN_CHARS", "SAFE_METHODS",
           "TOKEN_ENV", "add_openapi_security", "bearer_token", "decide_auth", "generate_token",
           "is_loopback"]
