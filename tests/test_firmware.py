"""Firmware in the loop (issue #22): the compiled ``firmware/thruster_link`` sketch on a
simulated ATmega2560 (simavr, ``firmware/simavr_harness``), over a pty, through the host's
real driver.

Every timing is read on the simulated MCU clock (cycles at 16 MHz) that the harness stamps on
each pulse and each UART byte, not on the wall clock, so a loaded machine changes how long a
test takes, not what it measures. Wall-clock timeouts are generous. Without the AVR
toolchain, the Arduino core or simavr every test here skips with the reason; ``.ci/run``
installs them (Debian 12: gcc-avr avr-libc arduino-core-avr simavr libsimavr-dev
libsimavrparts1) and builds with ``make -C firmware``.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import time

import numpy as np
import pytest

from console.io.thrusters import (
    NEUTRAL_US,
    T_ACK,
    T_CMD,
    T_HEARTBEAT,
    T_STATUS,
    ThrusterLink,
    cmd_payload,
    decode_frames,
    encode_frame,
    parse_cmd_payload,
)
from sim.emulators.simavr import (
    ELF,
    ESC_PINS,
    F_CPU,
    FIRMWARE_DIR,
    SERVO_PINS,
    FirmwareWorld,
    SimavrBoard,
    firmware_unavailable,
)

REASON = firmware_unavailable()  # builds the image and the harness when they are stale
pytestmark = pytest.mark.skipif(REASON is not None, reason=str(REASON))

WALL = 60.0  # s: wall-clock patience for anything the MCU clock decides
FRAME_S = 0.020  # the pulse frame (and the host's 50 Hz control period)
US_TOL = 1.0  # µs: two 0.5 µs timer steps
SIMAVR_BITS_PER_BYTE = 11  # simavr's UART times a parity bit even with parity off (8N1: 10)
WD_EARLY, WD_LATE = 0.0001, 0.001  # s: the watchdog's micros() steps + one loop() pass


# ---------------------------------------------------------------- helpers
def cmd(seq: int, pulses, angles=(9000, -3000, -15000)) -> bytes:
    return encode_frame(T_CMD, seq, cmd_payload(angles, pulses))


def servo_map_us(cdeg: int) -> float:
    """The sketch's servoUs(): Arduino's integer map() of the clamped angle."""
    c = max(-18000, min(18000, cdeg))
    return (c + 18000) * (2400 - 544) // 36000 + 544


class Raw:
    """The host end of the board's pty as a raw file descriptor."""

    def __init__(self, board: SimavrBoard) -> None:
        self.fd = os.open(board.port, os.O_RDWR | os.O_NOCTTY)

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]

    def close(self) -> None:
        os.close(self.fd)


def booted(board: SimavrBoard) -> Raw:
    assert board.wait_for(lambda: b"READY thruster_link v1\n" in board.tx, WALL), board.exited
    return Raw(board)


def acks(board: SimavrBoard) -> list[tuple[int, int, int]]:
    """(cycle, echoed seq, status) of every ACK the firmware sent."""
    return [(c, f.payload[0], f.payload[1]) for c, f in board.frames_sent() if f.ftype == T_ACK]


def wait_ack(board: SimavrBoard, seq: int) -> int:
    """Cycle of the ACK for ``seq``: its first byte, written as the firmware applies the
    frame."""
    got: list[int] = []

    def seen() -> bool:
        got[:] = [c for c, s, _ in acks(board) if s == seq]
        return bool(got)

    assert board.wait_for(seen, WALL), (seq, acks(board)[-5:], board.exited)
    return got[0]


def settled_width(board: SimavrBoard, pin: int, after: int, n: int = 5) -> float:
    """Median width [µs] of the first ``n`` pulses on ``pin`` that start after ``after``
    (the harness reports every pulse: tolerance 0)."""
    def pulses():
        return [(c, w) for c, w in board.widths_after(pin, after) if c - w * 16 > after]

    assert board.wait_for(lambda: len(pulses()) >= n, WALL), (pin, pulses(), board.exited)
    return statistics.median(w for _, w in pulses()[:n])


# ---------------------------------------------------------------- build
def test_image_is_built_for_the_mega_with_warnings_as_errors() -> None:
    """The image CI runs is the one the lab flashes: an AVR ELF + Intel hex for the
    ATmega2560 at 16 MHz; the sketch and pulse_out compile with -Wall -Wextra -Werror."""
    with open(ELF, "rb") as f:
        head = f.read(20)
    assert head[:4] == b"\x7fELF" and int.from_bytes(head[18:20], "little") == 83  # EM_AVR
    assert (ELF.parent / "thruster_link.hex").read_text().startswith(":")
    dry = subprocess.run(["make", "-n", "-B", "-C", str(FIRMWARE_DIR), "image"],
                         capture_output=True, text=True, timeout=60)
    assert dry.returncode == 0, dry.stderr
    ours = [ln for ln in dry.stdout.splitlines()
            if ("thruster_link.ino.cpp " in ln or "pulse_out.cpp " in ln) and " -c " in ln]
    assert len(ours) == 2, dry.stdout[-2000:]
    for ln in ours:
        assert "-Werror" in ln and "-Wextra" in ln and "-mmcu=atmega2560" in ln, ln
        assert "-DF_CPU=16000000L" in ln, ln
    core = [ln for ln in dry.stdout.splitlines()
            if "cores/arduino/" in ln and " -c " in ln and not ln.endswith(".S.o")]
    assert len(core) > 10 and all("-Werror" in ln for ln in core), core
    assert "avrdude -p atmega2560 -c wiring" in subprocess.run(
        ["make", "-n", "-C", str(FIRMWARE_DIR), "flash", "PORT=/dev/ttyACM0"],
        capture_output=True, text=True, timeout=60).stdout


# ---------------------------------------------------------------- pulses
def test_commands_give_the_right_pulse_widths() -> None:
    """Boot: ESCs neutral, servos at the centre of the placeholder map, no notice. Each CMD
    then sets every pin's pulse to the commanded width (ESCs clamped to 1000-2000 µs, angles
    to ±180°), within 1 µs: two 0.5 µs steps of the Servo library's scheme (median of 5
    pulses; a single pulse can be a few µs off when another interrupt delays an edge)."""
    with SimavrBoard(speed=0, tolerance_cycles=0) as board:
        raw = booted(board)
        try:
            boot = board.cycle
            for pin in ESC_PINS:
                assert abs(settled_width(board, pin, boot) - NEUTRAL_US) <= US_TOL
            for pin in SERVO_PINS:
                assert abs(settled_width(board, pin, boot) - servo_map_us(0)) <= US_TOL
            cases = [
                (1, (9000, -3000, -15000), (1900, 1100, 1234)),
                (2, (-18000, 17999, 20000), (900, 2100, 1500)),  # clamped both ways
                (3, (1, -1, 0), (1001, 1999, 1750)),
            ]
            for seq, angles, pulses in cases:
                raw.write(cmd(seq, pulses, angles))
                t = wait_ack(board, seq)
                for pin, want in zip(ESC_PINS, pulses):
                    want = min(max(want, 1000), 2000)
                    got = settled_width(board, pin, t)
                    assert abs(got - want) <= US_TOL, (seq, pin, got, want)
                for pin, a in zip(SERVO_PINS, angles):
                    got = settled_width(board, pin, t)
                    assert abs(got - servo_map_us(a)) <= US_TOL, (seq, pin, got, a)
            # 50 Hz on every pin: a frame every 20 ms of MCU time
            starts = [c - w * F_CPU / 1e6 for c, w in board.widths_after(9, boot)]
            period = np.diff(starts) / F_CPU
            assert np.all(np.abs(period - FRAME_S) < 1e-5), period
            assert board.notices == []
        finally:
            raw.close()


def test_host_driver_thrust_reaches_the_pins() -> None:
    """console.io.thrusters.ThrusterLink (the driver the thruster thread uses): thrust →
    the thrust table's pulses and the azimuth angles → the firmware's pins; close() sends
    neutral first."""
    with SimavrBoard(speed=1.0, tolerance_cycles=0) as board:
        link = ThrusterLink(board.port)
        link.open()
        try:
            assert link.ready_line == b"READY thruster_link v1\n"
            ack = link.send_thrust(np.array([2.5, -2.5, 0.25]), angles_deg=(90, -30, -150))
            t = wait_ack(board, ack.seq)
            for pin, want in zip(ESC_PINS, (1900, 1100, 1545)):
                assert abs(settled_width(board, pin, t) - want) <= US_TOL, pin
            for pin, a in zip(SERVO_PINS, (9000, -3000, -15000)):
                assert abs(settled_width(board, pin, t) - servo_map_us(a)) <= US_TOL, pin
            assert link.heartbeat().status == 0
        finally:
            link.close()
        t = acks(board)[-1][0]
        for pin in ESC_PINS:
            assert abs(settled_width(board, pin, t) - NEUTRAL_US) <= US_TOL
        assert link.retries == 0 and link.bad_frames == 0


# ---------------------------------------------------------------- watchdog
def test_watchdog_neutral_500_ms_after_the_last_good_frame_and_one_notice() -> None:
    """The last CMD, then 3 HEARTBEATs 0.25 s later (they do not feed the watchdog), then
    nothing: every ESC pulse is 1500 µs from 500 ms after the last CMD (± one 20 ms frame,
    on the MCU clock), one STATUS notice (code 1, the last CMD's seq) and no other; the
    servos keep their angle; the next CMD re-arms it."""
    with SimavrBoard(speed=1.0, tolerance_cycles=0) as board:
        raw = booted(board)
        try:
            raw.write(cmd(41, (1800, 1200, 1650)))
            t_last = wait_ack(board, 41)
            assert board.wait_for(lambda: board.cycle >= t_last + 0.25 * F_CPU, WALL)
            raw.write(b"".join(encode_frame(T_HEARTBEAT, s) for s in (42, 43, 44)))
            t_hb = wait_ack(board, 44)
            assert t_hb < t_last + 0.45 * F_CPU, "the heartbeats came too late to tell"
            assert board.wait_for(lambda: board.timeouts >= 1, WALL), board.exited
            t_status, payload = board.notices[0]
            assert payload == bytes([1, 41])
            assert 0.5 - WD_EARLY <= (t_status - t_last) / F_CPU <= 0.5 + WD_LATE
            dts = []
            for pin in ESC_PINS:
                def started(pin=pin):  # (rising edge, width) of pulses begun after t_last
                    return [(c - w * F_CPU / 1e6, w) for c, w in board.widths_after(pin, t_last)
                            if c - w * F_CPU / 1e6 > t_last]

                def neutral(pin=pin):
                    return [(r, w) for r, w in started(pin) if abs(w - NEUTRAL_US) < 5]

                assert board.wait_for(lambda: bool(neutral()), WALL), pin
                rise = neutral()[0][0]
                dts.append((rise - t_last) / F_CPU)
                # nothing neutral before it: the commanded pulse held until the watchdog
                before = [w for r, w in started() if r < rise]
                assert before and all(abs(w - NEUTRAL_US) > 100 for w in before), before
            # the first neutral pulse starts within one 20 ms frame of the watchdog
            assert all(0.5 - WD_EARLY <= dt <= 0.5 + FRAME_S + WD_LATE for dt in dts), dts
            print(f"\nlast good frame -> neutral pulses (MCU clock): "
                  f"{', '.join(f'{dt * 1e3:.1f}' for dt in dts)} ms; STATUS after "
                  f"{(t_status - t_last) / F_CPU * 1e3:.2f} ms")
            servo = settled_width(board, 3, t_status)
            assert abs(servo - servo_map_us(9000)) <= US_TOL
            assert board.wait_mcu(1.2, WALL)
            assert board.timeouts == 1, board.notices
            assert board.tx.count(b"READY thruster_link v1\n") >= 2  # not driven: repeats
            raw.write(cmd(45, (1600, 1600, 1600)))
            t = wait_ack(board, 45)
            assert abs(settled_width(board, 10, t) - 1600) <= US_TOL
            assert board.wait_for(lambda: board.timeouts == 2, WALL)
            assert board.notices[1][1] == bytes([1, 45])
        finally:
            raw.close()


def test_garbage_bad_checksum_and_truncated_frames_are_ignored() -> None:
    """One stream: garbage, a good CMD, a CMD with a bad checksum, more garbage, a CMD cut
    off after 9 bytes followed at once by a good CMD, an impossible length, a HEARTBEAT. The
    firmware ACKs exactly the good frames, in order, and applies the good CMD that follows
    the truncated one (its bytes are rescanned, as the host's decoder does)."""
    bad = bytearray(cmd(11, (1100, 1100, 1100)))
    bad[-1] ^= 0x01
    stream = (b"\x00\x13garbage\xaa\x00" + cmd(10, (1700, 1300, 1500)) + bytes(bad)
              + b"\xaa\x13\xaa\xaa" + cmd(12, (1999, 1999, 1999))[:9]
              + cmd(13, (1250, 1750, 1600)) + b"\xaa\x55\x01\x0e\xff"
              + encode_frame(T_HEARTBEAT, 14))
    with SimavrBoard(speed=0, tolerance_cycles=0) as board:
        raw = booted(board)
        try:
            start = board.cycle
            raw.write(stream)
            t = wait_ack(board, 14)
            assert [(s, st) for _, s, st in acks(board)] == [(10, 0), (13, 0), (14, 0)]
            for pin, want in zip(ESC_PINS, (1250, 1750, 1600)):
                assert abs(settled_width(board, pin, t) - want) <= US_TOL
                seen = [w for _, w in board.widths_after(pin, start)]
                assert not any(abs(w - 1100) < 5 or abs(w - 1999) < 5 for w in seen), seen
            assert board.notices == []
        finally:
            raw.close()


def test_firmware_decodes_like_the_hosts_frame_decoder_on_a_random_stream() -> None:
    """A seeded random stream of good CMDs and HEARTBEATs, bad lengths, unknown types,
    frames with a flipped byte, truncated frames and garbage full of AA and 55 bytes: the
    firmware ACKs exactly the frames console.io.thrusters.FrameDecoder finds in it, with
    the status the protocol gives each, in order, and ends on the last good CMD's pulses.
    (Every frame that earns an 8-byte ACK comes with at least 8 bytes, so the reply never
    outruns the line.)"""
    rng = np.random.default_rng(22)
    parts, seq = [], 0
    for _ in range(160):
        seq = (seq + 1) & 0xFF
        kind = rng.integers(7)
        pulses = [int(x) for x in rng.integers(1000, 2001, 3)]
        if kind == 0:
            parts.append(cmd(seq, pulses))
        elif kind == 1:
            parts.append(encode_frame(T_HEARTBEAT, seq) + bytes(rng.integers(0, 256, 4)))
        elif kind == 2:
            parts.append(encode_frame(T_CMD, seq, bytes(rng.integers(0, 256, 3))))
        elif kind == 3:
            parts.append(encode_frame(0x33, seq, bytes(rng.integers(0, 256, 2))))
        elif kind == 4:
            f = bytearray(cmd(seq, pulses))
            f[int(rng.integers(2, len(f)))] ^= int(rng.integers(1, 256))
            parts.append(bytes(f))
        elif kind == 5:
            parts.append(cmd(seq, pulses)[:int(rng.integers(1, 17))])
        else:
            parts.append(bytes(rng.choice([0xAA, 0x55, 0x00, 0x01, 0x0C, 0xFF],
                                          int(rng.integers(1, 12)))))
    stream = b"".join(parts) + b"\x00" * 40 + encode_frame(T_HEARTBEAT, 0xEE)
    frames, _ = decode_frames(stream)
    want = [(f.seq, 1 if f.ftype == T_CMD and len(f.payload) != 12 else
             0 if f.ftype in (T_CMD, T_HEARTBEAT) else 2) for f in frames]
    last_cmd = [f for f in frames if f.ftype == T_CMD and len(f.payload) == 12][-1]
    assert len(want) > 60 and any(s == 1 for _, s in want) and any(s == 2 for _, s in want)
    with SimavrBoard(speed=0, tolerance_cycles=0) as board:
        raw = booted(board)
        try:
            raw.write(stream)
            assert board.wait_for(lambda: len(acks(board)) >= len(want)
                                  and acks(board)[-1][1] == 0xEE, WALL), len(acks(board))
            assert [(s, st) for _, s, st in acks(board)] == want
            t = acks(board)[-1][0]
            for pin, us in zip(ESC_PINS, parse_cmd_payload(last_cmd.payload)[1]):
                assert abs(settled_width(board, pin, t) - us) <= US_TOL
        finally:
            raw.close()


# ---------------------------------------------------------------- host + board
HOST = r"""
import signal, sys, time
import numpy as np
from console.config import config_from_dict
from console.io.hardware import ThrusterDevice
import threading
stop = threading.Event()
dev = ThrusterDevice(sys.argv[1], config_from_dict({}).hardware, stop)
th = threading.Thread(target=dev.run, daemon=True)
th.start()
loop_alive = [True]
signal.signal(signal.SIGUSR1, lambda *a: loop_alive.__setitem__(0, False))
print("started", flush=True)
while True:
    if loop_alive[0]:
        dev.command = (time.monotonic(), np.array([2.0, 2.0, 2.0]))
    time.sleep(0.02)
"""


def _frames_in(board: SimavrBoard) -> list[tuple[int, int, int]]:
    """(cycle of its ACK, seq, ESC pin 9's µs or -1) of every valid frame the board
    received, paired in order with the ACKs it sent (it answers each valid frame once)."""
    from console.io.thrusters import FrameDecoder, parse_cmd_payload

    dec, got = FrameDecoder(), []
    with board._cond:
        log = list(board.rx_log)
    for _, b in log:
        for fr in dec.feed(bytes([b])):
            us = parse_cmd_payload(fr.payload)[1][0] if fr.ftype == T_CMD else -1
            got.append((fr.seq, us))
    a = acks(board)
    assert [s for _, s, _ in a] == [s for s, _ in got][:len(a)]
    return [(c, s, us) for (c, _, _), (s, us) in zip(a, got)]


def test_host_stale_guard_then_board_watchdog_in_the_documented_order() -> None:
    """docs/hardware.md: a loop that stops commanding → the thruster thread sends zero thrust
    once the command is older than 0.25 s, and the board keeps being fed (no notice); a host
    process that freezes → no frame at all → the board's own watchdog, 0.5 s after the last
    frame. Read on the MCU clock from the frames the board received."""
    from _helpers import REPO_ROOT

    with SimavrBoard(speed=1.0, tolerance_cycles=0) as board:
        env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
        host = subprocess.Popen([sys.executable, "-c", HOST, board.port], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            assert board.wait_for(lambda: any(abs(p - 1820) < 3 for p in board.pulses), WALL), \
                (board.pulses, host.poll())
            assert board.wait_mcu(0.5, WALL)
            c_sig = board.cycle
            host.send_signal(signal.SIGUSR1)  # the loop "dies": its command goes stale
            assert board.wait_for(lambda: all(abs(p - NEUTRAL_US) < 3 for p in board.pulses),
                                  WALL), board.pulses
            assert board.wait_mcu(0.7, WALL)
            assert board.timeouts == 0, "the stale guard keeps the board fed"
            host.send_signal(signal.SIGSTOP)  # the process freezes
            assert board.wait_for(lambda: board.timeouts == 1, WALL), board.exited
            frames = _frames_in(board)
            first_zero = min(c for c, _, us in frames if us == NEUTRAL_US and c > c_sig)
            assert all(us == NEUTRAL_US for c, _, us in frames if c >= first_zero)
            t_status = board.notices[0][0]
            last_frame = max(c for c, _, _ in frames if c < t_status)
            stale = (first_zero - c_sig) / F_CPU
            wd = (t_status - last_frame) / F_CPU
            # the host's 0.25 s is host wall time (a loaded host's own loop may go stale
            # before the signal), so only its order is checked here: well before the
            # board's 0.5 s, which therefore never fired while the host was alive
            assert stale < 0.5 - FRAME_S, stale
            assert 0.5 - WD_EARLY <= wd <= 0.5 + WD_LATE, wd
            assert first_zero < last_frame < t_status
            assert sum(1 for c, _, _ in frames if first_zero <= c < t_status) > 10
            print(f"\nstale guard: zero thrust {stale * 1e3:.0f} ms after the loop stopped; "
                  f"board watchdog: STATUS {wd * 1e3:.1f} ms after the last frame")
        finally:
            host.send_signal(signal.SIGCONT)
            host.kill()
            host.wait(timeout=WALL)


@pytest.mark.slow
def test_mission_on_hardware_backend_through_the_firmware_reaches_its_goal() -> None:
    """``run --backend hardware`` against ``emulate --firmware simavr``'s world: the vessel's
    thrust is the thrust table applied to the pulses the real firmware makes."""
    from console.apps.hardware_run import run_on_hardware
    from console.missions.scenario import scenario_from_dict

    sc = scenario_from_dict({
        "name": "short-fw", "description": "4 m of open water", "time_limit_s": 40.0,
        "map": {"builtin": "mclab", "known": True},
        "start": {"pose": [2.0, 3.2, 0.0]}, "goal": {"position": [6.0, 3.2]}})
    with FirmwareWorld(sc, seed=1) as world:
        host, port = world.qtm_address
        devices = {"lidar": world.lidar_port, "thrusters": world.thrusters_port,
                   "qtm": f"{host}:{port}"}
        rep = run_on_hardware(sc, devices).report
        truth = world.truth()
        board = world.arduino
        assert isinstance(board, SimavrBoard)
        assert rep["reached_goal"], (rep["outcome"], rep["events"][-10:])
        assert rep["failsafe_stops"] == 0 and rep["faults"] == [], rep["events"][-10:]
        assert not truth["collided"]
        assert np.hypot(*(truth["eta"][:2] - sc.goal)) < sc.config.los.goal_radius_m + 0.15
        moved = {p: max(abs(w - NEUTRAL_US) for _, q, w in board.pulse_log if q == p)
                 for p in ESC_PINS}
        # the firmware's pulses drove it (thruster 1, athwartships at 90°, idles going ahead)
        assert sum(v > 50 for v in moved.values()) >= 2, moved
        assert board.acks > 200 and board.mcu_time() > 5.0


def test_emulate_firmware_simavr_serves_the_real_board(tmp_path) -> None:
    """``usv-console emulate --firmware simavr`` prints the devices; its thruster port is the
    firmware (its ready line, its ACK); SIGTERM ends it and its harness."""
    import json

    from _helpers import REPO_ROOT

    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "console", "emulate", "--firmware", "simavr"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        devices = json.loads(proc.stdout.readline())
        link = ThrusterLink(devices["thrusters"], ready_timeout=WALL)
        link.open()
        assert link.ready_line == b"READY thruster_link v1\n"
        assert link.send_thrust(np.zeros(3)).status == 0
        link.close()
        kids = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True)
        assert kids.stdout.split(), "the harness runs as a child of emulate"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=WALL) == 0, proc.stderr.read()[-2000:]
        for pid in kids.stdout.split():
            assert not os.path.exists(f"/proc/{pid}") or \
                open(f"/proc/{pid}/stat").read().split()[2] == "Z"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ---------------------------------------------------------------- emulator vs firmware
def _collect(port: str, stream_parts, done, timeout: float = WALL) -> bytes:
    """Open ``port`` raw, wait for the ready line, write the parts (a part that is a float
    waits that long), and read until ``done(bytes)``."""
    fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    out = bytearray()
    try:
        def pump(until, timeout=WALL):
            t0 = time.monotonic()
            while not until(bytes(out)) and time.monotonic() - t0 < timeout:
                try:
                    out.extend(os.read(fd, 4096))
                except BlockingIOError:
                    time.sleep(0.002)
            return until(bytes(out))

        assert pump(lambda b: b"\n" in b), bytes(out)
        for part in stream_parts:
            if isinstance(part, float):
                time.sleep(part)
            else:
                os.write(fd, part)
        pump(done, timeout)
    finally:
        os.close(fd)
    return bytes(out)


AGREE_STREAM = [
    b"\x00\x13junk\xaa\x00\xaa\xaa" + encode_frame(T_HEARTBEAT, 1),
    cmd(2, (1700, 1300, 1500)) + encode_frame(T_CMD, 3, b"\x01\x02")       # bad length
    + encode_frame(0x07, 4, b"\x09") + b"\xaa\x55\x01\x05\x40zz"             # unknown type; len > 32
    + (lambda f: f[:-1] + bytes([f[-1] ^ 0x20]))(cmd(5, (1000, 1000, 1000)))  # bad checksum
    + cmd(6, (900, 2100, 1600)) + cmd(7, (1234, 1432, 1876)),
    cmd(8, (1240, 1440, 1880))[:11] + b"\x01" * 8                            # truncated, filler
    + encode_frame(T_HEARTBEAT, 9) + cmd(10, (1250, 1450, 1890)),
]


def _two_ready_and_status(b: bytes) -> bool:
    i = b.find(b"\xaa\x55\x82")
    return i >= 0 and b.find(b"READY thruster_link v1\n", i) >= 0


def test_python_emulator_and_firmware_agree_byte_for_byte() -> None:
    """The same byte stream into sim/emulators/arduino.py and into the firmware: the same
    bytes come back (ready line, every ACK with its status and the device's seq, the
    watchdog's STATUS, the ready line it repeats), and the same ESC pulses result."""
    from sim.emulators.arduino import ArduinoEmulator

    with ArduinoEmulator() as emu:
        py = _collect(emu.port, AGREE_STREAM, _two_ready_and_status)
        py_pulses = list(emu.pulses)
    with SimavrBoard(speed=1.0, tolerance_cycles=0) as board:
        fw = _collect(board.port, AGREE_STREAM, _two_ready_and_status)
        t = wait_ack(board, 10)
        applied = [settled_width(board, p, t, n=3) for p in ESC_PINS]
        t_status = board.notices[0][0]
        after = [settled_width(board, p, t_status, n=3) for p in ESC_PINS]
    assert _two_ready_and_status(py) and _two_ready_and_status(fw), (py, fw)
    cut = lambda b: b[:b.find(b"READY", b.find(b"\xaa\x55\x82")) + 23]  # noqa: E731
    assert cut(py) == cut(fw), (cut(py).hex(), cut(fw).hex())
    assert len(cut(fw)) == 23 + 8 * 8 + 8 + 23  # READY, 8 ACKs, STATUS, READY
    assert all(abs(w - u) <= US_TOL for w, u in zip(applied, (1250, 1450, 1890))), applied
    assert py_pulses == [1500, 1500, 1500]  # after the watchdog, both
    assert all(abs(w - NEUTRAL_US) <= US_TOL for w in after), after


def test_emulator_also_recovers_the_frame_after_a_truncated_one() -> None:
    """The case where the two parsers differed before the emulator took the host's decoder
    (the firmware's side is in test_garbage_bad_checksum_and_truncated_frames_are_ignored)."""
    from sim.emulators.arduino import ArduinoEmulator

    stream = [cmd(1, (1240, 1440, 1880))[:9] + cmd(2, (1250, 1450, 1890))]
    with ArduinoEmulator() as emu:
        out = _collect(emu.port, stream, lambda b: b"\xaa\x55\x81" in b, timeout=1.0)
        assert b"\xaa\x55\x81" in out and emu.pulses == [1250, 1450, 1890]


# ---------------------------------------------------------------- throughput
def test_sustained_frame_rate_without_loss() -> None:
    """CMD frames back to back at the line rate (115200 8N1; the Mega's UBRR gives 117647
    baud): every one is ACKed in order, none lost; the rate on the MCU clock is the wire's
    (18-byte frames). HEARTBEATs at the line rate are the exception: their 8-byte ACKs are
    longer than the 6-byte frames, the transmitter falls behind, and the 64-byte receive
    buffer overflows (a host that waits for each ACK, as ThrusterLink does, never gets there)."""
    n = 400
    with SimavrBoard(speed=0) as board:
        raw = booted(board)
        try:
            base = len(board.rx_log)
            raw.write(b"".join(cmd(i & 0xFF, (1100 + i, 1500, 1900 - i)) for i in range(1, n + 1)))
            assert board.wait_for(lambda: len(acks(board)) >= n, WALL), len(acks(board))
            a = acks(board)
            assert [s for _, s, _ in a] == [i & 0xFF for i in range(1, n + 1)]
            assert all(st == 0 for _, _, st in a)
            t0 = board.rx_log[base][0]
            fps = (n - 1) / ((a[-1][0] - a[0][0]) / F_CPU)
            wire = 117647 / SIMAVR_BITS_PER_BYTE / 18
            assert 0.98 * wire <= fps <= 1.01 * wire, (fps, wire)
            assert (a[0][0] - t0) / F_CPU < 0.005
            # heartbeats at line rate: ACK traffic exceeds the wire, frames are lost
            m = 300
            board.wait_mcu(0.05, WALL)
            k0 = len(acks(board))
            raw.write(b"".join(encode_frame(T_HEARTBEAT, i & 0xFF) for i in range(m)))
            assert board.wait_mcu(0.5, WALL)
            got = len(acks(board)) - k0
            assert got < m, "expected the heartbeat flood to overflow the receive buffer"
            print(f"\nCMD at line rate: {fps:.0f} frames/s, {n}/{n} ACKed; HEARTBEAT flood: "
                  f"{got}/{m} ACKed")
        finally:
            raw.close()


def test_status_and_ack_frames_parse_on_the_host() -> None:
    """The device's own frames decode with the host's FrameDecoder (the device seq runs)."""
    with SimavrBoard(speed=0) as board:
        raw = booted(board)
        try:
            raw.write(encode_frame(T_HEARTBEAT, 200) + cmd(201, (1500, 1500, 1500)))
            wait_ack(board, 201)
            assert board.wait_for(lambda: board.timeouts == 1, WALL)
            frames = [f for _, f in board.frames_sent()]
            assert [(f.ftype, f.seq) for f in frames] == [(T_ACK, 0), (T_ACK, 1), (T_STATUS, 2)]
        finally:
            raw.close()
