"""``usv-console serve``: one process, three parts (DESIGN.md §1).

* a :class:`console.runtime.ConsoleRuntime` whose worker thread runs the GNC loop;
* a ``viser.ViserServer`` with the :class:`console.web.scene.ConsoleView` (3D/2D view and
  GUI panels) on ``port + 1``;
* uvicorn serving the FastAPI app (REST API, telemetry WebSocket, landing page) on ``port``.

The landing page at ``http://HOST:PORT/`` embeds the viewer, so one address is enough.
Ctrl-C stops the thrusters first, then the loop, the viewer and the web server.
"""

from __future__ import annotations

import signal
import sys
import threading
from importlib import resources
from pathlib import Path

from console.config import Config


def landing_html(viewer_url: str) -> str:
    text = (resources.files("console.web") / "landing.html").read_text(encoding="utf-8")
    return text.replace("{viewer_url}", viewer_url).replace("{{", "{").replace("}}", "}")


class ConsoleServer:
    """Runtime + viewer + API, started and stopped together (also used by the tests)."""

    def __init__(self, *, scenario: str = "open-water", host: str = "127.0.0.1", port: int = 8000,
                 viewer_port: int | None = None, config: Config | None = None, speed: float = 1.0,
                 seed: int = 0, quiet: bool = False) -> None:
        import uvicorn
        import viser

        from console.api.app import create_app
        from console.runtime import ConsoleRuntime
        from console.web.scene import ConsoleView

        self.host = host
        self.port = int(port)
        self.viewer_port = int(viewer_port) if viewer_port is not None else self.port + 1
        self.runtime = ConsoleRuntime(scenario, config=config, seed=seed, speed=speed)
        self.viser = viser.ViserServer(host=host, port=self.viewer_port, verbose=False)
        self.view = ConsoleView(self.runtime, self.viser)
        shown_host = "127.0.0.1" if host in ("0.0.0.0", "") else host
        self.viewer_url = f"http://{shown_host}:{self.viewer_port}"
        self.url = f"http://{shown_host}:{self.port}"
        app = create_app(self.runtime, landing_html=landing_html(self.viewer_url),
                         viewer_url=self.viewer_url)
        cfg = uvicorn.Config(app, host=host, port=self.port, log_level="warning" if quiet else "info",
                             access_log=False, lifespan="off")
        self.uvicorn = uvicorn.Server(cfg)
        self.uvicorn.install_signal_handlers = lambda: None  # type: ignore[method-assign]
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.runtime.start()
        self.view.start()
        self._thread = threading.Thread(target=self.uvicorn.run, name="uvicorn", daemon=True)
        self._thread.start()

    def wait_ready(self, timeout: float = 15.0) -> None:
        import time

        t0 = time.monotonic()
        while not self.uvicorn.started:
            if time.monotonic() - t0 > timeout:
                raise TimeoutError("the web server did not start")
            if self._thread is not None and not self._thread.is_alive():
                raise RuntimeError(f"the web server could not start on {self.host}:{self.port}")
            time.sleep(0.05)

    def stop(self) -> None:
        """Thrusters first, then the loop, the viewer and the web server."""
        self.runtime.stop()
        self.runtime.shutdown()
        self.view.stop()
        self.uvicorn.should_exit = True
        if self._thread is not None:
            self._thread.join(5.0)
        self.viser.stop()


def serve(*, scenario: str, host: str, port: int, config: Config | None, backend: str = "sim") -> int:
    if backend != "sim":
        print("usv-console: error: the hardware backend is not available yet "
              "(RPLIDAR/Arduino/Qualisys I/O lands with the hardware issue)", file=sys.stderr)
        return 2
    srv = ConsoleServer(scenario=scenario, host=host, port=port, config=config)
    stop = threading.Event()

    def on_signal(signum, frame) -> None:  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    srv.start()
    try:
        srv.wait_ready()
    except (TimeoutError, RuntimeError) as e:
        srv.stop()
        print(f"usv-console: error: {e}", file=sys.stderr)
        return 2
    print(f"usv-console: console on the simulator ({srv.runtime.scenario.name}) at {srv.url}  "
          f"(viewer {srv.viewer_url}, REST API {srv.url}/docs) — Ctrl-C to stop", flush=True)
    try:
        while not stop.is_set():
            stop.wait(0.5)
            if srv.runtime.error is not None:
                print(f"usv-console: {srv.runtime.snapshot().message}", file=sys.stderr)
    finally:
        print("usv-console: stopping: thrusters zeroed", file=sys.stderr, flush=True)
        srv.stop()
    return 0


__all__ = ["ConsoleServer", "landing_html", "serve", "Path"]
