"""``serve --foxglove PORT``: the running console as a live Foxglove data source (issue 21
item 7), through `foxglove-sdk <https://pypi.org/project/foxglove-sdk/>`_'s WebSocket server
(protocol ``foxglove.sdk.v1``, the successor of ``foxglove.websocket.v1``; extra ``foxglove``).

The channels are those of a recording (console/recording/writer.py: the same topics, the same
JSON messages and schemas, ``/scene`` included), made by the recorder's own code: a
:class:`FoxgloveFeed` is a :class:`~console.recording.writer.Recorder` whose "file" is the
SDK's channels.  A poller thread reads the loop's published snapshots (never the loop's
thread) at up to :data:`POLL_HZ` and hands them to the feed, and only while a client is
subscribed to something: with nobody watching, the feed costs nothing.

Access (docs/security.md): the stream is read-only (no client publishing, no services, no
parameters), and the Foxglove protocol has no login.  On a loopback address the SDK's server
listens on the port itself, open like the viewer.  On any other address it listens on
127.0.0.1 only, and a gate on ``host:PORT`` lets a connection through to it only with the
console's token (``ws://HOST:PORT/?token=TOKEN``, or ``Authorization: Bearer TOKEN``); a
console off loopback always has one (console/api/auth.py).
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import threading
import time
from typing import Any
from urllib.parse import parse_qs, urlsplit

from console.api.auth import AuthPolicy, bearer_token, is_loopback
from console.recording.writer import CHANNELS, SCHEMAS, Recorder

__all__ = ["FoxgloveError", "FoxgloveFeed", "FoxgloveLive", "SUBPROTOCOL"]

log = logging.getLogger(__name__)

SUBPROTOCOL = "foxglove.sdk.v1"
"""The WebSocket subprotocol foxglove-sdk 0.30's server speaks (the successor of
``foxglove.websocket.v1``, same messages; the gate takes either from a client)."""
POLL_HZ = 20.0
"""Most control ticks per second the live feed sends (the loop runs 50 Hz; a viewer needs
less, and every message costs the loop's interpreter lock some time)."""
RESEND_S = 1.0
"""``/config`` and the static ``viewer`` frame are sent again this often (wall time), so a
client that connects late has the frame tree."""


class FoxgloveError(RuntimeError):
    """The live Foxglove server cannot start (the extra is missing, the port is taken)."""


class _SdkWriter:
    """The part of ``mcap.writer.Writer`` the recorder uses, onto foxglove-sdk channels."""

    def __init__(self, channels: dict[int, Any]) -> None:
        self.channels = channels

    def add_message(self, *, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int) -> None:
        self.channels[channel_id].log(data, log_time=log_time)

    def add_metadata(self, name: str, data: dict) -> None:  # no metadata records live
        pass

    def finish(self) -> None:
        for ch in self.channels.values():
            ch.close()

    def close(self) -> None:  # stands in for the recorder's file
        pass


class FoxgloveFeed(Recorder):
    """The recorder's channels, written to foxglove-sdk channels of ``context``."""

    def __init__(self, config: Any, context: Any, *, run: dict | None = None) -> None:
        # pose_every=1: the poller already thins the control ticks to POLL_HZ
        super().__init__(os.devnull, config, run=run, queue_size=2_000, pose_every=1)
        self.pace = False          # not driven tick by tick: no pause over guidance ticks
        self._ctx = context
        self._resent = 0.0

    def _open(self) -> _SdkWriter:
        import foxglove

        schemas = {name: foxglove.Schema(name=name, encoding="jsonschema",
                                         data=json.dumps(s, separators=(",", ":")).encode())
                   for name, s in SCHEMAS.items()}
        chans = {}
        for i, c in enumerate(CHANNELS, start=1):
            chans[i] = foxglove.Channel(c.topic, schema=schemas[c.schema], message_encoding="json",
                                        context=self._ctx, metadata={"rate": c.rate})
            self._ch[c.topic] = i
        w = _SdkWriter(chans)
        self._file = w
        return w

    def _flush_due(self) -> None:  # nothing to flush: messages leave as they are logged
        now = time.monotonic()
        if now - self._resent >= RESEND_S and not self._header_due:
            self._resent = now
            self._header_due = True
            self._write_header()


class _Subscriptions:
    """foxglove-sdk ServerListener: how many channel subscriptions are open."""

    def __init__(self) -> None:
        self.n = 0
        self._lock = threading.Lock()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self.n += 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self.n = max(0, self.n - 1)


class FoxgloveLive:
    """The live server beside a :class:`console.live.runtime.ConsoleRuntime`."""

    def __init__(self, runtime: Any, *, host: str, port: int, auth: AuthPolicy | None = None
                 ) -> None:
        if not 0 <= int(port) <= 65535:
            raise FoxgloveError(f"--foxglove must be a port in [0, 65535], got {port}")
        try:
            import foxglove  # noqa: F401
        except ImportError:
            raise FoxgloveError("serve --foxglove needs foxglove-sdk: "
                                "pip install 'usv-console[foxglove]'") from None
        self.runtime = runtime
        self.auth = auth or AuthPolicy()
        self.host = host
        self.port = int(port)
        self.gated = not is_loopback(host)
        if self.gated and not self.auth.required:
            raise FoxgloveError(f"the Foxglove server on {host} (not loopback) needs the "
                                "console's token, and there is none")
        self.subs = _Subscriptions()
        self.server: Any = None
        self.feed: FoxgloveFeed | None = None
        self._stop = threading.Event()
        self._poller: threading.Thread | None = None
        self._gate: _Gate | None = None

    @property
    def url(self) -> str:
        h = "127.0.0.1" if self.host in ("0.0.0.0", "", "::") else self.host
        h = f"[{h}]" if ":" in h else h
        return f"ws://{h}:{self.port}" + ("/?token=<token>" if self.gated else "")

    def start(self) -> FoxgloveLive:
        import foxglove

        ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name="usv-console", host="127.0.0.1" if self.gated else self.host,
                port=0 if self.gated else self.port, context=ctx, server_listener=self.subs)
        except Exception as e:  # noqa: BLE001 - the SDK raises its own error types
            raise FoxgloveError(f"cannot start the Foxglove server on {self.host}:{self.port}: "
                                f"{e}") from None
        if self.gated:
            self._gate = _Gate(self.host, self.port, self.server.port, self.auth)
            try:
                self.port = self._gate.start()
            except OSError as e:
                self.server.stop()
                raise FoxgloveError(f"cannot listen on {self.host}:{self.port}: "
                                    f"{e.strerror or e}") from None
        else:
            self.port = int(self.server.port)
        rt = self.runtime
        self.feed = FoxgloveFeed(rt.config, ctx, run={"scenario": rt.scenario.name,
                                                      "live": True}).start()
        self._poller = threading.Thread(target=self._poll, name="foxglove-feed", daemon=True)
        self._poller.start()
        return self

    def _poll(self) -> None:
        last_t = None
        last_g = None
        period = 1.0 / POLL_HZ
        while not self._stop.wait(period):
            try:
                loop = self.runtime.loop
                snap = loop.snapshot
            except AttributeError:
                continue
            t = float(snap.t)
            if t == last_t:
                continue
            last_t = t
            if self.subs.n == 0:
                last_g = snap.guidance
                continue
            try:
                if snap.guidance is not last_g:
                    last_g = snap.guidance
                    self.feed.record_guidance(t, loop)
                eta = getattr(getattr(self.runtime.backend, "state", None), "eta", None)
                self.feed.record_control(t, loop, truth=eta)
            except Exception:  # noqa: BLE001 - a live view must never take the console down
                log.exception("foxglove feed")

    def stop(self) -> None:
        self._stop.set()
        if self._poller is not None:
            self._poller.join(2.0)
        if self.feed is not None:
            self.feed.close()
        if self._gate is not None:
            self._gate.stop()
        if self.server is not None:
            self.server.stop()


class _Gate:
    """``host:port`` -> the SDK's server on 127.0.0.1:``inner``, only with the token."""

    def __init__(self, host: str, port: int, inner: int, auth: AuthPolicy) -> None:
        self.host, self.port, self.inner, self.auth = host, port, int(inner), auth
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: Any = None

    def _allowed(self, request: Any) -> bool:
        q = parse_qs(urlsplit(request.path).query).get("token", [None])[0]
        return self.auth.check(q or bearer_token(request.headers.get("Authorization")))

    def start(self) -> int:
        from websockets.asyncio.server import serve

        ready = threading.Event()
        err: list[BaseException] = []

        def refuse(conn: Any, request: Any) -> Any:
            if self._allowed(request):
                return None
            return conn.respond(401, "usv-console: the Foxglove stream needs the console's token "
                                     "(ws://HOST:PORT/?token=TOKEN)\n")

        async def main() -> None:
            try:
                self._server = await serve(self._relay, self.host, self.port,
                                           subprotocols=[SUBPROTOCOL, "foxglove.websocket.v1"],
                                           process_request=refuse,
                                           max_size=None, compression=None)
            except OSError as e:
                err.append(e)
                ready.set()
                return
            self.port = int(next(iter(self._server.sockets)).getsockname()[1])
            ready.set()
            await self._server.wait_closed()

        def run() -> None:
            self._loop = asyncio.new_event_loop()
            self._loop.run_until_complete(main())

        self._thread = threading.Thread(target=run, name="foxglove-gate", daemon=True)
        self._thread.start()
        ready.wait(10.0)
        if err:
            raise err[0]
        return self.port

    async def _relay(self, conn: Any) -> None:
        from websockets.asyncio.client import connect

        async with connect(f"ws://127.0.0.1:{self.inner}", subprotocols=[SUBPROTOCOL],
                           max_size=None, compression=None) as up:
            async def pump(src: Any, dst: Any) -> None:
                async for m in src:
                    await dst.send(m)

            tasks = [asyncio.create_task(pump(conn, up)), asyncio.create_task(pump(up, conn))]
            _done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for p in pending:
                p.cancel()

    def stop(self) -> None:
        if self._loop is not None and self._server is not None:
            self._loop.call_soon_threadsafe(self._server.close)
        if self._thread is not None:
            self._thread.join(5.0)
