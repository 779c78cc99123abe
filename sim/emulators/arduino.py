"""Arduino Mega thruster-board emulator on a pty pair (issue 7 item 4, thruster part).

Behaves like ``firmware/thruster_link/thruster_link.ino``: after ``boot_delay`` s it prints the
ready line, then parses frames with the same byte state machine as the sketch, answers every
valid CMD/HEARTBEAT with an ACK, and runs the 0.5 s watchdog (no valid CMD for ``watchdog_s``
→ motor pulses neutral and one STATUS timeout notice). Outputs for tests: :attr:`pulses`
(motor µs, pins 9, 10, 11), :attr:`angles_cdeg` (servo centi-degrees, pins 3, 5, 6),
:attr:`timeouts` and :attr:`timeout_times`.

Fault injection: ``drop_ack_every`` = N drops every Nth ACK; ``corrupt_every`` = N flips one
byte of every Nth frame the device sends.
"""

from __future__ import annotations

import os
import select
import threading
import time

from console.io.thrusters import (
    ACK_BAD_LENGTH,
    ACK_OK,
    ACK_UNKNOWN_TYPE,
    NEUTRAL_US,
    PULSE_MAX_US,
    PULSE_MIN_US,
    READY_LINE,
    STATUS_TIMEOUT,
    T_ACK,
    T_CMD,
    T_HEARTBEAT,
    T_STATUS,
    FrameDecoder,
    encode_frame,
    parse_cmd_payload,
)
from sim.emulators.pty import PtyDevice

READY_REPEAT_S = 1.0
"""The ready line is repeated this often while the board is not armed (sketch: READY_MS)."""


class ArduinoEmulator(PtyDevice):
    _thread_name = "arduino-emulator"

    def __init__(self, boot_delay: float = 0.1, watchdog_s: float = 0.5,
                 drop_ack_every: int = 0, corrupt_every: int = 0, rt_priority: int = 0) -> None:
        self.rt_priority = int(rt_priority)
        self.boot_delay = float(boot_delay)
        self.watchdog_s = float(watchdog_s)
        self.drop_ack_every = int(drop_ack_every)
        self.corrupt_every = int(corrupt_every)
        # outputs
        self.pulses = [NEUTRAL_US] * 3
        self.angles_cdeg = [9000, -3000, -15000]
        # counters / log
        self.commands = 0
        self.heartbeats = 0
        self.bad_checksum = 0
        self.acks_sent = 0
        self.acks_dropped = 0
        self.frames_out = 0
        self.timeouts = 0
        self.timeout_times: list[float] = []
        self.last_cmd_time: float | None = None
        self.last_seq = 0
        self.ready = False
        # parser: the host's decoder (the sketch decodes the same way, tests/test_firmware.py)
        self._decoder = FrameDecoder()
        self._ftype = self._seq = self._len = 0
        self._payload = bytearray()
        self._armed = False
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._ready_sent = 0.0
        self._start_pty()

    # ---- protocol (mirrors the sketch's parseByte / handleFrame)
    def _parse_byte(self, b: int) -> None:
        """One received byte. The sketch decodes as the host's FrameDecoder does (a bad or
        truncated frame is rescanned from the byte after its sync, so the good frame after
        it is not lost): so does this, with the decoder itself."""
        before = self._decoder.bad_checksum
        for fr in self._decoder.feed(bytes([b])):
            self._ftype, self._seq = fr.ftype, fr.seq
            self._len, self._payload = len(fr.payload), bytearray(fr.payload)
            self._handle_frame()
        self.bad_checksum += self._decoder.bad_checksum - before

    def _handle_frame(self) -> None:
        status = ACK_OK
        if self._ftype == T_CMD:
            if self._len != 12:
                status = ACK_BAD_LENGTH
            else:
                angles, pulses = parse_cmd_payload(bytes(self._payload))
                self.angles_cdeg = list(angles)
                self.pulses = [min(max(p, PULSE_MIN_US), PULSE_MAX_US) for p in pulses]
                self.commands += 1
                self.last_seq = self._seq
                self.last_cmd_time = time.monotonic()
                self._armed = True
        elif self._ftype == T_HEARTBEAT:
            self.heartbeats += 1
        else:
            status = ACK_UNKNOWN_TYPE
        if self.drop_ack_every and (self.acks_sent + self.acks_dropped + 1) % self.drop_ack_every == 0:
            self.acks_dropped += 1
            return
        self.acks_sent += 1
        self._send(T_ACK, bytes([self._seq, status]))

    def _watchdog(self) -> None:
        if self._armed and time.monotonic() - self.last_cmd_time >= self.watchdog_s:
            self._armed = False
            self.pulses = [NEUTRAL_US] * 3
            self.timeouts += 1
            self.timeout_times.append(time.monotonic())
            self._send(T_STATUS, bytes([STATUS_TIMEOUT, self.last_seq]))

    # ---- I/O
    def _send(self, ftype: int, payload: bytes) -> None:
        frame = bytearray(encode_frame(ftype, self.frames_out & 0xFF, payload))
        self.frames_out += 1
        if self.corrupt_every and self.frames_out % self.corrupt_every == 0:
            frame[-1] ^= 0x5A
        self._write(bytes(frame))

    def _write(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except OSError:
            pass

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if not self.ready and now - self._t0 >= self.boot_delay:
                self.ready = True
                self._write(READY_LINE)
                self._ready_sent = now
            elif self.ready and not self._armed and now - self._ready_sent >= READY_REPEAT_S:
                # as the sketch: repeat the ready line while no host drives the board, so a
                # host that opens the port later (a pty does not reset us) still sees one
                self._write(READY_LINE)
                self._ready_sent = now
            try:
                r, _, _ = select.select([self._master], [], [], 0.005)
            except (OSError, ValueError):
                return
            data = b""
            if r:
                try:
                    data = os.read(self._master, 4096)
                except OSError:
                    time.sleep(0.005)
            with self._lock:
                if self.ready:  # bytes before the sketch runs are lost, as on the board
                    for b in data:
                        self._parse_byte(b)
                    self._watchdog()
