"""The viewer's server bounded (issue 17 items 3 and 11): a client's oversized WebSocket
frame is refused from its header and cannot stall the loop; a loopback console's viewer
refuses a foreign Host (DNS rebinding)."""

from __future__ import annotations

import threading
import time

import pytest
from _helpers import free_port

httpx = pytest.importorskip("httpx")
ws_client = pytest.importorskip("websockets.sync.client")


@pytest.fixture(scope="module")
def console():
    from console.apps.server import ConsoleServer

    srv = ConsoleServer(scenario="open-water", port=free_port(), viewer_port=free_port(),
                        quiet=True, speed=1.0)
    srv.start()
    srv.wait_ready()
    yield srv
    srv.stop()


class _Ticker:
    """The longest gap between 1 ms sleeps of a thread of this (the console's) process: a
    GIL held by decoding shows up here."""

    def __init__(self) -> None:
        self.max_gap = 0.0
        self._quit = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        last = time.perf_counter()
        while not self._quit.is_set():
            time.sleep(0.001)
            now = time.perf_counter()
            self.max_gap = max(self.max_gap, now - last)
            last = now

    def __enter__(self):
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._quit.set()
        self._t.join(2)


def _frame_of_empty_arrays(n_bytes: int) -> bytes:
    # msgpack: array32 header of N elements, each an empty fixarray (0x90): the frame of
    # issue 17 item 3 (decoding it makes N Python lists while holding the GIL)
    n = n_bytes - 5
    return b"\xdd" + n.to_bytes(4, "big") + b"\x90" * n


def test_an_oversized_viewer_frame_is_refused_unread_and_does_not_stall_the_loop(console):
    from console.web.viser_guard import MAX_FRAME_BYTES, installed

    assert installed()
    url = f"ws://127.0.0.1:{console.viewer_port}"
    rt = console.runtime
    with ws_client.connect(url, subprotocols=["viser-v1.1.1"], open_timeout=10,
                           max_size=None) as ws:
        k0 = rt.loop._k
        with _Ticker() as tick:
            ws.send(_frame_of_empty_arrays(16 * 1024 * 1024))
            with pytest.raises(Exception):   # closed by the server: 1009 message too big
                for _ in range(100):
                    ws.recv(timeout=5)
        assert ws.close_code == 1009, ws.close_code
    # before the guard, this frame froze the process for ~16 s
    # (a bound a loaded 2-core machine keeps; the unguarded frame stalls the process for 16 s)
    assert tick.max_gap < 2.0, f"a {tick.max_gap:.3f} s stall"
    time.sleep(0.5)
    assert rt.loop._k > k0 + 10        # the loop kept ticking
    assert rt.loop.safety.status()["watchdog_trips"] == 0
    # a frame within the bound is still a viewer message (no close)
    with ws_client.connect(url, subprotocols=["viser-v1.1.1"], open_timeout=10,
                           max_size=None) as ws:
        ws.send(b"\x90" * 8 + b"\x00" * (MAX_FRAME_BYTES // 2))
        time.sleep(0.3)
    assert httpx.get(f"{console.url}/api/state", timeout=10).status_code == 200


def test_the_loopback_viewer_refuses_a_foreign_host(console):
    base = f"http://127.0.0.1:{console.viewer_port}/"
    ok = httpx.get(base, timeout=10)
    assert ok.status_code == 200
    bad = httpx.get(base, headers={"Host": "rebind.attacker.example"}, timeout=10)
    assert bad.status_code == 403 and "DNS-rebinding" in bad.text
    ok2 = httpx.get(base, headers={"Host": f"localhost:{console.viewer_port}"}, timeout=10)
    assert ok2.status_code == 200
    with pytest.raises(Exception):
        ws_client.connect(f"ws://127.0.0.1:{console.viewer_port}", open_timeout=10,
                          additional_headers={"Host": "rebind.attacker.example"})
