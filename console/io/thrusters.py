"""Serial link to the Arduino Mega that drives the three azimuth thrusters (issue 7 item 2).

Thesis table 4.1: servos (azimuth angle) on pins 3, 5, 6; motor ESCs on pins 9, 10, 11.
The protocol is documented in ``firmware/README.md``; in short:

* frame ``AA 55 <type u8> <seq u8> <len u8> <payload…> <chk u8>``, ``chk`` = XOR of type, seq,
  len and every payload byte; payload at most :data:`MAX_PAYLOAD` bytes; little-endian;
* host → device: ``CMD`` (0x01, 12 bytes: 3 × servo angle i16 centi-degrees, 3 × motor pulse
  u16 µs) and ``HEARTBEAT`` (0x02, no payload); the device answers each valid frame with
* ``ACK`` (0x81, 2 bytes: echoed seq u8, status u8; 0 = OK);
* ``STATUS`` (0x82, 2 bytes: code u8, last command seq u8), sent once when the device's 0.5 s
  watchdog fires (code 1 = timeout: motors set to the neutral pulse).

Before any frame the sketch prints the ready line ``READY thruster_link v1\\n`` (an Arduino
resets when its port is opened). A bad or missing ACK is retried once, then
:class:`ThrusterLinkError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import serial

from console.config import DEFAULT_THRUST_TABLE
from console.io.rplidar import PORT_ERRORS, ModemLines, RplidarError

SYNC = b"\xaa\x55"
HEADER_LEN = 5  # AA 55 type seq len
MAX_PAYLOAD = 32

T_CMD = 0x01
T_HEARTBEAT = 0x02
T_ACK = 0x81
T_STATUS = 0x82

ACK_OK = 0
ACK_BAD_LENGTH = 1
ACK_UNKNOWN_TYPE = 2

STATUS_TIMEOUT = 1

READY_PREFIX = b"READY thruster_link"
READY_LINE = b"READY thruster_link v1\n"

NEUTRAL_US = 1500
PULSE_MIN_US = 1000
PULSE_MAX_US = 2000
DEFAULT_ANGLES_DEG = (90.0, -30.0, -150.0)

# Thrust [N] → ESC pulse [µs]: the table lives in the config (``[hardware] thrust_table``);
# this default is a placeholder shape (±2.5 N ↔ 1100–1900 µs) until the lab's table replaces it.


class ThrusterLinkError(Exception):
    """Any thruster-link protocol, I/O or device error."""


# --------------------------------------------------------------------------------------
# Framing
# --------------------------------------------------------------------------------------
def checksum(body: bytes) -> int:
    c = 0
    for b in body:
        c ^= b
    return c


def encode_frame(ftype: int, seq: int, payload: bytes = b"") -> bytes:
    payload = bytes(payload)
    if not 0 <= ftype <= 0xFF or not 0 <= seq <= 0xFF:
        raise ValueError(f"type/seq out of range: {ftype}, {seq}")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload too long: {len(payload)} > {MAX_PAYLOAD}")
    body = bytes([ftype, seq, len(payload)]) + payload
    return SYNC + body + bytes([checksum(body)])


@dataclass(frozen=True)
class Frame:
    ftype: int
    seq: int
    payload: bytes


class FrameDecoder:
    """Stream decoder: ``feed(bytes) -> [Frame]``. Garbage before a sync is skipped; a frame
    with a bad checksum or an impossible length is counted and the search restarts one byte
    after its sync (so a real frame hidden inside it is still found)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.bad_checksum = 0
        self.bad_length = 0
        self.skipped_bytes = 0

    @property
    def bad_frames(self) -> int:
        return self.bad_checksum + self.bad_length

    def feed(self, data: bytes) -> list[Frame]:
        buf = self._buf
        buf += data
        out: list[Frame] = []
        while True:
            i = buf.find(SYNC)
            if i < 0:
                keep = 1 if buf[-1:] == SYNC[:1] else 0  # a sync may be split across reads
                self.skipped_bytes += len(buf) - keep
                del buf[:len(buf) - keep]
                break
            if i:
                self.skipped_bytes += i
                del buf[:i]
            if len(buf) < HEADER_LEN:
                break
            n = buf[4]
            if n > MAX_PAYLOAD:
                self.bad_length += 1
                self.skipped_bytes += 1
                del buf[:1]
                continue
            total = HEADER_LEN + n + 1
            if len(buf) < total:
                break
            body = bytes(buf[2:HEADER_LEN + n])
            if checksum(body) != buf[total - 1]:
                self.bad_checksum += 1
                self.skipped_bytes += 1
                del buf[:1]
                continue
            out.append(Frame(body[0], body[1], body[3:]))
            self.frames += 1
            del buf[:total]
        return out


def decode_frames(data: bytes) -> tuple[list[Frame], FrameDecoder]:
    """Decode a whole byte string; returns the frames and the decoder (for its counters)."""
    dec = FrameDecoder()
    return dec.feed(bytes(data)), dec


def cmd_payload(angles_cdeg: Sequence[int], pulses_us: Sequence[int]) -> bytes:
    a = np.clip(np.asarray(angles_cdeg, dtype=np.int64), -32768, 32767).astype("<i2")
    p = np.clip(np.asarray(pulses_us, dtype=np.int64), 0, 0xFFFF).astype("<u2")
    if a.shape != (3,) or p.shape != (3,):
        raise ValueError("need 3 angles and 3 pulses")
    return a.tobytes() + p.tobytes()


def parse_cmd_payload(payload: bytes) -> tuple[tuple[int, ...], tuple[int, ...]]:
    if len(payload) != 12:
        raise ValueError(f"CMD payload must be 12 bytes, got {len(payload)}")
    a = np.frombuffer(payload[:6], dtype="<i2")
    p = np.frombuffer(payload[6:], dtype="<u2")
    return tuple(int(x) for x in a), tuple(int(x) for x in p)


# --------------------------------------------------------------------------------------
# Calibration
# --------------------------------------------------------------------------------------
def _check_table(table) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(table, dtype=float)
    if t.ndim != 2 or t.shape[1] != 2 or t.shape[0] < 2:
        raise ValueError("thrust table must be a sequence of (thrust_N, pulse_us) pairs, >= 2")
    f, us = t[:, 0], t[:, 1]
    if not np.all(np.isfinite(t)):
        raise ValueError("thrust table has non-finite entries")
    if not np.all(np.diff(f) > 0):
        raise ValueError("thrust table: thrust must be strictly increasing")
    if not np.all(np.diff(us) >= 0):
        raise ValueError("thrust table: pulses must be monotone (non-decreasing)")
    return f, us


def thrust_to_pulse(f_n, table=DEFAULT_THRUST_TABLE, neutral_us: int = NEUTRAL_US) -> np.ndarray:
    """Thrust [N] → pulse [µs] (int64, same shape): interpolated, saturated at the table's
    ends; NaN → ``neutral_us``."""
    tf, tus = _check_table(table)
    f = np.asarray(f_n, dtype=float)
    us = np.interp(np.nan_to_num(f, nan=0.0), tf, tus)
    us = np.where(np.isnan(f), neutral_us, us)
    return np.rint(us).astype(np.int64)


def pulse_to_thrust(pulse_us, table=DEFAULT_THRUST_TABLE) -> np.ndarray:
    """Pulse [µs] → thrust [N]: the inverse of :func:`thrust_to_pulse` (for emulators and
    logs); pulses beyond the table saturate, a flat stretch maps to its mean thrust."""
    tf, tus = _check_table(table)
    us = np.asarray(pulse_us, dtype=float)
    u, inv = np.unique(tus, return_inverse=True)
    f = np.bincount(inv, weights=tf) / np.bincount(inv)
    if u.shape[0] == 1:
        return np.full(us.shape, float(f[0]))
    return np.interp(us, u, f)


# --------------------------------------------------------------------------------------
# Host link
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Ack:
    seq: int
    status: int


class ThrusterLink:
    """The Arduino thruster board on ``url`` (device path, pty path or pyserial URL)."""

    def __init__(self, url: str, baudrate: int = 115200, timeout: float = 0.2,
                 ready_timeout: float = 3.0, table=DEFAULT_THRUST_TABLE) -> None:
        self.url = url
        self.baudrate = baudrate
        self.timeout = float(timeout)
        self.ready_timeout = float(ready_timeout)
        _check_table(table)
        self.table = table
        self.port = None
        self.modem: ModemLines | None = None
        self.decoder = FrameDecoder()
        self.ready_line = b""
        self.angles_deg = tuple(float(a) for a in DEFAULT_ANGLES_DEG)
        self.notices: list[Frame] = []
        self._seq = 0
        # counters
        self.sent = 0
        self.acked = 0
        self.retries = 0
        self.bad_acks = 0

    @property
    def bad_frames(self) -> int:
        return self.decoder.bad_frames + self.bad_acks

    def stats(self) -> dict:
        return {"sent": self.sent, "acked": self.acked, "retries": self.retries,
                "bad_frames": self.bad_frames, "notices": len(self.notices)}

    def __enter__(self) -> "ThrusterLink":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- open / close
    def open(self) -> None:
        """Open the port and wait for the sketch's ready line (the board resets on open)."""
        try:
            self.port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.02)
        except (*PORT_ERRORS, ValueError) as e:
            raise ThrusterLinkError(f"cannot open {self.url}: {e}") from e
        self.modem = ModemLines(self.port)
        try:
            self.modem.set_dtr(True)  # asserting DTR is what resets a real Mega
        except RplidarError:
            pass
        deadline = time.monotonic() + self.ready_timeout
        seen = bytearray()
        while time.monotonic() < deadline:
            chunk = self._read(64)
            if not chunk:
                continue
            seen += chunk
            i = seen.find(READY_PREFIX)
            if i >= 0:
                j = seen.find(b"\n", i)
                if j >= 0:
                    self.ready_line = bytes(seen[i:j + 1])
                    self.decoder.feed(bytes(seen[j + 1:]))
                    return
        self.port.close()
        self.port = None
        raise ThrusterLinkError(
            f"no ready line ({READY_PREFIX.decode()} …) from {self.url} within "
            f"{self.ready_timeout} s; got {bytes(seen[-64:])!r}")

    def close(self) -> None:
        """Send neutral pulses (best effort), then close the port."""
        if self.port is None:
            return
        try:
            self.stop()
        except ThrusterLinkError:
            pass
        try:
            self.port.close()
        finally:
            self.port = None

    # ---- commands
    def send_thrust(self, f_n, angles_deg=None) -> Ack:
        f = np.asarray(f_n, dtype=float)
        if f.shape != (3,):
            raise ValueError(f"thrust must have shape (3,), got {f.shape}")
        return self.send_pulses(thrust_to_pulse(f, self.table), angles_deg)

    def send_pulses(self, pulses_us, angles_deg=None) -> Ack:
        if angles_deg is not None:
            a = np.asarray(angles_deg, dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"angles_deg must be 3 finite values, got {angles_deg!r}")
            self.angles_deg = tuple(float(x) for x in a)
        cdeg = np.rint(np.asarray(self.angles_deg) * 100.0).astype(np.int64)
        p = np.clip(np.asarray(pulses_us, dtype=np.int64), PULSE_MIN_US, PULSE_MAX_US)
        return self._transact(T_CMD, cmd_payload(cdeg, p))

    def heartbeat(self) -> Ack:
        return self._transact(T_HEARTBEAT, b"")

    def stop(self) -> Ack:
        return self.send_pulses([NEUTRAL_US] * 3)

    # ---- internals
    def _read(self, n: int) -> bytes:
        try:
            return self.port.read(max(n, self.port.in_waiting))
        except PORT_ERRORS as e:
            raise ThrusterLinkError(f"read from {self.url} failed: {e}") from e

    def _transact(self, ftype: int, payload: bytes) -> Ack:
        if self.port is None:
            raise ThrusterLinkError("link not open: call open() first")
        self._seq = (self._seq + 1) & 0xFF
        seq = self._seq
        frame = encode_frame(ftype, seq, payload)
        problem = ""
        for attempt in range(2):
            if attempt:
                self.retries += 1
            try:
                self.port.write(frame)
                self.port.flush()
            except PORT_ERRORS as e:
                raise ThrusterLinkError(f"write to {self.url} failed: {e}") from e
            self.sent += 1
            ack, problem = self._wait_ack(seq)
            if ack is not None:
                self.acked += 1
                return ack
        raise ThrusterLinkError(f"frame type 0x{ftype:02X} seq {seq} to {self.url}: {problem} "
                                f"(after 1 retry)")

    def _wait_ack(self, seq: int) -> tuple[Ack | None, str]:
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            for fr in self.decoder.feed(self._read(16)):
                if fr.ftype == T_STATUS:
                    self.notices.append(fr)
                elif fr.ftype == T_ACK and len(fr.payload) == 2 and fr.payload[0] == seq:
                    if fr.payload[1] == ACK_OK:
                        return Ack(seq, ACK_OK), ""
                    self.bad_acks += 1
                    return None, f"device rejected it (status {fr.payload[1]})"
                else:
                    self.bad_acks += 1  # stale or malformed ack, unknown frame type
        return None, f"no ACK within {self.timeout} s"
