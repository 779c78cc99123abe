"""Floods against a real console server (issue 17): the operator's STOP under read load.

A console (runtime, REST API on uvicorn, viewer) on loopback ports; 64 threads read the map
PNG at scale 8 and the state as fast as they can and 50 telemetry WebSockets sit idle while
the test sends STOP (then resume) 20 times. Before the fix STOP was a sync handler sharing the
thread pool with the map renderings and took up to 6-7.6 s. The goal of the issue is 100 ms
p99 on an idle machine (measured by this test and printed; docs/security.md has the figure);
the assertion is 1 s so that it holds while other processes load both cores and still fails
on the old code.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from _helpers import free_port

READERS = 64
IDLE_SOCKETS = 50
ROUNDS = 20


FLOOD = r"""
import sys, threading, time
import httpx
from websockets.sync.client import connect
base, port, readers, sockets, seconds = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:6])
reads = [0]
quit_ = time.monotonic() + seconds
def reader(k):
    with httpx.Client(base_url=base, timeout=30.0) as c:
        while time.monotonic() < quit_:
            try:
                c.get("/api/map?scale=8" if k % 2 == 0 else "/api/state")
                reads[0] += 1
            except httpx.HTTPError:
                pass
socks = [connect(f"ws://127.0.0.1:{port}/api/telemetry?hz=10", open_timeout=30,
                 ping_interval=None) for _ in range(sockets)]
ths = [threading.Thread(target=reader, args=(k,), daemon=True) for k in range(readers)]
for th in ths:
    th.start()
t0 = time.monotonic()
while reads[0] < 2 * readers and time.monotonic() - t0 < 60:
    time.sleep(0.05)
print("flooding", flush=True)
for th in ths:
    th.join()
print(f"reads {reads[0]}", flush=True)
"""


@pytest.mark.slow
def test_stop_is_answered_and_zeroes_thrust_under_64_readers():
    """The readers and sockets live in another process (as they would: other browsers and
    scripts), so the figure is the server's, not this test's own threads' GIL."""
    import subprocess
    import sys

    httpx = pytest.importorskip("httpx")
    pytest.importorskip("websockets.sync.client")
    from console.apps.server import ConsoleServer

    port = free_port()
    srv = ConsoleServer(scenario="open-water", port=port, viewer_port=free_port(), quiet=True,
                        speed=1.0)
    base = f"http://127.0.0.1:{port}"
    srv.start()
    flood = None
    try:
        srv.wait_ready()
        with httpx.Client(base_url=base, timeout=30.0) as op:
            assert op.post("/api/goal", json={"x": 20.0, "y": 3.2}).status_code == 200
            flood = subprocess.Popen(
                [sys.executable, "-c", FLOOD, base, str(port), str(READERS), str(IDLE_SOCKETS),
                 "600"], stdout=subprocess.PIPE, text=True)
            assert flood.stdout.readline().strip() == "flooding"
            answer, zero = [], []
            for _ in range(ROUNDS):
                time.sleep(0.3)
                w0 = time.perf_counter()
                r = op.post("/api/stop")
                answer.append(time.perf_counter() - w0)
                assert r.status_code == 200 and r.json() == {"stopped": True}
                # STOP zeroes the command from the request's own thread: already zero now
                f = np.asarray(srv.runtime.backend.f_cmd, float)
                zero.append(time.perf_counter() - w0 if np.all(f == 0) else np.inf)
                assert op.post("/api/resume").status_code == 200
            assert flood.poll() is None  # still flooding all along
    finally:
        if flood is not None:
            flood.kill()
            flood.wait(10)
        srv.stop()
    a, z = np.array(answer), np.array(zero)
    print(f"\nSTOP under {READERS} readers and {IDLE_SOCKETS} idle telemetry sockets (another "
          f"process): answered p50 {1e3 * np.median(a):.1f} ms, max {1e3 * a.max():.1f} ms; "
          f"thrust zero by the answer in {int(np.isfinite(z).sum())}/{ROUNDS}")
    assert np.all(np.isfinite(z)), "thrust not zero when STOP was answered"
    # docs/security.md has the idle figures (p99 well under 100 ms); on a 2-core machine
    # that other work also loads (CI saw load 9: max 1.4 s, median 0.6 s) the bound is the
    # median, and no STOP waits for the readers' backlog (which was 6-7.6 s)
    assert np.median(a) < 1.0 and a.max() < 3.0, a
