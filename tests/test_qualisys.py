"""Qualisys client (console.io.qualisys) against the QTM RT emulator (sim.emulators.qtm).

Real sockets on loopback; the official qtm-rt SDK does the client side of the protocol.
"""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import threading
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from _helpers import data_file

qtm_rt = pytest.importorskip("qtm_rt")
from qtm_rt.packet import QRTEvent, QRTPacket  # noqa: E402

from console.io.qualisys import (  # noqa: E402
    MocapSample,
    QualisysClient,
    QualisysError,
    parse_6d_bodies,
    qtm_to_world,
)
from sim.emulators.qtm import QTMServer, world_to_qtm  # noqa: E402

FAST = dict(timeout_s=1.0, reconnect_s=0.1)


def wait_until(pred, timeout: float = 20.0, dt: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(dt)
    return bool(pred())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Publisher:
    """Publishes a constant pose set at ``rate_hz`` in a thread (the simulator's role)."""

    def __init__(self, srv: QTMServer, poses: dict, rate_hz: float = 100.0) -> None:
        self.srv, self.poses, self.dt = srv, poses, 1.0 / rate_hz
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        t = 0.0
        while not self._stop.is_set():
            self.srv.publish(t, self.poses)
            t += self.dt
            time.sleep(self.dt)

    def close(self) -> None:
        self._stop.set()
        self._th.join(timeout=2.0)


@pytest.fixture
def server():
    srv = QTMServer(["usv", "buoy"])
    srv.start()
    yield srv
    srv.stop()


# ---------------------------------------------------------------- conversions (pure)
def test_qtm_to_world_column_major_and_flip() -> None:
    # QTM yaw −90° (body x along QTM −y): R_q = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], sent
    # column-major: m = [R00, R10, R20, R01, R11, R21, R02, R12, R22]
    m = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    pose = qtm_to_world([1234.5, -2000.0, 0.0], m)
    # world: x = x_q, y = −y_q, ψ = −yaw_q = +90° (clockwise from above: heading "east")
    np.testing.assert_allclose(pose, [1.2345, 2.0, math.pi / 2], atol=1e-12)
    assert qtm_to_world([math.nan] * 3, [math.nan] * 9) is None
    assert qtm_to_world([1.0, 2.0, 3.0], [math.nan] * 9) is None
    with pytest.raises(QualisysError):
        qtm_to_world([0, 0, 0], [1.0] * 4)


def test_world_to_qtm_hand_values() -> None:
    pos, m = world_to_qtm((1.0, -2.0, 0.5))
    np.testing.assert_allclose(pos, [1000.0, 2000.0, 0.0])
    c, s = math.cos(-0.5), math.sin(-0.5)
    np.testing.assert_allclose(m, [c, s, 0, -s, c, 0, 0, 0, 1], atol=1e-15)
    pos, m = world_to_qtm(None)
    assert np.isnan(pos).all() and np.isnan(m).all()


def test_hand_built_6d_packet_through_sdk_parser() -> None:
    """Bytes built here (not by the emulator), parsed by the SDK, converted by the client."""
    yaw_q = 0.7
    c, s = math.cos(yaw_q), math.sin(yaw_q)
    col_major = [c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0]
    body1 = struct.pack("<3f9f", 100.0, 250.0, 30.0, *col_major)
    body2 = struct.pack("<3f9f", *([math.nan] * 12))
    comp = struct.pack("<ihh", 2, 0, 0) + body1 + body2
    comp = struct.pack("<II", 8 + len(comp), 5) + comp
    payload = struct.pack("<qII", 1_500_000, 77, 1) + comp
    pkt = QRTPacket(payload)
    info, bodies = pkt.get_6d()
    assert info.body_count == 2 and pkt.framenumber == 77 and pkt.timestamp == 1_500_000
    pose = qtm_to_world(bodies[0][0], bodies[0][1].matrix)
    np.testing.assert_allclose(pose, [0.1, -0.25, -yaw_q], atol=1e-6)
    assert qtm_to_world(bodies[1][0], bodies[1][1].matrix) is None


def test_client_rejects_missing_body_argument() -> None:
    with pytest.raises(QualisysError):
        QualisysClient("127.0.0.1", 22223)


# ---------------------------------------------------------------- client ↔ emulator
def test_stream_round_trip_frame_convention(server: QTMServer) -> None:
    cli = QualisysClient(*server.address, "usv", **FAST).start()
    try:
        assert wait_until(lambda: server.streaming_clients == 1)
        assert wait_until(lambda: cli.health()["state"] == "streaming")
        h = cli.health()
        assert h["connected"] and h["bodies"] == ["usv", "buoy"] and h["body_index"] == 0
        assert h["qtm_version"].startswith("QTM Version is")
        rng = np.random.default_rng(3)
        sent = {}
        for k in range(40):
            pose = (rng.uniform(-7.5, 7.5), rng.uniform(-7.5, -0.1), rng.uniform(-3.1, 3.1))
            if k == 0:
                pose = (3.2109876, -4.5678901, 2.5)  # non-trivial ψ, negative y
            n = server.publish(0.02 * k, {"usv": pose, "buoy": (0.0, 0.0, 0.0)})
            sent[n] = (0.02 * k, pose)
            time.sleep(0.002)
        assert wait_until(lambda: cli.health()["frames"] >= 40)
        samples = cli.drain()
        assert len(samples) == 40 and all(isinstance(s, MocapSample) for s in samples)
        for smp in samples:
            t, pose = sent[smp.frame_number]
            assert smp.t_qtm_s == pytest.approx(t, abs=1e-6)
            assert abs(smp.pose[0] - pose[0]) < 1e-6 and abs(smp.pose[1] - pose[1]) < 1e-6
            dpsi = (smp.pose[2] - pose[2] + math.pi) % (2 * math.pi) - math.pi
            assert abs(dpsi) < 1e-6
        first = samples[0]
        assert first.pose[1] < 0 and first.pose[2] == pytest.approx(2.5, abs=1e-6)
        assert cli.latest() is samples[-1]
        assert cli.drain() == []
        assert "streaming" in cli.status and "'usv'" in cli.status
        assert cli.health()["last_frame_age_s"] < 5.0
    finally:
        cli.stop()
    assert not cli.running and not cli.connected


def test_untracked_body_gives_none(server: QTMServer) -> None:
    cli = QualisysClient(*server.address, "buoy", **FAST).start()
    try:
        assert wait_until(lambda: server.streaming_clients == 1)
        server.publish(0.0, {"usv": (1.0, 1.0, 0.0), "buoy": (2.0, -1.0, 0.3)})
        server.publish(0.02, {"usv": (1.0, 1.0, 0.0), "buoy": None})
        server.publish(0.04, {"usv": (1.0, 1.0, 0.0)})  # missing from the dict = untracked
        server.publish(0.06, {"buoy": (2.0, -1.0, 0.3)})
        assert wait_until(lambda: cli.health()["frames"] >= 4)
        poses = [s.pose for s in cli.drain()]
        assert poses[0] is not None and poses[1] is None and poses[2] is None
        np.testing.assert_allclose(poses[3], [2.0, -1.0, 0.3], atol=1e-6)
        assert cli.health()["untracked"] == 2
    finally:
        cli.stop()


def test_body_not_present_is_a_clear_error(server: QTMServer) -> None:
    cli = QualisysClient(*server.address, "vessel", **FAST).start()
    try:
        assert wait_until(lambda: (cli.health()["error"] or "").startswith("body"))
        h = cli.health()
        assert "'vessel'" in h["error"] and "'usv'" in h["error"] and "'buoy'" in h["error"]
        assert h["bodies"] == ["usv", "buoy"] and h["frames"] == 0
        assert wait_until(lambda: not cli.connected)
        assert "vessel" in cli.status and "usv" in cli.status
        assert server.streaming_clients == 0
    finally:
        cli.stop()


def test_connection_refused_then_server_appears() -> None:
    port = free_port()
    cli = QualisysClient("127.0.0.1", port, "usv", **FAST).start()
    srv = QTMServer(["usv"], port=port)
    pub = None
    try:
        assert wait_until(lambda: "refused" in (cli.health()["error"] or ""))
        t0 = time.perf_counter()
        for _ in range(100):  # the consumer side never waits on the network
            cli.drain()
            cli.health()
            assert "refused" in cli.status or "connecting" in cli.status
        assert time.perf_counter() - t0 < 0.5
        assert not cli.connected and cli.health()["attempts"] >= 1
        assert srv.start() == ("127.0.0.1", port)
        pub = Publisher(srv, {"usv": (1.0, -2.0, 2.5)})
        assert wait_until(lambda: cli.health()["frames"] >= 5)
        assert cli.connected and cli.health()["error"] is None
        np.testing.assert_allclose(cli.latest().pose, [1.0, -2.0, 2.5], atol=1e-6)
    finally:
        if pub:
            pub.close()
        cli.stop()
        srv.stop()


def test_server_drops_client_then_reconnect(server: QTMServer) -> None:
    pub = Publisher(server, {"usv": (0.5, -0.5, -2.0)})
    cli = QualisysClient(*server.address, "usv", **FAST).start()
    try:
        assert wait_until(lambda: cli.health()["frames"] >= 5)
        assert server.drop_clients() == 1
        assert wait_until(lambda: "lost" in (cli.health()["error"] or ""), timeout=20.0)
        assert "server closed the connection" in cli.health()["error"]
        n = cli.health()["frames"]
        assert wait_until(lambda: cli.health()["reconnects"] >= 1 and cli.connected)
        assert wait_until(lambda: cli.health()["frames"] >= n + 5)
        assert cli.health()["error"] is None
        # the whole server goes away and comes back on the same port
        server.stop()
        assert wait_until(lambda: not cli.connected, timeout=20.0)
        assert wait_until(lambda: "refused" in (cli.health()["error"] or ""))
        server.start()
        n = cli.health()["frames"]
        assert wait_until(lambda: cli.health()["frames"] >= n + 5)
        assert cli.health()["reconnects"] >= 2
    finally:
        pub.close()
        cli.stop()


def test_queue_bounded_drops_oldest(server: QTMServer) -> None:
    cli = QualisysClient(*server.address, "usv", queue_len=5, **FAST).start()
    try:
        assert wait_until(lambda: server.streaming_clients == 1)
        for k in range(20):
            server.publish(0.01 * k, {"usv": (0.001 * k, 0.0, 0.0)})
        assert wait_until(lambda: cli.health()["frames"] >= 20)
        got = cli.drain()
        assert [s.frame_number for s in got] == list(range(16, 21))
        assert cli.health()["dropped"] == 15
    finally:
        cli.stop()


# ---------------------------------------------------------------- emulator ↔ raw SDK
def _sdk(port: int, coro_fn, version: str = "1.25"):
    async def main():
        conn = await qtm_rt.connect("127.0.0.1", port, version=version, timeout=2)
        if conn is None:
            return None
        try:
            return await coro_fn(conn)
        finally:
            conn.disconnect()
            await asyncio.sleep(0)

    return asyncio.run(asyncio.wait_for(main(), 10))


def test_emulator_commands_with_the_real_sdk(server: QTMServer) -> None:
    port = server.port

    async def session(conn):
        out = {"qtmversion": await conn.qtm_version(), "byteorder": await conn.byte_order(),
               "state": await conn.get_state()}
        out["general"] = await conn.get_parameters(["general"])
        out["all"] = await conn.get_parameters(["all"])
        with pytest.raises(qtm_rt.QRTCommandException):
            await conn._protocol.send_command("frobnicate")
        with pytest.raises(qtm_rt.QRTCommandException):
            await conn.get_parameters(["3d"])
        server.publish(1.25, {"usv": (1.0, -1.0, 2.5)})
        pkt = await conn.get_current_frame(["6d", "6deuler", "6dres"])
        out["frame"] = pkt
        # Frequency:N thins a 100 Hz publication out; 6DEuler through the SDK
        got = []
        streaming = asyncio.ensure_future(conn.stream_frames(
            frames="frequency:25", components=["6deuler"], on_packet=got.append))
        for k in range(1, 41):
            server.publish(1.25 + 0.01 * k, {"usv": (1.0, -1.0, 2.5)})
            await asyncio.sleep(0.003)
        assert await streaming == b"Ok"
        await asyncio.sleep(0.1)
        await conn.stream_frames_stop()
        await asyncio.sleep(0.05)
        sent = server.client_stats()[0]["frames_sent"]
        server.publish(9.0, {"usv": (1.0, -1.0, 2.5)})
        await asyncio.sleep(0.1)
        out["stream"] = list(got)
        out["after_stop"] = server.client_stats()[0]["frames_sent"] - sent
        return out

    out = _sdk(port, session)
    assert out["qtmversion"].startswith(b"QTM Version is")
    assert out["byteorder"] == b"Byte order is little endian"
    assert out["state"] == QRTEvent.EventConnected
    gen = ET.fromstring(out["general"])
    assert gen.tag == "QTM_Parameters_Ver_1.25" and gen.findtext("General/Frequency") == "50"
    assert [c.tag for c in ET.fromstring(out["all"])] == ["General", "The_6D"]
    pkt = out["frame"]
    _, six = pkt.get_6d()
    pose = qtm_to_world(six[0][0], six[0][1].matrix)
    np.testing.assert_allclose(pose, [1.0, -1.0, 2.5], atol=1e-6)
    assert all(math.isnan(v) for v in six[1][0])  # "buoy" never published: untracked
    _, eul = pkt.get_6d_euler()
    assert eul[0][1].a3 == pytest.approx(-math.degrees(2.5), abs=1e-4)
    _, res = pkt.get_6d_residual()
    assert res[0][2].residual == 0.0 and math.isnan(res[1][2].residual)
    assert 8 <= len(out["stream"]) <= 12  # 40 frames at 100 Hz → 25 Hz
    assert out["after_stop"] == 0
    assert "frobnicate" in server.commands


def test_emulator_refuses_unsupported_version(server: QTMServer) -> None:
    assert _sdk(server.port, lambda conn: asyncio.sleep(0), version="2.0") is None


def test_generated_6d_xml_has_the_real_form(server: QTMServer) -> None:
    gen_xml = server.parameters_xml(["6d"])
    assert parse_6d_bodies(gen_xml) == ["usv", "buoy"]
    assert parse_6d_bodies(gen_xml.encode() + b"\0") == ["usv", "buoy"]
    with pytest.raises(QualisysError):
        parse_6d_bodies("<QTM_Parameters_Ver_1.25><General/></QTM_Parameters_Ver_1.25>")
    with pytest.raises(QualisysError):
        parse_6d_bodies("<QTM_Parameters_Ver_1.25><The_6D>")
    real = data_file("qtm", "Get6DSettingsTest.xml")
    real_xml = real.read_text()
    assert parse_6d_bodies(real_xml) == ["refined", "Table", "Screen2", "Cup", "Phone",
                                         "Screen1"]
    r_root, g_root = ET.fromstring(real_xml), ET.fromstring(gen_xml)
    assert g_root.tag == r_root.tag and [c.tag for c in g_root] == [c.tag for c in r_root]

    def shape(el):  # tags and attribute names, recursively (not values, not point counts)
        kids = []
        for c in el:
            s = shape(c)
            if s not in kids:
                kids.append(s)
        return (el.tag, tuple(el.attrib), tuple(kids))

    r_body, g_body = r_root.find("The_6D/Body"), g_root.find("The_6D/Body")
    assert shape(g_body) == shape(r_body)
    # what the SDK's own 6D example reads: names via "*/Body/Name", enabled flags
    assert [e.text for e in g_root.findall("*/Body/Name")] == ["usv", "buoy"]
    assert [e.text for e in g_root.findall("*/Body/Enabled")] == ["true", "true"]


def test_silent_server_times_out_and_stop_is_prompt() -> None:
    """A peer that accepts TCP but never speaks QTM: reported, retried, no hang."""
    with socket.socket() as lsock:
        lsock.bind(("127.0.0.1", 0))
        lsock.listen(8)  # the kernel completes the handshake; nobody ever answers
        port = lsock.getsockname()[1]
        cli = QualisysClient("127.0.0.1", port, "usv", timeout_s=0.3, reconnect_s=0.1).start()
        try:
            assert wait_until(lambda: "no answer" in (cli.health()["error"] or ""))
            assert not cli.connected
        finally:
            t0 = time.perf_counter()
            cli.stop()
            assert time.perf_counter() - t0 < 2.0
        assert not cli.running
