"""Fly a three-waypoint mission through the console's REST API only.

    python examples/mission.py                       # starts a console in-process
    python examples/mission.py --url http://127.0.0.1:8000   # or talks to a running one

Loads the ``open-water`` scenario, sets the simulation speed to x5, sends the mission, polls
``/api/state`` until the vessel reports ``reached`` (or the timeout), and prints a JSON report.
Exit status 0 when the goal was reached, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import httpx

WAYPOINTS = [[6.0, 3.2], [8.0, 1.6], [11.0, 3.0]]
SPEED = 5.0


def start_in_process() -> tuple[str, Callable[[], None]]:
    """A console (runtime + API on uvicorn) on a free localhost port; returns (url, stop)."""
    root = Path(__file__).resolve().parents[1]
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    import uvicorn

    from console.api.app import create_app
    from console.live.runtime import ConsoleRuntime

    runtime = ConsoleRuntime("open-water", speed=1.0)
    runtime.start()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(runtime), host="127.0.0.1", port=port,
                                           log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    t0 = time.monotonic()
    while not server.started:
        if not thread.is_alive() or time.monotonic() - t0 > 10:
            runtime.shutdown()
            raise SystemExit("could not start the in-process console")
        time.sleep(0.02)

    def stop() -> None:
        server.should_exit = True
        thread.join(5)
        runtime.shutdown()

    return f"http://127.0.0.1:{port}", stop


def post(client: httpx.Client, path: str, body: dict | None = None) -> dict:
    r = client.post(path, json=body)
    if r.status_code >= 400:
        raise SystemExit(f"POST {path} refused ({r.status_code}): {r.json().get('detail')}")
    return r.json()


def fly(url: str, timeout_s: float) -> dict:
    with httpx.Client(base_url=url, timeout=10.0) as c:
        post(c, "/api/scenario", {"name": "open-water"})
        post(c, "/api/speed", {"factor": SPEED})
        post(c, "/api/mission", {"waypoints": WAYPOINTS})
        goal = WAYPOINTS[-1]
        w0 = time.monotonic()
        reached = False
        while True:
            s = c.get("/api/state").json()
            g = s["goal"]
            ours = g is not None and math.isclose(g["x"], goal[0]) and math.isclose(g["y"], goal[1])
            if ours and s["mode"] == "reached":
                reached = True
                break
            if not s["health"]["loop"]["ok"] or time.monotonic() - w0 > timeout_s:
                break
            time.sleep(0.1)
        pose = s["pose"]
        dist = (math.hypot(pose["x"] - goal[0], pose["y"] - goal[1])
                if pose and pose["x"] is not None else None)
        return {
            "url": url, "scenario": s["scenario"], "waypoints": WAYPOINTS, "speed": s["speed"],
            "reached": reached, "mode": s["mode"],
            "sim_time_s": s["t"],  # the scenario (re)load restarted the clock at 0
            "wall_s": round(time.monotonic() - w0, 2),
            "final_pose": pose, "replans": s["replans"],
            "distance_to_goal_m": round(dist, 3) if dist is not None else None,
            "loop_ms": s["loop_ms"], "message": s["message"],
        }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", help="a running console (default: start one in-process)")
    ap.add_argument("--timeout", type=float, default=50.0, help="wall seconds to wait [50]")
    args = ap.parse_args(argv)
    stop = None
    url = args.url.rstrip("/") if args.url else None
    if url is None:
        url, stop = start_in_process()
    try:
        report = fly(url, args.timeout)
    finally:
        if stop is not None:
            stop()
    print(json.dumps(report, indent=2))
    return 0 if report["reached"] else 1


if __name__ == "__main__":
    sys.exit(main())
