"""RPLIDAR driver (console.io.rplidar) and its pty emulator (sim.emulators.rplidar)."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from console.io.rplidar import (
    Revolution,
    RPLidar,
    RplidarError,
    ScanDecoder,
    decode_file,
    encode_request,
    parse_descriptor,
    parse_health,
    parse_info,
    resample_360,
    rplidar_decode_main,
)
from sim.emulators.rplidar import RplidarEmulator

QUANT_M = 0.25e-3 / 2 + 1e-9  # half of the 0.25 mm distance quantum


def node(angle_deg: float, dist_mm: float, quality: int = 47, start: bool = False,
         check: int = 1) -> bytes:
    """Hand-built 5-byte scan node (independent of the emulator's encoder)."""
    q6 = int(round(angle_deg * 64))
    raw = int(round(dist_mm * 4))
    s = 1 if start else 0
    return bytes([
        (quality << 2) | s | ((1 - s) << 1),
        ((q6 & 0x7F) << 1) | check,
        q6 >> 7,
        raw & 0xFF,
        raw >> 8,
    ])


# ---------------------------------------------------------------- framing
def test_encode_request_plain_and_checksum() -> None:
    assert encode_request(0x25) == bytes([0xA5, 0x25])
    assert encode_request(0x20) == b"\xa5\x20"
    # SET_MOTOR_PWM 660: A5 F0 02 94 02, checksum = A5^F0^02^94^02 = C1
    assert encode_request(0xF0, bytes([0x94, 0x02])) == bytes.fromhex("a5f0029402c1")


def test_parse_descriptor_info_health() -> None:
    d = parse_descriptor(bytes.fromhex("a55a0500004081"))
    assert (d.length, d.mode, d.dtype) == (5, 1, 0x81)
    d = parse_descriptor(bytes.fromhex("a55a1400000004"))
    assert (d.length, d.mode, d.dtype) == (20, 0, 0x04)
    with pytest.raises(RplidarError, match="sync"):
        parse_descriptor(bytes.fromhex("a5a50500004081"))
    with pytest.raises(RplidarError):
        parse_descriptor(b"\xa5\x5a")

    info = parse_info(bytes([0x18, 0x1D, 0x01, 0x07]) + bytes(range(16)))
    assert (info.model, info.firmware_minor, info.firmware_major, info.hardware) == (24, 29, 1, 7)
    assert info.firmware == "1.29"
    assert info.serial_hex == bytes(range(16)).hex().upper()

    h = parse_health(bytes([0x02, 0x01, 0x80]))  # error code is little-endian
    assert (h.status, h.error_code, h.status_name) == (2, 0x8001, "error")


# ---------------------------------------------------------------- node decoding
def test_hand_built_nodes_decode() -> None:
    n0 = node(90.5, 1234.5, 47, start=True)
    assert n0 == bytes.fromhex("bd412d4a13")
    data = n0 + node(91.25, 0.0, 0) + node(359.984375, 16000.0, 10)
    dec = ScanDecoder()
    assert dec.feed(data) == []  # no second S yet
    (rev,) = dec.flush()
    assert rev.n == 3
    np.testing.assert_allclose(rev.angles_deg, [90.5, 91.25, 359.984375])
    assert rev.ranges_m[0] == pytest.approx(1.2345)
    assert rev.ranges_m[1] == math.inf  # distance 0 = no return
    assert rev.ranges_m[2] == pytest.approx(16.0)
    assert rev.quality.dtype == np.uint8 and list(rev.quality) == [47, 0, 10]
    assert (dec.valid_nodes, dec.rejected_nodes, dec.skipped_bytes) == (3, 0, 0)


@pytest.mark.parametrize("bad", [
    bytes([0xBC]) + node(10, 100)[1:],   # S = !S = 0
    bytes([0xBF]) + node(10, 100)[1:],   # S = !S = 1
    node(10, 100, check=0),              # C = 0
])
def test_invalid_node_rejected(bad: bytes) -> None:
    good = [node(float(a), 500.0 + a) for a in range(1, 8)]
    dec = ScanDecoder()
    revs = dec.feed(node(0, 500, start=True) + good[0] + bad + b"".join(good[1:]))
    revs += dec.flush()
    assert dec.valid_nodes == 8
    assert dec.rejected_nodes == 1
    assert dec.skipped_bytes == 5
    (rev,) = revs
    np.testing.assert_allclose(rev.angles_deg, np.arange(8))


@pytest.mark.parametrize("junk", [b"\x00\x00\x00", b"\xff" * 7, node(50, 1)[:3], b"\x00"])
def test_garbage_between_nodes_resynchronises(junk: bytes) -> None:
    nodes = [node(float(a), 1000.0 + a, start=(a == 0)) for a in range(12)]
    stream = b"".join(nodes[:5]) + junk + b"".join(nodes[5:])
    dec = ScanDecoder()
    revs = dec.feed(stream) + dec.flush()
    assert dec.valid_nodes == 12  # unchanged by the garbage
    assert dec.rejected_nodes >= 1
    assert dec.skipped_bytes == len(junk)
    (rev,) = revs
    np.testing.assert_allclose(rev.angles_deg, np.arange(12))
    np.testing.assert_allclose(rev.ranges_m, (1000.0 + np.arange(12)) / 1000.0)


def test_incremental_feed_matches_one_shot() -> None:
    nodes = [node(float(a % 360), 700.0, start=(a % 360 == 0)) for a in range(800)]
    stream = b"".join(nodes[:300]) + b"\x00\x13\x37" + b"".join(nodes[300:])
    one = ScanDecoder()
    a = one.feed(stream) + one.flush()
    inc = ScanDecoder()
    b: list[Revolution] = []
    for i in range(0, len(stream), 7):
        b += inc.feed(stream[i:i + 7])
    b += inc.flush()
    assert [r.n for r in a] == [r.n for r in b] == [360, 360, 80]
    assert one.stats() == inc.stats()
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.angles_deg, y.angles_deg)


def test_revolution_boundary_on_start_flag() -> None:
    # 2 leading nodes without S, then revolutions of 3 and 2 nodes, then an S node
    # (the decoder holds the last two nodes back until their successors arrive)
    flags = [0, 0, 1, 0, 0, 1, 0, 1, 0, 0]
    data = b"".join(node(float(i), 100.0 + i, start=bool(f)) for i, f in enumerate(flags))
    dec = ScanDecoder()
    revs = dec.feed(data)
    assert [r.n for r in revs] == [2, 3, 2]
    np.testing.assert_allclose(revs[1].angles_deg, [2, 3, 4])
    assert dec.pending_nodes == 1
    assert [r.n for r in dec.flush()] == [3]


def test_resample_360_mount_angle_min_and_empty() -> None:
    rev = Revolution(
        angles_deg=np.array([10.0, 10.3, 20.0, 359.7, 100.0]),
        ranges_m=np.array([2.0, 1.5, 3.0, 4.0, np.inf]),
        quality=np.array([47, 47, 47, 47, 0], dtype=np.uint8),
    )
    r = resample_360(rev)
    assert r.shape == (360,)
    assert r[10] == 1.5 and r[20] == 3.0 and r[0] == 4.0  # min in a bin; 359.7 wraps to 0
    assert np.isinf(r[100]) and np.isinf(r[11])
    assert np.isfinite(r).sum() == 3
    m = resample_360(rev, mount_angle_rad=math.radians(5.0))
    assert m[15] == 1.5 and m[25] == 3.0 and m[5] == 4.0
    assert np.isfinite(m).sum() == 3
    neg = resample_360(rev, mount_angle_rad=math.radians(-15.0))
    assert neg[355] == 1.5 and neg[5] == 3.0
    coarse = resample_360(rev, beams=36)
    assert coarse.shape == (36,) and coarse[1] == 1.5 and coarse[2] == 3.0


# ---------------------------------------------------------------- device over a pty
def source() -> np.ndarray:
    r = 0.3 + 5.0 * (np.arange(360) / 360.0)
    r[[0, 45, 200]] = np.inf
    return r


def test_end_to_end_over_pty() -> None:
    src = source()
    with RplidarEmulator(source, rate_hz=10.0, health=(1, 0x0102)) as emu:
        with RPLidar(emu.port, timeout=1.0) as lidar:
            info = lidar.get_info()
            assert (info.model, info.firmware, info.hardware) == (0x18, "1.29", 7)
            health = lidar.get_health()
            assert (health.status, health.error_code) == (1, 0x0102)
            lidar.start_motor()
            lidar.start_scan()
            revs = list(lidar.iter_revolutions(max_revolutions=3))
            lidar.stop()
            assert lidar.get_info().model == 0x18  # usable again after STOP
            lidar.stop_motor()
    assert len(revs) == 3
    for rev in revs[1:]:  # the first may be partial
        assert rev.n == 360
        assert set(np.unique(rev.quality)) == {0, 47}
        got = resample_360(rev)
        assert np.array_equal(np.isinf(got), np.isinf(src))
        fin = np.isfinite(src)
        assert np.max(np.abs(got[fin] - src[fin])) <= QUANT_M


def test_dtr_on_pty_is_tolerated_and_loop_url_works() -> None:
    with RplidarEmulator() as emu, RPLidar(emu.port) as lidar:
        assert lidar.start_motor() is False  # pty: ENOTTY, tolerated
        assert lidar.stop_motor() is False
        assert lidar.modem.supported is False
    with RPLidar("loop://", timeout=0.1) as lp:
        assert lp.start_motor() is True and lp.modem.supported is True
        lp.port.write(encode_request(0x25))
        assert lp.port.read(2) == b"\xa5\x25"


def test_missing_device_and_timeout() -> None:
    with pytest.raises(RplidarError, match="cannot open /dev/no-such-rplidar"):
        RPLidar("/dev/no-such-rplidar")
    with RPLidar("loop://", timeout=0.05) as lp:
        lp.port.write(b"\xa5\x5a")  # loop echoes the request too: garbage descriptor
        with pytest.raises(RplidarError):
            lp.get_info()


def test_faulty_stream_over_pty_still_yields_ranges() -> None:
    src = source()
    with RplidarEmulator(source, rate_hz=10.0, garbage_every=40, bad_checkbit=0.02,
                         seed=3) as emu, RPLidar(emu.port) as lidar:
        lidar.start_scan()
        revs = list(lidar.iter_revolutions(max_revolutions=4))
        dec = lidar.decoder
    assert dec.rejected_nodes > 0 and dec.skipped_bytes > 0
    assert dec.valid_nodes >= 0.9 * sum(r.n for r in revs)
    # garbage can fake a node (even an S node, splitting a revolution): the protocol cannot
    # tell 5 random bytes from a node, so check that nearly all decoded nodes are right
    ang = np.concatenate([r.angles_deg for r in revs])
    rng = np.concatenate([r.ranges_m for r in revs])
    expect = src[np.rint(ang).astype(int) % 360]
    with np.errstate(invalid="ignore"):
        diff = np.abs(rng - expect)
    right = (diff <= QUANT_M) | (np.isinf(rng) & np.isinf(expect))
    assert right.mean() > 0.97


def test_decode_file_and_cli_function(tmp_path) -> None:
    emu = RplidarEmulator(source, seed=7)
    try:
        data = emu.capture(3)
    finally:
        emu.close()
    path = tmp_path / "scan.bin"
    path.write_bytes(data)
    revs, stats = decode_file(path)
    assert stats["descriptor"] is True
    assert [r.n for r in revs] == [360, 360, 360]
    assert (stats["valid_nodes"], stats["rejected_nodes"], stats["skipped_bytes"]) == (1080, 0, 0)
    src = source()
    fin = np.isfinite(src)
    for rev in revs:
        got = resample_360(rev)
        assert np.max(np.abs(got[fin] - src[fin])) <= QUANT_M

    out = io.StringIO()
    assert rplidar_decode_main(path, out=out) == 0
    lines = [json.loads(x) for x in out.getvalue().splitlines()]
    assert len(lines) == 4
    assert lines[0]["n"] == 360 and len(lines[0]["ranges_m"]) == 360
    assert lines[0]["ranges_m"][0] is None  # inf -> null
    assert set(lines[0]) == {"n", "angles_deg", "ranges_m", "quality"}
    assert lines[-1]["valid_nodes"] == 1080 and lines[-1]["rejected_nodes"] == 0

    err = io.StringIO()
    assert rplidar_decode_main(tmp_path / "missing.bin", out=io.StringIO(), err=err) != 0
    assert len(err.getvalue().strip().splitlines()) == 1 and "missing.bin" in err.getvalue()


def test_cli_rplidar_decode(tmp_path):
    import json
    import subprocess
    import sys

    src = np.full(360, 1.5)
    src[200:230] = np.inf
    em = RplidarEmulator(lambda: src, seed=3)
    try:
        data = em.capture(2)
    finally:
        em.close()
    cap = tmp_path / "cap.bin"
    cap.write_bytes(data)
    p = subprocess.run([sys.executable, "-m", "console", "rplidar-decode", str(cap)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    lines = [json.loads(x) for x in p.stdout.splitlines()]
    revs, final = lines[:-1], lines[-1]
    assert len(revs) >= 1 and final["valid_nodes"] > 300
    assert set(revs[0]) >= {"n", "angles_deg", "ranges_m", "quality"}
    r = [v for v in revs[0]["ranges_m"] if v is not None]
    assert np.allclose(r, 1.5, atol=1e-3)
    p = subprocess.run([sys.executable, "-m", "console", "rplidar-decode", str(tmp_path / "none")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and len(p.stderr.strip().splitlines()) == 1
