"""A QTM real-time server on loopback TCP, driven by the simulator (issue 7, Qualisys part).

The official ``qtm-rt`` client (and :class:`console.io.qualisys.QualisysClient` on top of it)
connects to :class:`QTMServer` as it would to Qualisys Track Manager. The subset of the QTM RT
protocol (little-endian framing, protocol version 1.x) spoken here:

* packet = ``<u32 size incl. header> <u32 type> <payload>``; types 0 Error, 1 Command, 2 XML,
  3 Data, 4 NoMoreData, 6 Event; string payloads end with a NUL;
* on connect: Command ``QTM RT Interface connected``;
* ``Version X.Y`` → ``Version set to X.Y`` (1.1 ≤ X.Y ≤ 1.26, else Error);
  ``QTMVersion``; ``ByteOrder`` → ``Byte order is little endian``; ``GetState`` /
  ``GetLastEvent`` → an Event packet with :attr:`QTMServer.state`; ``TakeControl`` /
  ``ReleaseControl``;
* ``GetParameters`` ``6D`` / ``General`` / ``All`` → XML in the form QTM 1.25 sends, listing
  this server's bodies (``All`` = General + 6D, the only sections emulated);
* ``GetCurrentFrame <components>`` → one Data packet (NoMoreData before the first frame);
* ``StreamFrames AllFrames|Frequency:N|FrequencyDivisor:N <components>`` → every published
  frame (Frequency / FrequencyDivisor thin them out per client); NoMoreData at once if no
  frame was ever published (QTM not measuring); ``StreamFrames Stop`` (no answer);
  components ``6D``, ``6DRes``, ``6DEuler``, ``6DEulerRes``; UDP streaming is refused;
* anything else → Error ``Parse error`` (SetParameters XML → Error as well).

:meth:`QTMServer.publish` takes world-frame poses ``(x, y, ψ)`` (z down, ψ clockwise seen
from above) and converts them into QTM's z-up lab frame, the inverse of the client's
convention: ``x_q = 1000 x``, ``y_q = -1000 y`` [mm], ``yaw_q = -ψ``, rotation matrix
``R_z(yaw_q)`` sent column-major. ``None`` (or a non-finite value) = untracked: NaN
everywhere, as QTM sends it.

Fault hooks: :meth:`drop_clients` (the server closes every connection and keeps listening),
:meth:`stop` then :meth:`start` again on the same port, untracked bodies via ``publish``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import math
import struct
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from console.clocks import start_thread

# packet types
P_ERROR = 0
P_COMMAND = 1
P_XML = 2
P_DATA = 3
P_NO_MORE_DATA = 4
P_EVENT = 6

# component types (QTM RT protocol)
C_6D = 5
C_6D_EULER = 6
C_6D_RES = 11
C_6D_EULER_RES = 12
COMPONENTS = {"6d": C_6D, "6dres": C_6D_RES, "6deuler": C_6D_EULER,
              "6deulerres": C_6D_EULER_RES}

# events (subset)
EVENT_CONNECTED = 1
EVENT_CONNECTION_CLOSED = 2
EVENT_CAPTURE_STARTED = 3
EVENT_CAPTURE_STOPPED = 4

WELCOME = "QTM RT Interface connected"
PARSE_ERROR = "Parse error"
MAX_MINOR = 26
MAX_PACKET = 1 << 20
MAX_WRITE_BUFFER = 4 << 20  # a client this far behind loses frames instead of memory

_HDR = struct.Struct("<II")
_DATA_HDR = struct.Struct("<qII")
_COMP_HDR = struct.Struct("<II")
_6D_INFO = struct.Struct("<ihh")

_COLORS = ((0, 255, 0), (0, 0, 255), (255, 0, 255), (255, 255, 0), (0, 255, 255), (127, 0, 0))


def packet(ptype: int, payload: bytes = b"") -> bytes:
    return _HDR.pack(_HDR.size + len(payload), ptype) + payload


def string_packet(ptype: int, text: str) -> bytes:
    return packet(ptype, text.encode("utf-8") + b"\0")


def world_to_qtm(pose, height_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World ``(x, y, ψ)`` → QTM position [mm] (3,) and rotation (9,) column-major.

    ``None``/non-finite → all NaN (untracked). ``height_m`` is the body height above the
    QTM origin (z up).
    """
    if pose is None:
        return np.full(3, np.nan), np.full(9, np.nan)
    x, y, psi = (float(v) for v in pose)
    if not all(math.isfinite(v) for v in (x, y, psi)):
        return np.full(3, np.nan), np.full(9, np.nan)
    yaw = -psi
    c, s = math.cos(yaw), math.sin(yaw)
    # R_q = [[c, -s, 0], [s, c, 0], [0, 0, 1]], columns one after the other
    mat = np.array([c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0])
    return np.array([1000.0 * x, -1000.0 * y, 1000.0 * height_m]), mat


@dataclass
class _Frame:
    number: int
    t_us: int
    pos: np.ndarray  # (n, 3) mm
    rot: np.ndarray  # (n, 9) column-major
    yaw_deg: np.ndarray  # (n,)
    tracked: np.ndarray  # (n,) bool
    _cache: dict = field(default_factory=dict)

    def component(self, ctype: int) -> bytes:
        n = self.pos.shape[0]
        body = bytearray(_6D_INFO.pack(n, 0, 0))
        for i in range(n):
            body += struct.pack("<3f", *self.pos[i])
            if ctype in (C_6D, C_6D_RES):
                body += struct.pack("<9f", *self.rot[i])
            else:  # Euler angles [deg], QTM's default roll, pitch, yaw; planar body
                e = (0.0, 0.0, self.yaw_deg[i]) if self.tracked[i] else (math.nan,) * 3
                body += struct.pack("<3f", *e)
            if ctype in (C_6D_RES, C_6D_EULER_RES):
                body += struct.pack("<f", 0.0 if self.tracked[i] else math.nan)
        return _COMP_HDR.pack(_COMP_HDR.size + len(body), ctype) + bytes(body)

    def data_packet(self, ctypes: tuple[int, ...]) -> bytes:
        out = self._cache.get(ctypes)
        if out is None:
            comps = b"".join(self.component(c) for c in ctypes)
            out = packet(P_DATA, _DATA_HDR.pack(self.t_us, self.number & 0xFFFFFFFF,
                                                len(ctypes)) + comps)
            self._cache[ctypes] = out
        return out


class _Stream:
    """One client's StreamFrames request."""

    def __init__(self, ctypes: tuple[int, ...], mode: str, arg: int) -> None:
        self.ctypes = ctypes
        self.mode = mode  # "all" | "frequency" | "divisor"
        self.arg = arg
        self.seen = 0
        self.next_due_us: int | None = None

    def wants(self, frame: _Frame) -> bool:
        self.seen += 1
        if self.mode == "all":
            return True
        if self.mode == "divisor":
            return (self.seen - 1) % self.arg == 0
        period = int(round(1e6 / self.arg))
        tol = period // 10
        if self.next_due_us is None or frame.t_us + tol >= self.next_due_us:
            base = self.next_due_us
            if base is None or frame.t_us - base >= period:
                base = frame.t_us
            self.next_due_us = base + period
            return True
        return False


class _Client(asyncio.Protocol):
    def __init__(self, server: "QTMServer") -> None:
        self.server = server
        self.transport: asyncio.Transport | None = None
        self.buf = bytearray()
        self.stream: _Stream | None = None
        self.version = "1.25"
        self.frames_sent = 0
        self.frames_dropped = 0
        self.peer = None

    # ---- asyncio
    def connection_made(self, transport) -> None:
        self.transport = transport
        self.peer = transport.get_extra_info("peername")
        self.server._clients.add(self)
        self.server.connections += 1
        self.send(string_packet(P_COMMAND, WELCOME))

    def connection_lost(self, exc) -> None:
        self.server._clients.discard(self)
        self.transport = None

    def data_received(self, data: bytes) -> None:
        self.buf += data
        while len(self.buf) >= _HDR.size:
            size, ptype = _HDR.unpack_from(self.buf, 0)
            if size < _HDR.size or size > MAX_PACKET:
                self.send(string_packet(P_ERROR, f"Invalid packet size {size}"))
                self.close()
                return
            if len(self.buf) < size:
                return
            payload = bytes(self.buf[_HDR.size:size])
            del self.buf[:size]
            text = payload.rstrip(b"\0").decode("utf-8", errors="replace")
            if ptype == P_COMMAND:
                self.server._log(text)
                self.command(text)
            elif ptype == P_XML:
                self.server._log("<XML>")
                self.send(string_packet(P_ERROR, "SetParameters is not supported by the "
                                                 "QTM emulator"))
            else:
                self.send(string_packet(P_ERROR, PARSE_ERROR))

    # ---- helpers
    def send(self, data: bytes) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.write(data)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def reply(self, text: str) -> None:
        self.send(string_packet(P_COMMAND, text))

    def error(self, text: str) -> None:
        self.send(string_packet(P_ERROR, text))

    def push(self, frame: _Frame) -> None:
        st = self.stream
        if st is None or self.transport is None or not st.wants(frame):
            return
        if self.transport.get_write_buffer_size() > MAX_WRITE_BUFFER:
            self.frames_dropped += 1
            return
        self.send(frame.data_packet(st.ctypes))
        self.frames_sent += 1

    # ---- commands
    def command(self, text: str) -> None:
        words = text.split()
        if not words:
            self.error(PARSE_ERROR)
            return
        cmd, args = words[0].lower(), [w.lower() for w in words[1:]]
        srv = self.server
        if cmd == "version":
            self._version(args)
        elif cmd == "qtmversion":
            self.reply(srv.qtm_version)
        elif cmd == "byteorder":
            self.reply("Byte order is little endian")
        elif cmd in ("getstate", "getlastevent"):
            self.send(packet(P_EVENT, bytes([srv.state & 0xFF])))
        elif cmd == "getparameters":
            self._get_parameters(args)
        elif cmd == "getcurrentframe":
            ctypes = self._components(args)
            if ctypes is None:
                return
            frame = srv._latest
            if frame is None:
                self.send(packet(P_NO_MORE_DATA))
            else:
                self.send(frame.data_packet(ctypes))
        elif cmd == "streamframes":
            self._stream_frames(args)
        elif cmd == "takecontrol":
            self.reply("You are now master")
        elif cmd == "releasecontrol":
            self.reply("You are now a regular client")
        else:
            self.error(PARSE_ERROR)

    def _version(self, args: list[str]) -> None:
        try:
            major, minor = (int(p) for p in args[0].split("."))
        except (IndexError, ValueError):
            self.error(PARSE_ERROR)
            return
        if major != 1 or not 1 <= minor <= MAX_MINOR:
            self.error("Version NOT supported")
            return
        self.version = f"{major}.{minor}"
        self.reply(f"Version set to {self.version}")

    def _get_parameters(self, args: list[str]) -> None:
        if not args:
            self.error(PARSE_ERROR)
            return
        sections: list[str] = []
        for a in args:
            if a == "all":
                sections += ["general", "6d"]
            elif a in ("general", "6d"):
                sections.append(a)
            else:
                self.error(f"GetParameters {a}: not available in the QTM emulator "
                           f"(only General, 6D, All)")
                return
        seen: list[str] = []
        for s in sections:
            if s not in seen:
                seen.append(s)
        self.send(string_packet(P_XML, self.server.parameters_xml(seen, self.version)))

    def _components(self, args: Sequence[str]) -> tuple[int, ...] | None:
        if not args:
            self.error(PARSE_ERROR)
            return None
        out = []
        for a in args:
            c = COMPONENTS.get(a)
            if c is None:
                self.error(f"Component {a} is not supported by the QTM emulator "
                           f"(6D, 6DRes, 6DEuler, 6DEulerRes)")
                return None
            if c not in out:
                out.append(c)
        return tuple(out)

    def _stream_frames(self, args: list[str]) -> None:
        if not args:
            self.error(PARSE_ERROR)
            return
        if args[0] == "stop":
            self.stream = None
            return  # QTM does not answer StreamFrames Stop
        rate, rest = args[0], args[1:]
        if rate.startswith("frequency") and rate.endswith(":") and rest:
            rate, rest = rate + rest[0], rest[1:]  # "FrequencyDivisor: 2"
        try:
            if rate == "allframes":
                mode, arg = "all", 0
            elif rate.startswith("frequencydivisor:"):
                mode, arg = "divisor", int(rate.split(":", 1)[1])
            elif rate.startswith("frequency:"):
                mode, arg = "frequency", int(rate.split(":", 1)[1])
            else:
                raise ValueError(rate)
            if mode != "all" and arg < 1:
                raise ValueError(rate)
        except ValueError:
            self.error(PARSE_ERROR)
            return
        if rest and rest[0].startswith("udp"):
            self.error("UDP streaming is not supported by the QTM emulator")
            return
        ctypes = self._components(rest)
        if ctypes is None:
            return
        self.stream = _Stream(ctypes, mode, arg)
        if self.server._latest is None:
            self.send(packet(P_NO_MORE_DATA))


class QTMServer:
    """QTM RT server on ``host:port`` (port 0 = any free port) serving ``bodies``."""

    def __init__(self, bodies: Sequence[str], host: str = "127.0.0.1", port: int = 0, *,
                 frequency_hz: float = 50.0, height_m: float = 0.0,
                 qtm_version: str = "QTM Version is 2.17 (build 4000)",
                 rt_priority: int = 0) -> None:
        self.rt_priority = int(rt_priority)
        """SCHED_FIFO priority of the server's thread (0: normal)."""
        names = [str(b) for b in bodies]
        if len(set(names)) != len(names):
            raise ValueError(f"body names must be unique: {names}")
        self.bodies = names
        self._index = {n: i for i, n in enumerate(names)}
        self.host = host
        self.port = int(port)
        self.frequency_hz = float(frequency_hz)
        self.height_m = float(height_m)
        self.qtm_version = qtm_version
        self.state = EVENT_CONNECTED
        self.connections = 0
        self.frames_published = 0
        self.commands: list[str] = []
        self._latest: _Frame | None = None
        self._clients: set[_Client] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: asyncio.AbstractServer | None = None
        self._lock = threading.Lock()

    # ---- lifecycle
    def start(self) -> tuple[str, int]:
        """Listen (again, on the same port after a stop) and return the bound (host, port)."""
        if self.running:
            return self.host, self.port
        ready = threading.Event()
        failure: list[BaseException] = []
        loop = asyncio.new_event_loop()

        def main() -> None:
            asyncio.set_event_loop(loop)
            try:
                self._server = loop.run_until_complete(loop.create_server(
                    lambda: _Client(self), self.host, self.port, reuse_address=True))
            except BaseException as e:  # bind failure → raised in start()
                failure.append(e)
                ready.set()
                loop.close()
                return
            self.port = self._server.sockets[0].getsockname()[1]
            ready.set()
            try:
                loop.run_forever()
            finally:
                self._shutdown(loop)

        self._loop = loop
        self._thread = start_thread(main, name="qtm-emulator", rt_priority=self.rt_priority)
        ready.wait(timeout=5.0)
        if failure:
            self._thread.join(timeout=1.0)
            self._thread = None
            self._loop = None
            raise failure[0]
        return self.host, self.port

    def _shutdown(self, loop: asyncio.AbstractEventLoop) -> None:
        try:
            if self._server is not None:
                self._server.close()
            for c in list(self._clients):
                if c.transport is not None:
                    c.transport.abort()
            loop.run_until_complete(asyncio.sleep(0))
            loop.run_until_complete(asyncio.sleep(0))
        finally:
            self._clients.clear()
            self._server = None
            loop.close()

    def stop(self) -> None:
        """Close every connection and the listening socket; ``start()`` reopens the port."""
        loop, th = self._loop, self._thread
        if loop is None or th is None:
            return
        try:
            loop.call_soon_threadsafe(loop.stop)
        except RuntimeError:
            pass
        th.join(timeout=5.0)
        self._thread = None
        self._loop = None

    def __enter__(self) -> "QTMServer":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def address(self) -> tuple[str, int]:
        return self.host, self.port

    # ---- helpers run on the server's loop
    def _in_loop(self, fn, timeout_s: float = 2.0):
        loop = self._loop
        if loop is None or not self.running:
            return None

        async def call():
            return fn()

        try:
            return asyncio.run_coroutine_threadsafe(call(), loop).result(timeout=timeout_s)
        except (RuntimeError, TimeoutError, concurrent.futures.TimeoutError):
            return None

    def _log(self, text: str) -> None:
        with self._lock:
            self.commands.append(text)
            if len(self.commands) > 1000:
                del self.commands[:500]

    @property
    def clients(self) -> int:
        """Connected clients."""
        return len(self._clients)

    @property
    def streaming_clients(self) -> int:
        return sum(1 for c in list(self._clients) if c.stream is not None)

    def client_stats(self) -> list[dict]:
        return [{"peer": c.peer, "streaming": c.stream is not None,
                 "frames_sent": c.frames_sent, "frames_dropped": c.frames_dropped,
                 "version": c.version} for c in list(self._clients)]

    # ---- fault hooks
    def drop_clients(self) -> int:
        """Close every client connection (the server keeps listening). Returns how many."""
        def close_all() -> int:
            n = 0
            for c in list(self._clients):
                if c.transport is not None and not c.transport.is_closing():
                    c.transport.close()
                    n += 1
            return n

        return self._in_loop(close_all) or 0

    def send_event(self, event: int) -> None:
        """Set :attr:`state` and send the Event packet to every client (QTM does so)."""
        self.state = int(event)
        data = packet(P_EVENT, bytes([self.state & 0xFF]))
        self._in_loop(lambda: [c.send(data) for c in list(self._clients)])

    # ---- data
    def publish(self, t_s: float, poses: Mapping[str, object]) -> int:
        """One frame at simulated time ``t_s`` [s]: world poses ``(x, y, ψ)`` or None per
        body (missing bodies are untracked). Returns the frame number. Thread-safe."""
        unknown = [k for k in poses if k not in self._index]
        if unknown:
            raise ValueError(f"unknown bodies {unknown}; this server has {self.bodies}")
        n = len(self.bodies)
        pos = np.full((n, 3), np.nan)
        rot = np.full((n, 9), np.nan)
        yaw = np.full(n, np.nan)
        tracked = np.zeros(n, dtype=bool)
        for name, pose in poses.items():
            i = self._index[name]
            p, m = world_to_qtm(pose, self.height_m)
            pos[i], rot[i] = p, m
            if np.isfinite(p).all():
                tracked[i] = True
                yaw[i] = math.degrees(-float(pose[2]))  # type: ignore[index]
        with self._lock:
            self.frames_published += 1
            number = self.frames_published
        frame = _Frame(number=number, t_us=int(round(float(t_s) * 1e6)), pos=pos, rot=rot,
                       yaw_deg=yaw, tracked=tracked)
        self._latest = frame
        loop = self._loop
        if loop is not None and self.running:
            try:
                loop.call_soon_threadsafe(self._broadcast, frame)
            except RuntimeError:  # loop closing
                pass
        return number

    def _broadcast(self, frame: _Frame) -> None:
        for c in list(self._clients):
            c.push(frame)

    # ---- XML
    def six_d_xml_element(self) -> ET.Element:
        six = ET.Element("The_6D")
        for i, name in enumerate(self.bodies):
            b = ET.SubElement(six, "Body")
            ET.SubElement(b, "Name").text = name
            ET.SubElement(b, "Enabled").text = "true"
            r, g, bl = _COLORS[i % len(_COLORS)]
            ET.SubElement(b, "Color", R=str(r), G=str(g), B=str(bl))
            ET.SubElement(b, "MaximumResidual").text = _f(10.0)
            ET.SubElement(b, "MinimumMarkersInBody").text = "3"
            ET.SubElement(b, "BoneLengthTolerance").text = _f(10.0)
            ET.SubElement(b, "Filter", Preset="No filter")
            mesh = ET.SubElement(b, "Mesh")
            ET.SubElement(mesh, "Name")
            ET.SubElement(mesh, "Position", X=_f(0), Y=_f(0), Z=_f(0))
            ET.SubElement(mesh, "Rotation", X=_f(0), Y=_f(0), Z=_f(0))
            ET.SubElement(mesh, "Scale").text = _f(1.0)
            ET.SubElement(mesh, "Opacity").text = _f(1.0)
            pts = ET.SubElement(b, "Points")
            # an asymmetric 4-marker layout on a 0.2 m circle (the hull deck), z up
            for k, deg in enumerate((0.0, 80.0, 180.0, 250.0)):
                a = math.radians(deg)
                ET.SubElement(pts, "Point", X=_f(200.0 * math.cos(a)),
                              Y=_f(200.0 * math.sin(a)), Z=_f(30.0 if k == 0 else 0.0),
                              Virtual="0", PhysicalId="0", Name=f"{name} - {k + 1}")
            ET.SubElement(b, "Data_origin", X=_f(0), Y=_f(0), Z=_f(0),
                          Relative_body="1").text = "0"
            eye = {f"R{i_}{j_}": _f(1.0 if i_ == j_ else 0.0)
                   for i_ in (1, 2, 3) for j_ in (1, 2, 3)}
            ET.SubElement(b, "Data_orientation", eye, Relative_body="1").text = "0"
        return six

    def general_xml_element(self) -> ET.Element:
        gen = ET.Element("General")
        freq = self.frequency_hz
        ET.SubElement(gen, "Frequency").text = str(int(freq)) if freq == int(freq) else _f(freq)
        ET.SubElement(gen, "Capture_Time").text = _f(10.0)
        for tag in ("Start_On_External_Trigger", "Start_On_Trigger_NO", "Start_On_Trigger_NC",
                    "Start_On_Trigger_Software"):
            ET.SubElement(gen, tag).text = "false"
        rt = ET.SubElement(gen, "RealTime_Processing_Actions")
        for tag, val in (("PreProcessing2D", "false"), ("Tracking", "3D"), ("AIM", "false"),
                         ("Track6DOF", "true"), ("ForceData", "false"),
                         ("GazeVector", "false"), ("SkeletonSolve", "false")):
            ET.SubElement(rt, tag).text = val
        ET.SubElement(gen, "EulerAngles", First="Roll", Second="Pitch", Third="Yaw")
        return gen

    def parameters_xml(self, sections: Sequence[str] = ("6d",), version: str = "1.25") -> str:
        """The XML document QTM answers ``GetParameters <sections>`` with."""
        root = ET.Element(f"QTM_Parameters_Ver_{version}")
        for s in sections:
            root.append(self.general_xml_element() if s == "general"
                        else self.six_d_xml_element())
        ET.indent(root, space="    ")
        return ET.tostring(root, encoding="unicode")


def _f(v: float) -> str:
    return f"{float(v):.6f}"
