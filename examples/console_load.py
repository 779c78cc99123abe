"""Guidance-tick timing with and without the console open, measured in one run.

    python examples/console_load.py [--scenario thesis-7.6-virtual] [--seconds 20]

1. headless: the runtime's worker thread alone at x1 speed;
2. console: runtime + viser view + FastAPI, a telemetry WebSocket client at 10 Hz, and
   headless Chromium (Debian's, if installed) showing the landing page with the viewer.

Prints p50/p99 of the guidance tick for both and the telemetry message rate.
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import threading
import time

import numpy as np


def measure(rt, seconds: float) -> dict[str, float]:
    rt._gms.clear()
    time.sleep(seconds)
    a = np.asarray(rt._gms)
    return {"ticks": int(a.size), "p50_ms": round(float(np.percentile(a, 50)), 3),
            "p99_ms": round(float(np.percentile(a, 99)), 3), "max_ms": round(float(a.max()), 3)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="thesis-7.6-virtual")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--no-browser", action="store_true", help="view and telemetry only")
    ap.add_argument("--nice-browser", action="store_true",
                    help="run Chromium at nice 19 (as if the browser were on another computer)")
    ap.add_argument("--pin", action="store_true",
                    help="pin Chromium to the last CPU and this process to the others")
    args = ap.parse_args()

    from console.live.runtime import ConsoleRuntime
    from console.apps.server import ConsoleServer

    rt = ConsoleRuntime(args.scenario, speed=1.0)
    rt.start()
    time.sleep(1.0)
    headless = measure(rt, args.seconds)
    rt.shutdown()

    port = free_port()
    srv = ConsoleServer(scenario=args.scenario, port=port, viewer_port=free_port(), quiet=True)
    srv.start()
    srv.wait_ready()
    msgs: list[float] = []
    stop = threading.Event()

    def telemetry() -> None:
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{port}/api/telemetry") as ws:
            while not stop.is_set():
                ws.recv(timeout=5)
                msgs.append(time.monotonic())

    th = threading.Thread(target=telemetry, daemon=True)
    th.start()
    browser = None
    chromium = None if args.no_browser else shutil.which("chromium")
    pw = None
    if chromium:
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path=chromium, headless=True, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run",
            "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(srv.url + "/")
        page.frame_locator("#viewer").locator("canvas").first.wait_for(timeout=30000)
        if args.nice_browser or args.pin:
            import os
            import subprocess

            pids = subprocess.run(["pgrep", "-f", "chromium"], capture_output=True, text=True).stdout.split()
            cpus = sorted(os.sched_getaffinity(0))
            for pid in pids:
                try:
                    if args.nice_browser:
                        os.setpriority(os.PRIO_PROCESS, int(pid), 19)
                    if args.pin and len(cpus) > 1:
                        os.sched_setaffinity(int(pid), {cpus[-1]})
                except OSError:
                    pass
            if args.pin and len(cpus) > 1:
                os.sched_setaffinity(0, set(cpus[:-1]))
    time.sleep(2.0)
    n0 = len(msgs)
    t0 = time.monotonic()
    console = measure(srv.runtime, args.seconds)
    rate = (len(msgs) - n0) / (time.monotonic() - t0)
    stop.set()
    if browser is not None:
        browser.close()
        pw.stop()
    srv.stop()
    print(json.dumps({"scenario": args.scenario, "seconds": args.seconds, "headless": headless,
                      "console": console, "browser": bool(chromium),
                      "telemetry_hz": round(rate, 2),
                      "p99_ratio": round(console["p99_ms"] / headless["p99_ms"], 3)}, indent=2))


if __name__ == "__main__":
    main()
