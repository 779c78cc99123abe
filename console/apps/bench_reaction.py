"""``usv-console bench``'s reaction figure (issue 24): a virtual obstacle added through the
REST API until ``/api/state`` shows a changed velocity command, on the whole console (loop,
viewer and web server in one process, the simulator in real time), over the wire.

Measured side by side in one run: with ``loop.guidance_on_map_change`` (ours: the loop runs
a guidance tick at its next control tick) and without (the change waits for the regular
tick, up to ``loop.guidance_period_s``).
"""

from __future__ import annotations

import contextlib
import json
import socket
import sys
import time
import urllib.error
import urllib.request
from dataclasses import replace
from typing import Any, Callable

import numpy as np

CHANGED_MPS = 0.05
"""A velocity command this far from the one before the obstacle counts as the reaction."""


def _port_pair() -> int:
    """A port p with p + 1 free too (the viewer's)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        try:
            with socket.socket() as s2:
                s2.bind(("127.0.0.1", p + 1))
            return p
        except OSError:
            continue
    raise RuntimeError("no free pair of ports")


def _call(url: str, method: str = "GET", body: Any = None) -> Any:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method,
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=5.0) as r:
            raw = r.read()
    except urllib.error.HTTPError as e:
        raise RuntimeError(f"{method} {url}: {e.code} {e.read().decode()[:300]}") from None
    return json.loads(raw) if raw else None


def _v(state: dict) -> np.ndarray:
    v = state["velocity_cmd"]
    return np.array([v["vx"], v["vy"]], dtype=float)


def _try(base: str, oid_box: Callable[[dict], dict]) -> float | None:
    """One try: the seconds from sending the POST to the first state with a changed command
    (None if nothing changed within 2 s); the obstacle is removed after."""
    st = _call(base + "/api/state")
    v0 = _v(st)
    t0 = time.perf_counter()
    oid = _call(base + "/api/obstacles", "POST", oid_box(st))["id"]
    dt = None
    while time.perf_counter() - t0 < 2.0:
        st = _call(base + "/api/state")
        if np.hypot(*(_v(st) - v0)) > CHANGED_MPS:
            dt = time.perf_counter() - t0
            break
        time.sleep(0.002)
    _call(base + f"/api/obstacles/{oid}", "DELETE")
    return dt


def _box_ahead(st: dict) -> dict:
    p, v = st["pose"], st["velocity"]
    vel = np.array([v["vx"], v["vy"]], dtype=float)
    d = vel / max(float(np.hypot(*vel)), 1e-9)
    c = np.array([p["x"], p["y"]]) + 1.0 * d
    return {"kind": "box", "center": [float(c[0]), float(c[1])], "size": [0.3, 1.2],
            "virtual": True}


def reaction_ms(tries: int = 5, *, on_map_change: bool = True,
                say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """``tries`` reactions on a fresh console on ``open-water`` in real time: min, median and
    max in ms and every try."""
    from console.apps.server import ConsoleServer
    from console.config import Config

    base_cfg = Config()
    cfg = replace(base_cfg, loop=replace(base_cfg.loop, guidance_on_map_change=on_map_change))
    port = _port_pair()
    srv = ConsoleServer(scenario="open-water", port=port, config=cfg, speed=1.0, quiet=True)
    srv.start()
    out: list[float] = []
    try:
        srv.wait_ready()
        base = f"http://127.0.0.1:{port}"
        rt = srv.runtime
        for _ in range(tries):
            rt.wait_for(lambda s: s.mode == "following"
                        and float(np.hypot(*s.velocity)) > 0.12, 30)
            time.sleep(0.3 + 0.037 * len(out))  # spread the tries over the guidance phase
            dt = _try(base, _box_ahead)
            if dt is not None:
                out.append(dt * 1e3)
            if say is not None:
                say(f"reaction {'on' if on_map_change else 'off'}: "
                    f"{'no change' if dt is None else f'{dt * 1e3:.0f} ms'}")
            time.sleep(1.5)  # let it settle back on its course
    finally:
        srv.stop()
    a = np.array(out) if out else np.array([np.nan])
    return {"tries": len(out), "of": tries, "min": round(float(np.min(a)), 1),
            "median": round(float(np.median(a)), 1), "max": round(float(np.max(a)), 1),
            "each": [round(x, 1) for x in out]}


def run(tries: int = 5, say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Both ways in one run (ours first). The viewer prints its banner on stdout: it goes
    to stderr here, so ``usv-console bench --json`` prints one JSON object and nothing else."""
    with contextlib.redirect_stdout(sys.stderr):
        return {"guidance_on_map_change": reaction_ms(tries, on_map_change=True, say=say),
                "regular_tick_only": reaction_ms(tries, on_map_change=False, say=say)}


if __name__ == "__main__":
    print(json.dumps(run(say=print), indent=1))
