"""Qualisys motion capture over the official ``qtm-rt`` SDK (thesis ch. 4.3, 6.5.2).

:class:`QualisysClient` runs the SDK (asyncio) in a daemon thread with its own event loop,
streams the 6D component of one rigid body and hands :class:`MocapSample` s to the GNC loop
through a bounded queue. The caller's thread never waits on the network: ``drain()``,
``latest()``, ``status`` and ``health()`` only read memory under a lock that is never held
across I/O.

Session (QTM RT protocol, little-endian port 22223 by default; see ``docs/qualisys.md``):

1. ``qtm_rt.connect`` (TCP, the welcome message, ``Version <version>``); it returns None on
   failure, the reason is taken from the SDK's log record and shown in :attr:`status`;
2. ``QTMVersion`` (informational), ``GetParameters 6D`` → XML → body names, in the order of
   the bodies in the 6D data packets; the wanted ``body`` must be among them;
3. ``StreamFrames <frames> 6D``; each data packet is converted in the SDK's callback.

Any failure (refused, timeout, body missing, server closing the connection) ends the session,
is reported in ``status``/``health()["error"]``, and a new session starts ``reconnect_s``
later, for as long as the client runs.

Frame convention. QTM's lab frame is z up; the project's world frame is z down (DESIGN §2).
The map is the rotation by π about the x axis, ``T = diag(1, -1, -1)``: a position
``p_w = T p_q``, an attitude ``R_w = T R_q T``, hence ``x = x_q``, ``y = -y_q`` and
``ψ = -yaw_q`` with ``yaw_q = atan2(R_q[1, 0], R_q[0, 0])``. In the 6D packet the nine floats
of ``R_q`` are column-major (``R_q[i, j] = m[3 j + i]``), so ``yaw_q = atan2(m[1], m[0])``.
Millimetres become metres. Aligning this frame with the map frame is the navigation code's job
(thesis 5.1.3), not this module's. An untracked body (QTM sends NaN) gives ``pose = None``.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from console.clocks import start_thread
from console.gnc.angles import ssa

try:  # the SDK is a hard dependency of the hardware backend only
    import qtm_rt
    from qtm_rt import QRTCommandException
except ImportError:  # pragma: no cover - exercised only without the package
    qtm_rt = None
    QRTCommandException = Exception  # type: ignore[misc,assignment]

DEFAULT_PORT = 22223
DEFAULT_VERSION = "1.25"

__all__ = [
    "DEFAULT_PORT",
    "MocapSample",
    "QualisysClient",
    "QualisysError",
    "parse_6d_bodies",
    "qtm_to_world",
]


class QualisysError(Exception):
    """Bad arguments or a malformed QTM answer (never raised from the streaming thread)."""


@dataclass(frozen=True)
class MocapSample:
    """One 6D frame of the tracked body.

    ``t_host``: ``time.monotonic()`` when the packet was decoded [s]; ``frame_number`` and
    ``t_qtm_s`` (the packet's µs timestamp / 1e6) come from QTM; ``pose`` = ``[x, y, ψ]`` in
    the world frame [m, m, rad], or None when QTM could not track the body.
    """

    t_host: float
    frame_number: int
    t_qtm_s: float
    pose: np.ndarray | None


# --------------------------------------------------------------------------------------
# Conversions (pure)
# --------------------------------------------------------------------------------------
def qtm_to_world(position_mm: Sequence[float], matrix: Sequence[float]) -> np.ndarray | None:
    """QTM 6D body (position [mm], 9 rotation floats column-major) → ``[x, y, ψ]`` world.

    None when the body is untracked (any NaN/inf among x, y or the two matrix elements used).
    """
    if len(matrix) != 9:
        raise QualisysError(f"6D rotation must have 9 elements, got {len(matrix)}")
    xq, yq = float(position_mm[0]), float(position_mm[1])
    r00, r10 = float(matrix[0]), float(matrix[1])  # column-major: m[0] = R00, m[1] = R10
    if not all(math.isfinite(v) for v in (xq, yq, r00, r10)):
        return None
    if r00 == 0.0 and r10 == 0.0:  # degenerate (body x axis vertical): no heading
        return None
    yaw_q = math.atan2(r10, r00)
    return np.array([xq * 1e-3, -yq * 1e-3, ssa(-yaw_q)])


def parse_6d_bodies(xml: str | bytes) -> list[str]:
    """Body names of a ``GetParameters 6D`` answer, in data-packet order.

    Accepts the layout of protocol 1.21+ (``<The_6D><Body><Name>``) and the older one that
    also carries a ``<Bodies>`` count; the index of a name here is its index in the 6D
    component. Raises :class:`QualisysError` if the XML is malformed or has no 6D section.
    """
    if isinstance(xml, (bytes, bytearray)):
        xml = bytes(xml).rstrip(b"\0").decode("utf-8", errors="replace")
    try:
        root = ET.fromstring(xml.strip())
    except ET.ParseError as e:
        raise QualisysError(f"GetParameters 6D: malformed XML ({e})") from e
    six = root if root.tag == "The_6D" else root.find("The_6D")
    if six is None:
        raise QualisysError(
            f"GetParameters 6D: no <The_6D> section in the answer (root <{root.tag}>)")
    names = []
    for body in six.findall("Body"):
        name = body.find("Name")
        names.append((name.text or "").strip() if name is not None else "")
    return names


# --------------------------------------------------------------------------------------
# SDK error capture: qtm_rt.connect() logs the reason and returns None
# --------------------------------------------------------------------------------------
class _SdkErrorTap(logging.Handler):
    """Keeps the last ERROR record ``msg`` of the ``qtm_rt`` logger per thread (no output)."""

    def __init__(self) -> None:
        super().__init__(level=logging.ERROR)
        self._last: dict[int, Any] = {}
        self._lock_tap = threading.Lock()

    def emit(self, record: logging.LogRecord) -> None:
        with self._lock_tap:
            self._last[record.thread] = record.msg

    def take(self, thread_id: int) -> Any:
        with self._lock_tap:
            return self._last.pop(thread_id, None)


_TAP: _SdkErrorTap | None = None
_TAP_LOCK = threading.Lock()


def _sdk_tap() -> _SdkErrorTap:
    global _TAP
    with _TAP_LOCK:
        if _TAP is None:
            _TAP = _SdkErrorTap()
            logging.getLogger("qtm_rt").addHandler(_TAP)
        return _TAP


def _describe_connect_failure(reason: Any, addr: str, version: str) -> str:
    if isinstance(reason, ConnectionRefusedError):
        return f"connection refused by {addr} (is QTM running, RT server on that port?)"
    if isinstance(reason, (TimeoutError, asyncio.TimeoutError)):
        return f"connect to {addr} timed out"
    if isinstance(reason, OSError):
        return f"cannot connect to {addr}: {reason}"
    if isinstance(reason, QRTCommandException):
        value = getattr(reason, "value", reason)
        if isinstance(value, bytes):
            value = value.decode("utf-8", errors="replace")
        return f"QTM at {addr} refused RT protocol version {version}: {value}"
    if reason is not None:
        return f"cannot connect to {addr}: {reason}"
    return f"cannot connect to {addr} (qtm_rt.connect returned None)"


class _Lost(Exception):
    """The TCP connection closed while a command was pending."""


# --------------------------------------------------------------------------------------
# Client
# --------------------------------------------------------------------------------------
class QualisysClient:
    """Stream one QTM 6D body; reconnects by itself. See the module docstring.

    ``frames`` is the StreamFrames rate argument (``"allframes"``, ``"frequency:50"``,
    ``"frequencydivisor:2"``). ``queue_len`` bounds the sample queue: when the consumer
    falls behind, the oldest samples are dropped and counted (``health()["dropped"]``).
    """

    def __init__(self, host: str, port: int = DEFAULT_PORT, body: str | None = None, *,
                 version: str = DEFAULT_VERSION, timeout_s: float = 2.0,
                 reconnect_s: float = 1.0, frames: str = "allframes",
                 queue_len: int = 256, rt_priority: int = 0) -> None:
        if not body or not isinstance(body, str):
            raise QualisysError("QualisysClient needs the name of the QTM 6D body to track")
        if not timeout_s > 0 or not reconnect_s >= 0:
            raise QualisysError(
                f"timeout_s must be > 0 and reconnect_s >= 0, got {timeout_s}, {reconnect_s}")
        if queue_len < 1:
            raise QualisysError(f"queue_len must be >= 1, got {queue_len}")
        self.host = str(host)
        self.port = int(port)
        self.body = body
        self.version = str(version)
        self.timeout_s = float(timeout_s)
        self.reconnect_s = float(reconnect_s)
        self.frames_arg = str(frames)
        self.queue_len = int(queue_len)
        self.rt_priority = int(rt_priority)
        """SCHED_FIFO priority of the streaming thread (0: normal), see clocks.device_priority."""

        self._lock = threading.Lock()
        self._queue: collections.deque[MocapSample] = collections.deque()
        self._latest: MocapSample | None = None
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        self._ready = threading.Event()
        self._reset_counters()

    def _reset_counters(self) -> None:
        self._state = "stopped"
        self._connected = False
        self._error: str | None = None
        self._frames = 0
        self._dropped = 0
        self._untracked = 0
        self._bad_packets = 0
        self._connections = 0
        self._attempts = 0
        self._bodies: list[str] = []
        self._index: int | None = None
        self._qtm_version: str | None = None
        self._last_frame_host: float | None = None
        self._last_frame_number: int | None = None

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    # ---- lifecycle
    def start(self) -> "QualisysClient":
        """Start the streaming thread (no-op if it runs). Returns immediately."""
        if self._thread is not None and self._thread.is_alive():
            return self
        if qtm_rt is None:  # pragma: no cover
            raise QualisysError("the qtm-rt package is not installed (pip install qtm-rt)")
        with self._lock:
            self._queue.clear()
            self._latest = None
            self._reset_counters()
            self._state = "starting"
        self._ready.clear()
        self._thread = start_thread(self._thread_main, name="qualisys-client",
                                    rt_priority=self.rt_priority)
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop streaming, close the connection and end the thread (bounded wait)."""
        th = self._thread
        if th is None:
            return
        self._ready.wait(timeout=timeout_s)
        loop, task = self._loop, self._task
        if loop is not None and task is not None:
            try:
                loop.call_soon_threadsafe(task.cancel)
            except RuntimeError:  # loop already closed
                pass
        th.join(timeout=timeout_s)
        self._thread = None
        with self._lock:
            self._connected = False
            self._state = "stopped"

    def __enter__(self) -> "QualisysClient":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ---- consumer API (never blocks on I/O)
    def drain(self) -> list[MocapSample]:
        """Every sample received since the previous call, oldest first."""
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def latest(self) -> MocapSample | None:
        """The newest sample (tracked or not), or None before the first frame."""
        return self._latest

    @property
    def connected(self) -> bool:
        return self._connected

    def health(self) -> dict:
        now = time.monotonic()
        with self._lock:
            last = self._last_frame_host
            return {
                "connected": self._connected,
                "state": self._state,
                "last_frame_age_s": None if last is None else now - last,
                "frames": self._frames,
                "dropped": self._dropped,
                "untracked": self._untracked,
                "bad_packets": self._bad_packets,
                "reconnects": max(0, self._connections - 1),
                "attempts": self._attempts,
                "error": self._error,
                "host": self.host,
                "port": self.port,
                "body": self.body,
                "body_index": self._index,
                "bodies": list(self._bodies),
                "qtm_version": self._qtm_version,
                "last_frame_number": self._last_frame_number,
            }

    @property
    def status(self) -> str:
        """One line for the operator."""
        h = self.health()
        st = h["state"]
        if st == "streaming":
            age = h["last_frame_age_s"]
            age_txt = "no frame yet" if age is None else f"last frame {age:.2f} s ago"
            return (f"streaming 6D body {self.body!r} (index {h['body_index']} of "
                    f"{len(h['bodies'])}) from QTM at {self.address}: {h['frames']} frames, "
                    f"{h['untracked']} untracked, {age_txt}")
        if st in ("starting", "connecting", "configuring"):
            txt = f"{st} to QTM at {self.address}" if st == "connecting" else \
                f"{st} (QTM at {self.address})"
            return txt + (f"; last error: {h['error']}" if h["error"] else "")
        if st == "waiting":
            return (f"disconnected: {h['error'] or 'not connected'}; "
                    f"retrying every {self.reconnect_s:g} s")
        return f"{st}" + (f": {h['error']}" if h["error"] else "")

    # ---- streaming thread
    def _thread_main(self) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        self._loop = loop
        self._task = loop.create_task(self._run())
        self._ready.set()
        try:
            loop.run_until_complete(self._task)
        except asyncio.CancelledError:
            pass
        except Exception as e:  # pragma: no cover - _run catches everything it expects
            self._set(state="failed", error=f"internal error in the QTM client: {e!r}",
                      connected=False)
        finally:
            try:
                pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
                for t in pending:
                    t.cancel()
                if pending:
                    loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
                loop.run_until_complete(asyncio.sleep(0))  # let transports close
                loop.run_until_complete(loop.shutdown_asyncgens())
            finally:
                loop.close()
                self._loop = None

    def _set(self, **kw) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self, "_" + k, v)

    async def _run(self) -> None:
        tap = _sdk_tap()
        while True:
            self._set(state="connecting", attempts=self._attempts + 1)
            try:
                await self._session(tap)
            except asyncio.CancelledError:
                raise
            except Exception as e:  # never let the thread die on a surprise
                self._set(error=f"QTM session failed: {e!r}")
            self._set(state="waiting", connected=False, index=None)
            await asyncio.sleep(self.reconnect_s)

    async def _call(self, aw, lost: asyncio.Event, what: str):
        """Await an SDK command, but give up when the connection drops or times out."""
        task = asyncio.ensure_future(aw)
        waiter = asyncio.ensure_future(lost.wait())
        try:
            done, _ = await asyncio.wait({task, waiter}, timeout=self.timeout_s,
                                         return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()
        if task in done:
            return task.result()
        task.cancel()
        if waiter in done:
            raise _Lost(f"connection closed during {what}")
        raise asyncio.TimeoutError(f"no answer to {what} within {self.timeout_s:g} s")

    async def _session(self, tap: _SdkErrorTap) -> None:
        loop = asyncio.get_running_loop()
        lost = asyncio.Event()
        lost_exc: list[BaseException | None] = []

        def on_disconnect(exc: BaseException | None) -> None:
            lost_exc.append(exc)
            lost.set()

        me = threading.get_ident()
        tap.take(me)
        try:
            conn = await asyncio.wait_for(
                qtm_rt.connect(self.host, self.port, version=self.version,
                               on_disconnect=on_disconnect, timeout=self.timeout_s, loop=loop),
                timeout=self.timeout_s)
        except asyncio.TimeoutError:
            self._set(error=f"no answer from {self.address} within {self.timeout_s:g} s "
                            f"(TCP connect or 'Version {self.version}')")
            return
        if conn is None:
            self._set(error=_describe_connect_failure(tap.take(me), self.address, self.version))
            return
        with self._lock:
            self._connections += 1
            self._connected = True
            self._state = "configuring"
        try:
            await self._configure_and_stream(conn, lost)
            if self._state != "streaming":
                return  # configuration failed; error already set
            await lost.wait()
            exc = lost_exc[0] if lost_exc else None
            self._set(connected=False, state="waiting",
                      error=f"connection to QTM at {self.address} lost: "
                            f"{exc if exc is not None else 'server closed the connection'}")
        except _Lost as e:
            self._set(connected=False, error=f"QTM at {self.address}: {e}")
        except asyncio.TimeoutError as e:
            self._set(error=f"QTM at {self.address}: {e or 'command timed out'}")
        except QRTCommandException as e:
            self._set(error=f"QTM at {self.address} answered with an error: {_text(e)}")
        except QualisysError as e:
            self._set(error=str(e))
        finally:
            if conn.has_transport():
                try:
                    await conn.stream_frames_stop()
                except Exception:
                    pass
                try:
                    conn.disconnect()
                except Exception:
                    pass
            self._set(connected=False)

    async def _configure_and_stream(self, conn, lost: asyncio.Event) -> None:
        try:
            ver = await self._call(conn.qtm_version(), lost, "QTMVersion")
            self._set(qtm_version=_text(ver))
        except (QRTCommandException, asyncio.TimeoutError):
            pass  # informational only
        xml = await self._call(conn.get_parameters(parameters=["6d"]), lost, "GetParameters 6D")
        names = parse_6d_bodies(xml)
        self._set(bodies=names)
        if self.body not in names:
            listed = ", ".join(repr(n) for n in names) if names else "none"
            self._set(error=f"body {self.body!r} is not a 6D body of QTM at {self.address}; "
                            f"available: {listed}")
            return
        self._set(index=names.index(self.body))
        try:
            await self._call(conn.stream_frames(frames=self.frames_arg, components=["6d"],
                                                on_packet=self._on_packet),
                             lost, "StreamFrames")
        except asyncio.TimeoutError:
            # QTM answers StreamFrames with the first frame; none yet is not an error (an
            # idle QTM, a paused simulator): the SDK keeps delivering frames when they come.
            pass
        self._set(state="streaming", error=None)

    def _on_packet(self, packet) -> None:
        """SDK callback, in the streaming thread: must never raise (it would kill the link)."""
        t_host = time.monotonic()
        try:
            comp = packet.get_6d()
            idx = self._index
            if comp is None or idx is None:
                self._set(bad_packets=self._bad_packets + 1)
                return
            info, bodies = comp
            if idx >= len(bodies):
                with self._lock:
                    self._bad_packets += 1
                    self._error = (f"6D packet has {len(bodies)} bodies, expected body "
                                   f"{self.body!r} at index {idx}")
                return
            position, rotation = bodies[idx]
            pose = qtm_to_world(position, rotation.matrix)
            sample = MocapSample(t_host=t_host, frame_number=int(packet.framenumber),
                                 t_qtm_s=packet.timestamp * 1e-6, pose=pose)
        except Exception as e:
            with self._lock:
                self._bad_packets += 1
                self._error = f"undecodable 6D packet: {e!r}"
            return
        with self._lock:
            if len(self._queue) >= self.queue_len:
                self._queue.popleft()
                self._dropped += 1
            self._queue.append(sample)
            self._latest = sample
            self._frames += 1
            if pose is None:
                self._untracked += 1
            self._last_frame_host = t_host
            self._last_frame_number = sample.frame_number


def _text(v: Any) -> str:
    v = getattr(v, "value", v)
    if isinstance(v, (bytes, bytearray)):
        return bytes(v).rstrip(b"\0").decode("utf-8", errors="replace")
    return str(v)
