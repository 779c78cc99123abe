"""Thruster link (console.io.thrusters) and the Arduino emulator (sim.emulators.arduino)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from console.io.thrusters import (
    DEFAULT_THRUST_TABLE,
    T_ACK,
    T_CMD,
    T_HEARTBEAT,
    T_STATUS,
    ThrusterLink,
    ThrusterLinkError,
    cmd_payload,
    decode_frames,
    encode_frame,
    parse_cmd_payload,
    thrust_to_pulse,
)
from sim.emulators.arduino import ArduinoEmulator


def wait_for(pred, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


# ---------------------------------------------------------------- framing
def test_encode_frame_layout_and_checksum() -> None:
    fr = encode_frame(T_HEARTBEAT, 7)
    assert fr == bytes([0xAA, 0x55, 0x02, 0x07, 0x00, 0x02 ^ 0x07 ^ 0x00])
    p = cmd_payload([9000, -3000, -15000], [1500, 1100, 1900])
    assert len(p) == 12
    assert p[:2] == (9000).to_bytes(2, "little")
    assert p[2:4] == (-3000).to_bytes(2, "little", signed=True)
    assert p[6:8] == (1500).to_bytes(2, "little")
    assert parse_cmd_payload(p) == ((9000, -3000, -15000), (1500, 1100, 1900))


def test_round_trip_and_checksum_rejection() -> None:
    a = encode_frame(T_CMD, 1, cmd_payload([0, 1, 2], [1500, 1600, 1400]))
    b = encode_frame(T_ACK, 2, bytes([1, 0]))
    frames, dec = decode_frames(a + b)
    assert [(f.ftype, f.seq) for f in frames] == [(T_CMD, 1), (T_ACK, 2)]
    assert parse_cmd_payload(frames[0].payload) == ((0, 1, 2), (1500, 1600, 1400))
    bad = bytearray(a)
    bad[8] ^= 0x01
    frames, dec = decode_frames(bytes(bad) + b)
    assert [(f.ftype, f.seq) for f in frames] == [(T_ACK, 2)]
    assert dec.bad_checksum == 1


def test_resync_after_garbage_and_split_feeds() -> None:
    a = encode_frame(T_HEARTBEAT, 3)
    b = encode_frame(T_STATUS, 4, bytes([1, 3]))
    data = b"\x00\xaa\x13garbage\xaa" + a + b"\xaa\x55\x01\x09\xff" + b
    frames, dec = decode_frames(data)
    assert [(f.ftype, f.seq) for f in frames] == [(T_HEARTBEAT, 3), (T_STATUS, 4)]
    assert dec.bad_length == 1 and dec.skipped_bytes > 0
    # byte by byte gives the same
    _, dec2 = decode_frames(b"")
    got = [f for ch in data for f in dec2.feed(bytes([ch]))]
    assert [(f.ftype, f.seq) for f in got] == [(T_HEARTBEAT, 3), (T_STATUS, 4)]


# ---------------------------------------------------------------- calibration
def test_thrust_to_pulse_mapping() -> None:
    assert thrust_to_pulse(0.0) == 1500
    assert list(thrust_to_pulse([-2.5, 2.5])) == [1100, 1900]
    assert list(thrust_to_pulse([-10.0, 10.0])) == [1100, 1900]  # saturation
    assert list(thrust_to_pulse([np.nan, 1.0, np.nan])) == [1500, 1670, 1500]
    f = np.linspace(-3, 3, 601)
    assert np.all(np.diff(thrust_to_pulse(f)) >= 0)
    assert thrust_to_pulse(0.25) == 1545  # interpolated
    # override table
    table = ((-1.0, 1200), (0.0, 1500), (1.0, 1800))
    assert list(thrust_to_pulse([-1.0, 0.5, 5.0], table)) == [1200, 1650, 1800]
    with pytest.raises(ValueError):
        thrust_to_pulse(0.0, ((1.0, 1500), (0.0, 1600)))
    assert DEFAULT_THRUST_TABLE[0] == (-2.5, 1100)


# ---------------------------------------------------------------- end to end over a pty
def test_open_waits_for_ready_and_send_thrust() -> None:
    with ArduinoEmulator(boot_delay=0.3) as emu:
        link = ThrusterLink(emu.port)
        t0 = time.monotonic()
        link.open()
        assert time.monotonic() - t0 >= 0.25
        assert link.ready_line.startswith(b"READY thruster_link")
        ack = link.send_thrust(np.array([2.5, -2.5, 0.0]), angles_deg=(90, -30, -150))
        assert ack.seq == link._seq and ack.status == 0
        assert emu.pulses == [1900, 1100, 1500]
        assert emu.angles_cdeg == [9000, -3000, -15000]
        assert emu.last_seq == ack.seq
        ack2 = link.heartbeat()
        assert ack2.seq == (ack.seq + 1) & 0xFF
        assert emu.heartbeats == 1
        link.send_thrust(np.array([1.0, 0.5, -1.0]))
        assert emu.pulses == [1670, 1590, 1330]
        assert link.sent == 3 and link.acked == 3 and link.retries == 0
        link.close()
        assert emu.pulses == [1500, 1500, 1500]  # close() sends neutral first
        assert link.port is None


def test_unplugged_board_is_a_link_error_whatever_the_port_raises() -> None:
    """Pulling the cable mid-run (the emulator closes its pty end): pyserial's write or its
    flush (termios.tcdrain, EIO: a ``termios.error``, not an ``OSError``) fails; the link
    reports ``ThrusterLinkError``, which the device thread turns into "lost" (CI found the
    bare termios.error escaping and killing that thread)."""
    emu = ArduinoEmulator()
    link = ThrusterLink(emu.port, timeout=0.1)
    link.open()
    link.send_thrust(np.zeros(3))
    emu.close()
    with pytest.raises(ThrusterLinkError):
        for _ in range(50):  # the first writes may still land in the kernel's buffer
            link.send_thrust(np.array([1.0, 0.0, 0.0]))
    link.close()
    assert link.port is None


def test_tcdrain_eio_on_flush_is_a_link_error(monkeypatch) -> None:
    """The race CI hit: the write lands in the pty's buffer, then the cable goes and
    pyserial's flush() fails in termios.tcdrain with EIO (``termios.error``)."""
    termios = pytest.importorskip("termios")
    with ArduinoEmulator() as emu:
        link = ThrusterLink(emu.port, timeout=0.1)
        link.open()

        def tcdrain_eio() -> None:
            raise termios.error(5, "Input/output error")

        monkeypatch.setattr(link.port, "flush", tcdrain_eio)
        with pytest.raises(ThrusterLinkError, match="Input/output error"):
            link.send_thrust(np.zeros(3))
        link.close()


def test_open_without_ready_line_fails_clearly() -> None:
    with ArduinoEmulator(boot_delay=10.0) as emu:
        link = ThrusterLink(emu.port, ready_timeout=0.3)
        with pytest.raises(ThrusterLinkError, match="no ready line"):
            link.open()


def test_dropped_ack_is_retried_then_error() -> None:
    with ArduinoEmulator(drop_ack_every=2) as emu:
        with ThrusterLink(emu.port, timeout=0.1) as link:
            link.send_thrust(np.zeros(3))
            ack = link.send_thrust(np.array([0.5, 0.5, 0.5]))  # 2nd ack dropped → retry
            assert ack.status == 0 and link.retries == 1
            assert emu.pulses == [1590] * 3
    with ArduinoEmulator(drop_ack_every=1) as emu:
        link = ThrusterLink(emu.port, timeout=0.1)
        link.open()
        with pytest.raises(ThrusterLinkError, match="retry"):
            link.heartbeat()
        assert link.sent == 2 and link.retries == 1 and link.acked == 0
        link.port.close()


def test_corrupted_ack_counts_bad_frame_and_retries() -> None:
    with ArduinoEmulator(corrupt_every=2) as emu:
        with ThrusterLink(emu.port, timeout=0.1) as link:
            link.heartbeat()
            link.heartbeat()  # its ack is corrupted → retry
            assert link.retries == 1 and link.decoder.bad_checksum == 1
            assert link.bad_frames >= 1


def test_device_watchdog_sets_neutral() -> None:
    with ArduinoEmulator() as emu:
        with ThrusterLink(emu.port) as link:
            link.send_thrust(np.array([2.0, 2.0, 2.0]))
            t_sent = time.monotonic()
            assert emu.pulses == [1820] * 3
            time.sleep(0.35)
            assert emu.pulses == [1820] * 3 and emu.timeouts == 0
            assert wait_for(lambda: emu.timeouts == 1, 1.0)
            assert emu.pulses == [1500] * 3
            dt = emu.timeout_times[0] - t_sent
            assert 0.4 <= dt <= 0.7
            # the notice reaches the host
            link.heartbeat()
            assert any(n.ftype == T_STATUS and n.payload[0] == 1 for n in link.notices)
