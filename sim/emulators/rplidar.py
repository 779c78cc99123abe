"""RPLIDAR A1 emulator on a pty pair (issue 7 item 4, LIDAR part).

Open :attr:`RplidarEmulator.port` (the slave tty path) with the real driver. A thread on the
master side answers GET_INFO, GET_HEALTH, SCAN/FORCE_SCAN, STOP and RESET with the real byte
framing, and while scanning streams revolutions of 5-byte nodes built from
``scan_source() -> ranges (360,) [m]`` (inf = no return; beam k at k°, measured like ψ) at
``rate_hz``. Node k is at k° plus a uniform jitter of ±``jitter_deg``; quality 47 for a return,
0 (distance 0) for none. Fault injection: ``garbage_every`` (random 1–8 bytes after every N
nodes) and ``bad_checkbit`` (probability that a node has its check bit C cleared).

A pty has no modem lines, so the motor (DTR) cannot be observed: the emulated motor always
runs. The emulator keeps the slave fd open so a client closing its port does not hang up the
master.
"""

from __future__ import annotations

import os
import select
import threading
import time
from typing import Callable

import numpy as np

from console.io.rplidar import (
    CMD_FORCE_SCAN,
    CMD_GET_HEALTH,
    CMD_GET_INFO,
    CMD_RESET,
    CMD_SCAN,
    CMD_SET_MOTOR_PWM,
    CMD_STOP,
    SCAN_DESCRIPTOR,
    SYNC1,
    TYPE_HEALTH,
    TYPE_INFO,
)
from sim.emulators.pty import PtyDevice

QUALITY_RETURN = 47
_MAX_RAW = 0xFFFF


def descriptor(length: int, mode: int, dtype: int) -> bytes:
    return bytes([0xA5, 0x5A]) + ((length & 0x3FFFFFFF) | (mode << 30)).to_bytes(4, "little") \
        + bytes([dtype])


def encode_nodes(angles_deg: np.ndarray, ranges_m: np.ndarray, first_is_start: bool = True,
                 quality_return: int = QUALITY_RETURN) -> np.ndarray:
    """(k, 5) uint8 node array; inf/nan/out-of-range ranges become distance 0, quality 0."""
    ang = np.mod(np.asarray(angles_deg, dtype=float), 360.0)
    q6 = np.rint(ang * 64.0).astype(np.int64) % (360 * 64)
    r = np.asarray(ranges_m, dtype=float)
    with np.errstate(invalid="ignore"):
        raw = np.where(np.isfinite(r) & (r > 0), np.rint(r * 4000.0), 0)
    raw = np.where(raw > _MAX_RAW, 0, raw).astype(np.int64)
    qual = np.where(raw > 0, quality_return, 0).astype(np.int64)
    k = ang.shape[0]
    s = np.zeros(k, dtype=np.int64)
    if first_is_start and k:
        s[0] = 1
    out = np.empty((k, 5), dtype=np.uint8)
    out[:, 0] = (qual << 2) | s | ((1 - s) << 1)
    out[:, 1] = ((q6 & 0x7F) << 1) | 1
    out[:, 2] = q6 >> 7
    out[:, 3] = raw & 0xFF
    out[:, 4] = raw >> 8
    return out


class RplidarEmulator(PtyDevice):
    _thread_name = "rplidar-emulator"

    def __init__(
        self,
        scan_source: Callable[[], np.ndarray] | None = None,
        rate_hz: float = 7.0,
        jitter_deg: float = 0.25,
        garbage_every: int = 0,
        bad_checkbit: float = 0.0,
        seed: int = 0,
        model: int = 0x18,
        firmware: tuple[int, int] = (1, 29),
        hardware: int = 7,
        serial: bytes = bytes(range(16)),
        health: tuple[int, int] = (0, 0),
        chunks_per_revolution: int = 10,
        rt_priority: int = 0,
    ) -> None:
        self.rt_priority = int(rt_priority)
        self.scan_source = scan_source or (lambda: np.full(360, 2.0))
        self.rate_hz = float(rate_hz)
        self.jitter_deg = float(jitter_deg)
        self.garbage_every = int(garbage_every)
        self.bad_checkbit = float(bad_checkbit)
        self.model = model
        self.firmware = firmware
        self.hardware = hardware
        self.serial = bytes(serial).ljust(16, b"\0")[:16]
        self.health = health
        self.chunks_per_revolution = max(1, int(chunks_per_revolution))
        self.rng = np.random.default_rng(seed)
        # counters
        self.revolutions_sent = 0
        self.nodes_sent = 0
        self.bad_nodes_sent = 0
        self.garbage_bytes_sent = 0
        self.dropped_bytes = 0
        self.requests: list[int] = []
        self.motor_pwm: int | None = None
        """The last SET_MOTOR_PWM duty received (None: never)."""

        self.scanning = False
        self._rx = bytearray()
        self._queue: list[bytes] = []
        self._next_t = 0.0
        self._lock = threading.Lock()
        self._start_pty()

    # ---- byte generation (also usable offline, e.g. to write a capture)
    def revolution_bytes(self, ranges: np.ndarray | None = None) -> bytes:
        """One revolution of nodes (first node S = 1), with the configured faults."""
        r = np.asarray(self.scan_source() if ranges is None else ranges, dtype=float)
        n = r.shape[0]
        ang = np.arange(n) * (360.0 / n)
        if self.jitter_deg:
            ang = ang + self.rng.uniform(-self.jitter_deg, self.jitter_deg, n)
        nodes = encode_nodes(ang, r)
        if self.bad_checkbit > 0:
            bad = self.rng.random(n) < self.bad_checkbit
            bad[0] = False  # keep the revolution boundary recognisable
            nodes[bad, 1] &= 0xFE
            self.bad_nodes_sent += int(bad.sum())
        self.nodes_sent += n
        self.revolutions_sent += 1
        if self.garbage_every <= 0:
            return nodes.tobytes()
        parts = []
        for i in range(0, n, self.garbage_every):
            parts.append(nodes[i:i + self.garbage_every].tobytes())
            g = self.rng.integers(0, 256, int(self.rng.integers(1, 9)), dtype=np.uint8).tobytes()
            self.garbage_bytes_sent += len(g)
            parts.append(g)
        return b"".join(parts)

    def capture(self, revolutions: int, with_descriptor: bool = True) -> bytes:
        """Bytes a client would record from SCAN: the descriptor and `revolutions` revolutions."""
        data = SCAN_DESCRIPTOR if with_descriptor else b""
        return data + b"".join(self.revolution_bytes() for _ in range(revolutions))

    # ---- responses
    def _info_response(self) -> bytes:
        return descriptor(20, 0, TYPE_INFO) + bytes(
            [self.model, self.firmware[1], self.firmware[0], self.hardware]) + self.serial

    def _health_response(self) -> bytes:
        st, code = self.health
        return descriptor(3, 0, TYPE_HEALTH) + bytes([st, code & 0xFF, (code >> 8) & 0xFF])

    def _handle(self, cmd: int) -> None:
        self.requests.append(cmd)
        if cmd == CMD_STOP:
            self.scanning = False
            self._queue.clear()
        elif cmd == CMD_RESET:
            self.scanning = False
            self._queue.clear()
            fw = f"{self.firmware[0]}.{self.firmware[1]:02d}"
            self._write(f"RP LIDAR System.\r\nFirmware Ver {fw} - rc0, HW Ver "
                        f"{self.hardware}\r\nModel: {self.model}\r\n".encode())
        elif cmd in (CMD_SCAN, CMD_FORCE_SCAN):
            self._queue.clear()
            self._write(SCAN_DESCRIPTOR)
            self.scanning = True
            self._next_t = time.monotonic()
        elif cmd == CMD_GET_INFO:
            self._write(self._info_response())
        elif cmd == CMD_GET_HEALTH:
            self._write(self._health_response())
        # other commands (express scan, …) are ignored

    def _parse_requests(self) -> None:
        rx = self._rx
        while rx:
            i = rx.find(bytes([SYNC1]))
            if i < 0:
                rx.clear()
                return
            del rx[:i]
            if len(rx) < 2:
                return
            cmd = rx[1]
            if cmd & 0x80:  # command with payload: A5 cmd size payload checksum
                if len(rx) < 3 or len(rx) < 4 + rx[2]:
                    return
                size = rx[2]
                frame = bytes(rx[:4 + size])
                del rx[:4 + size]
                chk = 0
                for b in frame[:-1]:
                    chk ^= b
                if chk == frame[-1]:
                    if cmd == CMD_SET_MOTOR_PWM and size == 2:
                        self.motor_pwm = int.from_bytes(frame[3:5], "little")
                    self._handle(cmd)
            else:
                del rx[:2]
                self._handle(cmd)

    # ---- I/O
    def _write(self, data: bytes, reliable: bool = True) -> None:
        """Write to the master; a full pty buffer drops stream data (like a UART overrun)."""
        view = memoryview(data)
        deadline = time.monotonic() + 0.5
        while view:
            try:
                k = os.write(self._master, view)
                view = view[k:]
            except BlockingIOError:
                if not reliable or time.monotonic() > deadline:
                    self.dropped_bytes += len(view)
                    return
                select.select([], [self._master], [], 0.01)
            except OSError:
                self.dropped_bytes += len(view)
                return

    def _run(self) -> None:
        interval = 1.0 / (self.rate_hz * self.chunks_per_revolution)
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = max(0.0, min(0.05, self._next_t - now)) if self.scanning else 0.05
            try:
                r, _, _ = select.select([self._master], [], [], timeout)
            except (OSError, ValueError):
                return
            if r:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:
                    data = b""
                    time.sleep(0.01)
                if data:
                    with self._lock:
                        self._rx += data
                        self._parse_requests()
            with self._lock:
                if self.scanning and time.monotonic() >= self._next_t:
                    if not self._queue:
                        rev = self.revolution_bytes()
                        step = -(-len(rev) // self.chunks_per_revolution)
                        self._queue = [rev[i:i + step] for i in range(0, len(rev), step)]
                    self._write(self._queue.pop(0), reliable=False)
                    self._next_t = max(self._next_t + interval, time.monotonic() - interval)
