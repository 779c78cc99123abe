"""RPLIDAR A1/A2 standard-scan driver on pyserial (thesis ch. 4.1.2; issue 7 item 1).

Protocol (Slamtec "RPLIDAR Interface Protocol"):

* request ``A5 <cmd>``; a command with a payload is ``A5 <cmd> <size> <payload…> <checksum>``
  where the checksum is the XOR of every preceding byte (A5, cmd, size and the payload);
* response descriptor, 7 bytes: ``A5 5A <u32 LE: length | mode << 30> <type>``
  (mode 0 = single response, 1 = multiple responses; scan: ``A5 5A 05 00 00 40 81``);
* GET_INFO: 20 bytes (model, firmware minor, firmware major, hardware, 16-byte serial);
* GET_HEALTH: 3 bytes (status u8, error code u16 *little-endian*);
* scan node, 5 bytes: byte0 bit0 S (first node of a new revolution), bit1 !S, bits 7:2
  quality; byte1 bit0 check bit C (always 1); angle_q6 = (b1 >> 1) | (b2 << 7), angle =
  angle_q6 / 64 deg, measured clockwise seen from above (like ψ); distance = (b3 | b4 << 8) / 4
  mm, 0 = no return (``inf`` here, the project's convention).

A node is rejected unless S ≠ !S, C = 1 and the angle is below 360°, and unless its angle
continues the rotation (a small step from its neighbours; :class:`ScanDecoder`). After a
rejected node the decoder resynchronises: it first tries the aligned position 5 bytes on (a
single corrupted node), otherwise it scans byte by byte for a position where three
consecutive valid, angle-continuous nodes start. Five random bytes pass the flag checks one
time in six; the angle check is what keeps garbage from being decoded as a node.

Motor: on the A1 (and an A2 without the PWM board) DTR asserted stops the motor, DTR cleared
runs it. :class:`ModemLines` hides the modem-line control and tolerates ports without modem
lines (a pty raises ENOTTY).
"""

from __future__ import annotations

import errno
import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Iterator, TextIO

import numpy as np
import serial

try:  # pyserial's POSIX flush() calls termios.tcdrain, whose error is not an OSError
    import termios

    PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, termios.error)
except ImportError:  # pragma: no cover - not POSIX
    PORT_ERRORS = (serial.SerialException, OSError)
"""What a serial port that vanished mid-use raises (an unplugged USB device, a closed pty)."""

SYNC1 = 0xA5
SYNC2 = 0x5A

CMD_STOP = 0x25
CMD_RESET = 0x40
CMD_SCAN = 0x20
CMD_FORCE_SCAN = 0x21
CMD_GET_INFO = 0x50
CMD_GET_HEALTH = 0x52
CMD_SET_MOTOR_PWM = 0xF0

TYPE_INFO = 0x04
TYPE_HEALTH = 0x06
TYPE_SCAN = 0x81

MODE_SINGLE = 0
MODE_MULTI = 1

DESCRIPTOR_LEN = 7
INFO_LEN = 20
HEALTH_LEN = 3
NODE_LEN = 5
SCAN_DESCRIPTOR = bytes([0xA5, 0x5A, 0x05, 0x00, 0x00, 0x40, 0x81])

HEALTH_STATUS = {0: "good", 1: "warning", 2: "error"}

_ANGLE_Q6_MAX = 360 * 64


class RplidarError(Exception):
    """Any RPLIDAR protocol, I/O or device error."""


# --------------------------------------------------------------------------------------
# Framing
# --------------------------------------------------------------------------------------
def encode_request(cmd: int, payload: bytes = b"") -> bytes:
    """``A5 cmd`` or, with a payload, ``A5 cmd size payload checksum`` (XOR of all before)."""
    if not 0 <= cmd <= 0xFF:
        raise ValueError(f"command byte out of range: {cmd}")
    payload = bytes(payload)
    if not payload:
        return bytes([SYNC1, cmd])
    if len(payload) > 0xFF:
        raise ValueError(f"payload too long: {len(payload)} bytes")
    frame = bytes([SYNC1, cmd, len(payload)]) + payload
    chk = 0
    for b in frame:
        chk ^= b
    return frame + bytes([chk])


@dataclass(frozen=True)
class Descriptor:
    length: int
    mode: int
    dtype: int


def parse_descriptor(data: bytes) -> Descriptor:
    data = bytes(data)
    if len(data) != DESCRIPTOR_LEN:
        raise RplidarError(
            f"response descriptor must be {DESCRIPTOR_LEN} bytes, got {len(data)}: {data.hex(' ')}")
    if data[0] != SYNC1 or data[1] != SYNC2:
        raise RplidarError(
            f"bad response descriptor sync bytes {data[0]:02X} {data[1]:02X} "
            f"(expected A5 5A): {data.hex(' ')}")
    word = int.from_bytes(data[2:6], "little")
    return Descriptor(length=word & 0x3FFFFFFF, mode=word >> 30, dtype=data[6])


@dataclass(frozen=True)
class Info:
    model: int
    firmware_minor: int
    firmware_major: int
    hardware: int
    serial: bytes

    @property
    def firmware(self) -> str:
        return f"{self.firmware_major}.{self.firmware_minor:02d}"

    @property
    def serial_hex(self) -> str:
        return self.serial.hex().upper()


def parse_info(data: bytes) -> Info:
    data = bytes(data)
    if len(data) != INFO_LEN:
        raise RplidarError(f"GET_INFO response must be {INFO_LEN} bytes, got {len(data)}")
    return Info(model=data[0], firmware_minor=data[1], firmware_major=data[2],
                hardware=data[3], serial=data[4:20])


@dataclass(frozen=True)
class Health:
    status: int
    error_code: int

    @property
    def status_name(self) -> str:
        return HEALTH_STATUS.get(self.status, f"unknown({self.status})")


def parse_health(data: bytes) -> Health:
    data = bytes(data)
    if len(data) != HEALTH_LEN:
        raise RplidarError(f"GET_HEALTH response must be {HEALTH_LEN} bytes, got {len(data)}")
    return Health(status=data[0], error_code=data[1] | (data[2] << 8))


# --------------------------------------------------------------------------------------
# Scan stream decoding
# --------------------------------------------------------------------------------------
@dataclass
class Revolution:
    angles_deg: np.ndarray
    ranges_m: np.ndarray
    quality: np.ndarray

    @property
    def n(self) -> int:
        return int(self.angles_deg.shape[0])

    def to_json(self) -> str:
        return json.dumps({
            "n": self.n,
            "angles_deg": [round(float(a), 6) for a in self.angles_deg],
            # JSON has no infinity: "no return" is null
            "ranges_m": [float(r) if math.isfinite(r) else None for r in self.ranges_m],
            "quality": [int(q) for q in self.quality],
        })


def _valid_rows(arr: np.ndarray) -> np.ndarray:
    """Node validity for an (k, 5) uint8 array."""
    b0 = arr[:, 0]
    b1 = arr[:, 1]
    s = b0 & 1
    ns = (b0 >> 1) & 1
    c = b1 & 1
    q6 = (b1.astype(np.int32) >> 1) | (arr[:, 2].astype(np.int32) << 7)
    return (s != ns) & (c == 1) & (q6 < _ANGLE_Q6_MAX)


def _angle_q6(arr: np.ndarray) -> np.ndarray:
    return (arr[:, 1].astype(np.int32) >> 1) | (arr[:, 2].astype(np.int32) << 7)


def _valid_at(buf: bytearray, p: int, n: int) -> bool:
    if p + NODE_LEN > n:
        return False
    b0 = buf[p]
    b1 = buf[p + 1]
    if (b0 & 1) == ((b0 >> 1) & 1) or not (b1 & 1):
        return False
    return ((b1 >> 1) | (buf[p + 2] << 7)) < _ANGLE_Q6_MAX


def _q6_at(buf: bytearray, p: int) -> int:
    return (buf[p + 1] >> 1) | (buf[p + 2] << 7)


_CHUNK_NODES = (32, 2048)
"""Nodes decoded per vectorised step: starts small after a rejection, doubles while every
node is accepted (bounds the work per step on long buffers with frequent garbage)."""
_HUNT_WINDOW = (64, 8192)
"""Bytes searched per vectorised step while resynchronising: doubles while nothing is found."""
_CHAIN = 3
"""Consecutive valid, angle-continuous nodes that make a sync point while resynchronising."""


class ScanDecoder:
    """Incremental decoder of the standard-scan node stream (after the descriptor).

    ``feed(bytes)`` returns the revolutions completed by those bytes; a revolution is emitted
    when a node with S = 1 arrives after at least one node. ``flush()`` ends the stream: it
    decides pending resynchronisation and returns the trailing partial revolution.

    Besides the flag checks of the protocol (S ≠ !S, C = 1, angle < 360°), the decoder uses
    the sensor's rotation: consecutive nodes of a real stream are a small step apart in angle
    (``max_step_deg`` forward, at most ``back_deg`` backward, modulo 360°). Five random bytes
    pass the flag checks one time in six, but are also continuous with their neighbour only
    about one time in sixteen, so:

    * a node is accepted when it is valid, continuous with the node before it (or, where the
      angle jumped, followed by two nodes that continue from it: a real jump after lost
      data) and confirmed by one of the next two nodes (valid and continuous with it); the
      end of a flushed stream confirms anything;
    * a rejected invalid node, or a valid one that does not fit the angles around it (garbage
      of exactly node size), is first tried as a single bad node: the aligned node 5 bytes on
      must continue from the last accepted one;
    * a valid, continuous but unconfirmed node is checked for a sync point inside it (a
      misaligned read after a truncated node), and otherwise kept;
    * else the decoder hunts byte by byte (vectorised) for a chain of three valid nodes, each
      continuous with the next.

    A live stream therefore lags by two nodes. Counters: ``valid_nodes``; ``rejected_nodes``
    (aligned 5-byte candidates that failed the checks or were found misaligned);
    ``skipped_bytes`` (every byte discarded while resynchronising, including those of rejected
    nodes and a truncated tail); ``revolutions``.
    """

    def __init__(self, max_step_deg: float = 10.0, back_deg: float = 2.0) -> None:
        if not (0.0 < max_step_deg < 180.0 and 0.0 <= back_deg < 180.0):
            raise ValueError("max_step_deg must be in (0, 180) and back_deg in [0, 180)")
        self._fwd = int(round(max_step_deg * 64))
        self._back = int(round(back_deg * 64))
        self._buf = bytearray()
        self._synced = True
        self._hint = 0
        self._tentative = False
        self._last: int | None = None
        self._pending: list[np.ndarray] = []
        self.valid_nodes = 0
        self.rejected_nodes = 0
        self.skipped_bytes = 0
        self.revolutions = 0

    @property
    def pending_nodes(self) -> int:
        return sum(a.shape[0] for a in self._pending)

    def stats(self) -> dict:
        return {"valid_nodes": self.valid_nodes, "rejected_nodes": self.rejected_nodes,
                "skipped_bytes": self.skipped_bytes, "revolutions": self.revolutions}

    def feed(self, data: bytes) -> list[Revolution]:
        self._buf += data
        return self._process(final=False)

    def flush(self) -> list[Revolution]:
        revs = self._process(final=True)
        self.skipped_bytes += len(self._buf)
        self._buf.clear()
        if self._pending:
            revs.append(self._emit())
        return revs

    # ---- angle continuity
    def _cont(self, a, b):
        """b follows a: a step of at most max_step forward or back_deg backward (mod 360°)."""
        d = (np.asarray(b, dtype=np.int32) - np.asarray(a, dtype=np.int32)) % _ANGLE_Q6_MAX
        return (d <= self._fwd) | (d >= _ANGLE_Q6_MAX - self._back)

    def _cont1(self, a: int, b: int) -> bool:
        d = (b - a) % _ANGLE_Q6_MAX
        return d <= self._fwd or d >= _ANGLE_Q6_MAX - self._back

    # ---- internals
    def _process(self, final: bool) -> list[Revolution]:
        buf = self._buf
        n = len(buf)
        pos = 0
        revs: list[Revolution] = []
        chunk = _CHUNK_NODES[0]
        window = _HUNT_WINDOW[0]
        while True:
            if self._synced:
                avail = (n - pos) // NODE_LEN
                if avail == 0:
                    break
                k = min(avail, chunk + 2)
                at_end = final and k == avail  # nothing follows these nodes
                m, k_dec, ok_m, cont_m = self._synced_step(buf, pos, k, at_end)
                if m:
                    arr = np.frombuffer(bytes(buf[pos:pos + NODE_LEN * m]),
                                        dtype=np.uint8).reshape(m, NODE_LEN)
                    self._take(arr, revs)
                    self._last = int(_angle_q6(arr[-1:])[0])
                    pos += NODE_LEN * m
                if m < k_dec:
                    chunk = _CHUNK_NODES[0]
                    window = _HUNT_WINDOW[0]
                    self.rejected_nodes += 1
                    self._synced = False
                    if ok_m and cont_m:
                        # valid-looking and continuous, but its successors do not confirm it:
                        # decided while hunting (a misaligned read, or garbage follows)
                        self._tentative = True
                    else:
                        # a corrupted node, or a node-sized piece of garbage: try the aligned
                        # successor first
                        self._hint = NODE_LEN
                    continue
                if k < avail:
                    chunk = min(2 * chunk, _CHUNK_NODES[1])
                    continue  # the next chunk (its first two nodes are this one's last two)
                break
            # ---- resynchronising
            if self._tentative:
                # The node at pos looks valid and fits the angles, but its successors do not.
                # If a sync point starts inside it, it was a misaligned read (e.g. the tail of
                # a truncated node): drop it. Otherwise it is real and garbage follows it.
                if n - pos < (NODE_LEN - 1) + _CHAIN * NODE_LEN and not final:
                    break
                self._tentative = False
                end = min(n, pos + NODE_LEN - 1 + _CHAIN * NODE_LEN)
                q, _ = self._hunt(buf, pos + 1, end, final and end == n, max_start=pos + NODE_LEN)
                if q is not None:
                    self.skipped_bytes += q - pos
                    pos = q
                    self._synced = True
                    continue
                arr = np.frombuffer(bytes(buf[pos:pos + NODE_LEN]), dtype=np.uint8)
                self._take(arr.reshape(1, NODE_LEN), revs)
                self._last = _q6_at(buf, pos)
                pos += NODE_LEN
                continue
            if self._hint:
                h = self._hint
                if n - pos < h + 2 * NODE_LEN and not final:
                    break  # need the aligned successor and its follower to decide
                p = pos + h
                fits = _valid_at(buf, p, n) and (self._last is None
                                                 or self._cont1(self._last, _q6_at(buf, p)))
                if fits and (n - p < 2 * NODE_LEN or (
                        _valid_at(buf, p + NODE_LEN, n)
                        and self._cont1(_q6_at(buf, p), _q6_at(buf, p + NODE_LEN)))):
                    pos = p
                    self.skipped_bytes += h
                    self._synced = True
                    self._hint = 0
                    continue
                self._hint = 0
            if n - pos < NODE_LEN:
                break
            end = min(n, pos + window)
            q, decided = self._hunt(buf, pos, end, final and end == n)
            if q is not None:
                self.skipped_bytes += q - pos
                pos = q
                self._synced = True
                continue
            self.skipped_bytes += decided
            pos += decided
            if end < n:
                window = min(2 * window, _HUNT_WINDOW[1])
                continue
            break
        del buf[:pos]
        return revs

    def _synced_step(self, buf: bytearray, pos: int, k: int, at_end: bool
                     ) -> tuple[int, int, bool, bool]:
        """Decide the k aligned nodes at ``pos``: (accepted prefix m, nodes decided, the
        first rejected node's flag validity and angle continuity)."""
        arr = np.frombuffer(bytes(buf[pos:pos + NODE_LEN * k]), dtype=np.uint8).reshape(k, NODE_LEN)
        ok = _valid_rows(arr)
        q = _angle_q6(arr)
        c = np.empty(k, dtype=bool)
        c[0] = True if self._last is None else self._cont1(self._last, int(q[0]))
        if k > 1:
            c[1:] = self._cont(q[:-1], q[1:])
        # beyond the end of a flushed stream everything counts as a confirmation
        okx = np.concatenate([ok, [at_end, at_end]])
        c1x = np.ones(k + 1, dtype=bool)
        if k > 1:
            c1x[:k - 1] = c[1:]
        c2x = np.ones(k, dtype=bool)
        if k > 2:
            c2x[:k - 2] = self._cont(q[:-2], q[2:])
        confirmed = (okx[1:k + 1] & c1x[:k]) | (okx[2:k + 2] & c2x)
        jump_ok = okx[1:k + 1] & c1x[:k] & okx[2:k + 2] & c1x[1:k + 1]
        acc = ok & (c | jump_ok) & confirmed
        if not at_end:
            acc = acc[:max(0, k - 2)]  # the last two still need their successors
        k_dec = acc.shape[0]
        m = k_dec if bool(acc.all()) else int(np.argmin(acc))
        if m < k_dec:
            return m, k_dec, bool(ok[m]), bool(c[m])
        return m, k_dec, True, True

    def _hunt(self, buf: bytearray, start: int, end: int, at_end: bool,
              max_start: int | None = None) -> tuple[int | None, int]:
        """First sync point in buf[start:end]: a chain of ``_CHAIN`` valid nodes, each
        continuous with the next (nodes beyond ``end`` count as confirming when ``at_end``).
        Returns (position or None, bytes from ``start`` that are decided not to be one)."""
        L = end - start
        P = L - (NODE_LEN - 1)  # candidate start offsets 0..P-1
        if P <= 0:
            return None, 0
        a = np.frombuffer(bytes(buf[start:end]), dtype=np.uint8)
        b0 = a[:P]
        b1 = a[1:P + 1].astype(np.int32)
        b2 = a[2:P + 2].astype(np.int32)
        q = (b1 >> 1) | (b2 << 7)
        ok = (((b0 ^ (b0 >> 1)) & 1) == 1) & ((b1 & 1) == 1) & (q < _ANGLE_Q6_MAX)
        span = (_CHAIN - 1) * NODE_LEN
        okx = np.concatenate([ok, np.full(span, at_end)])
        qx = np.concatenate([q, np.zeros(span, dtype=np.int32)])
        chain = ok.copy()
        for j in range(1, _CHAIN):
            o = j * NODE_LEN
            beyond = np.arange(P) + o >= P
            chain &= okx[o:o + P] & (self._cont(qx[o - NODE_LEN:o - NODE_LEN + P], qx[o:o + P])
                                     | beyond)
        limit = P if at_end else max(0, P - span)
        if max_start is not None:
            limit = min(limit, max_start - start)
        hits = np.flatnonzero(chain[:limit])
        if hits.shape[0]:
            return start + int(hits[0]), int(hits[0])
        return None, limit

    def _take(self, arr: np.ndarray, revs: list[Revolution]) -> None:
        self.valid_nodes += arr.shape[0]
        starts = np.flatnonzero(arr[:, 0] & 1)
        prev = 0
        for st in starts:
            if st > prev:
                self._pending.append(arr[prev:st])
            if self._pending:
                revs.append(self._emit())
            prev = int(st)
        if prev < arr.shape[0]:
            self._pending.append(arr[prev:])

    def _emit(self) -> Revolution:
        a = np.concatenate(self._pending) if len(self._pending) > 1 else self._pending[0]
        self._pending = []
        self.revolutions += 1
        a = a.astype(np.int64)
        q6 = (a[:, 1] >> 1) | (a[:, 2] << 7)
        raw = a[:, 3] | (a[:, 4] << 8)
        ranges = raw / 4000.0
        ranges[raw == 0] = np.inf
        return Revolution(angles_deg=q6 / 64.0, ranges_m=ranges,
                          quality=(a[:, 0] >> 2).astype(np.uint8))


def resample_360(rev: Revolution, mount_angle_rad: float = 0.0, beams: int = 360) -> np.ndarray:
    """Ranges (beams,) with beam i at angle i·2π/beams, measured like ψ.

    A node at sensor angle θ (RPLIDAR: clockwise from its front seen from above, like ψ) is at
    θ + mount_angle_rad from the reference direction (mount_angle_rad = the sensor's 0° relative
    to it, positive as ψ, as ``LidarConfig.mount_angle_rad``); i.e. beam i is at sensor angle
    i·2π/beams − mount_angle_rad. Each node goes to the nearest beam; several → the minimum;
    beams with no node (or only no-return nodes) are inf. With ``mount_angle_rad=0`` the result
    stays in the sensor frame (for GNC code that adds ``LidarConfig.mount_angle_rad`` itself).
    """
    out = np.full(beams, np.inf)
    if rev.n == 0:
        return out
    step = 2.0 * np.pi / beams
    ang = np.deg2rad(rev.angles_deg) + mount_angle_rad
    idx = np.rint(ang / step).astype(np.int64) % beams
    np.minimum.at(out, idx, rev.ranges_m)
    return out


def decode_bytes(data: bytes) -> tuple[list[Revolution], dict]:
    """Decode a raw capture; a leading 7-byte scan descriptor is skipped."""
    data = bytes(data)
    had_descriptor = data.startswith(SCAN_DESCRIPTOR)
    if had_descriptor:
        data = data[DESCRIPTOR_LEN:]
    dec = ScanDecoder()
    revs = dec.feed(data)
    revs += dec.flush()
    stats = dec.stats()
    stats["descriptor"] = had_descriptor
    return revs, stats


def decode_file(path) -> tuple[list[Revolution], dict]:
    with open(path, "rb") as f:
        data = f.read()
    return decode_bytes(data)


def rplidar_decode_main(path, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """``usv-console rplidar-decode FILE``: one JSON line per revolution, then the counts."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    try:
        revs, stats = decode_file(path)
    except OSError as e:
        print(f"rplidar-decode: cannot read {path}: {e.strerror or e}", file=err)
        return 1
    for rev in revs:
        out.write(rev.to_json() + "\n")
    out.write(json.dumps({"valid_nodes": stats["valid_nodes"],
                          "rejected_nodes": stats["rejected_nodes"],
                          "skipped_bytes": stats["skipped_bytes"],
                          "revolutions": stats["revolutions"]}) + "\n")
    return 0


# --------------------------------------------------------------------------------------
# Device
# --------------------------------------------------------------------------------------
class ModemLines:
    """DTR control that tolerates ports without modem lines (pty: ENOTTY, some URLs)."""

    _TOLERATED = (errno.ENOTTY, errno.EINVAL, errno.ENOTSUP)

    def __init__(self, port) -> None:
        self.port = port
        self.supported: bool | None = None  # unknown until first use
        self.last_error: str | None = None

    def set_dtr(self, asserted: bool) -> bool:
        """Set DTR; False (and ``supported = False``) when the port has no modem lines."""
        try:
            self.port.dtr = bool(asserted)
        except (*PORT_ERRORS, NotImplementedError, AttributeError) as e:
            eno = getattr(e, "errno", None)
            if isinstance(e, OSError) and eno is not None and eno not in self._TOLERATED:
                raise RplidarError(f"cannot set DTR: {e}") from e
            self.supported = False
            self.last_error = str(e)
            return False
        self.supported = True
        return True


class RPLidar:
    """An RPLIDAR on ``url`` (device path, pty path or pyserial URL such as ``loop://``)."""

    def __init__(self, url: str, baudrate: int = 115200, timeout: float = 1.0) -> None:
        self.url = url
        self.timeout = timeout
        try:
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=timeout)
        except (*PORT_ERRORS, ValueError) as e:
            raise RplidarError(f"cannot open {url}: {e}") from e
        self.modem = ModemLines(self.port)
        self.decoder = ScanDecoder()
        self.scanning = False

    # ---- context manager
    def __enter__(self) -> "RPLidar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- low level
    def _send(self, cmd: int, payload: bytes = b"") -> None:
        try:
            self.port.write(encode_request(cmd, payload))
            self.port.flush()
        except PORT_ERRORS as e:
            raise RplidarError(f"write to {self.url} failed: {e}") from e

    def _read_exact(self, n: int, what: str) -> bytes:
        deadline = time.monotonic() + self.timeout
        data = bytearray()
        try:
            while len(data) < n:
                chunk = self.port.read(n - len(data))
                if chunk:
                    data += chunk
                elif time.monotonic() >= deadline:
                    break
        except PORT_ERRORS as e:
            raise RplidarError(f"read from {self.url} failed: {e}") from e
        if len(data) < n:
            raise RplidarError(
                f"timeout reading {what} from {self.url}: got {len(data)} of {n} bytes")
        return bytes(data)

    def _request(self, cmd: int, dtype: int, length: int, what: str) -> bytes:
        if self.scanning:
            raise RplidarError(f"{what} while scanning: call stop() first")
        self._send(cmd)
        desc = parse_descriptor(self._read_exact(DESCRIPTOR_LEN, f"{what} descriptor"))
        if desc.dtype != dtype or desc.length != length:
            raise RplidarError(f"unexpected {what} descriptor: {desc}")
        return self._read_exact(length, what)

    # ---- commands
    def get_info(self) -> Info:
        return parse_info(self._request(CMD_GET_INFO, TYPE_INFO, INFO_LEN, "GET_INFO"))

    def get_health(self) -> Health:
        return parse_health(self._request(CMD_GET_HEALTH, TYPE_HEALTH, HEALTH_LEN, "GET_HEALTH"))

    def start_scan(self) -> None:
        self._flush_input()
        self._send(CMD_SCAN)
        desc = parse_descriptor(self._read_exact(DESCRIPTOR_LEN, "SCAN descriptor"))
        if desc.dtype != TYPE_SCAN or desc.length != NODE_LEN or desc.mode != MODE_MULTI:
            raise RplidarError(f"unexpected SCAN descriptor: {desc}")
        self.decoder = ScanDecoder()
        self.scanning = True

    def stop(self, settle_s: float = 0.01) -> None:
        self._send(CMD_STOP)
        self.scanning = False
        time.sleep(settle_s)
        self._flush_input()

    def reset(self, settle_s: float = 0.05) -> None:
        """RESET; the device reboots and prints a text banner, which is discarded."""
        self._send(CMD_RESET)
        self.scanning = False
        time.sleep(settle_s)
        self._flush_input()

    def set_motor_pwm(self, pwm: int) -> None:
        """SET_MOTOR_PWM (0xF0, u16 LE duty 0..1023): A2 with the PWM accessory board, A3."""
        if not 0 <= int(pwm) <= 1023:
            raise ValueError(f"motor PWM must be in [0, 1023], got {pwm}")
        self._send(CMD_SET_MOTOR_PWM, int(pwm).to_bytes(2, "little"))

    def start_motor(self, mode: str = "dtr", pwm: int = 660) -> bool:
        """Run the motor: ``mode`` "dtr" clears DTR (A1; False if the port has no modem lines,
        e.g. a pty), "pwm" sends SET_MOTOR_PWM ``pwm`` (and also clears DTR where it can)."""
        if mode == "pwm":
            self.modem.set_dtr(False)
            self.set_motor_pwm(pwm)
            return True
        if mode != "dtr":
            raise ValueError(f"motor mode must be 'dtr' or 'pwm', got {mode!r}")
        return self.modem.set_dtr(False)

    def stop_motor(self, mode: str = "dtr") -> bool:
        if mode == "pwm":
            self.set_motor_pwm(0)
        return self.modem.set_dtr(True)

    def _flush_input(self) -> None:
        try:
            self.port.reset_input_buffer()
        except PORT_ERRORS as e:
            raise RplidarError(f"flush of {self.url} failed: {e}") from e

    def iter_revolutions(self, max_revolutions: int | None = None) -> Iterator[Revolution]:
        """Yield revolutions while scanning; RplidarError if no byte arrives within timeout."""
        if not self.scanning:
            raise RplidarError("iter_revolutions() before start_scan()")
        count = 0
        last = time.monotonic()
        while max_revolutions is None or count < max_revolutions:
            try:
                chunk = self.port.read(max(1, self.port.in_waiting))
            except PORT_ERRORS as e:
                raise RplidarError(f"read from {self.url} failed: {e}") from e
            now = time.monotonic()
            if not chunk:
                if now - last >= self.timeout:
                    raise RplidarError(f"no scan data from {self.url} for {self.timeout} s")
                continue
            last = now
            for rev in self.decoder.feed(chunk):
                yield rev
                count += 1
                if max_revolutions is not None and count >= max_revolutions:
                    return

    def close(self) -> None:
        port = getattr(self, "port", None)
        if port is None or not port.is_open:
            return
        try:
            if self.scanning:
                self.stop(settle_s=0.0)
        except RplidarError:
            pass
        port.close()
