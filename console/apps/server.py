"""``usv-console serve``: one process, three parts (DESIGN.md §1).

* a :class:`console.live.runtime.ConsoleRuntime` whose worker thread runs the GNC loop;
* a ``viser.ViserServer`` with the :class:`console.web.scene.ConsoleView` (3D/2D view and
  GUI panels) on ``port + 1``;
* uvicorn serving the FastAPI app (REST API, telemetry WebSocket, landing page) on ``port``.

The landing page at ``http://HOST:PORT/`` embeds the viewer, so one address is enough.
Ctrl-C stops the thrusters first, then the loop, the viewer and the web server.

Both servers bind to ``host`` (127.0.0.1 by default).  Any other address needs a token
(:func:`console.api.auth.decide_auth`: ``USV_CONSOLE_TOKEN``, else ``[server] token``, else
generated and printed with the URL); see docs/security.md.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
import threading
from importlib import resources
from pathlib import Path
from typing import Mapping

from console.api.auth import (TOKEN_ENV, AuthConfigError, AuthPolicy, decide_auth,
                              install_log_redaction)
from console.config import Config, ServerConfig


def landing_html(viewer_url: str) -> str:
    text = (resources.files("console.web") / "landing.html").read_text(encoding="utf-8")
    return text.replace("{viewer_url}", viewer_url).replace("{{", "{").replace("}}", "}")


def hardware_factory(devices: dict[str, str] | None):
    """A factory for the runtime's hardware backend, or None when no device is configured
    (neither on the command line nor in the config: then switching to hardware is refused)."""
    devices = {k: v for k, v in (devices or {}).items() if v}

    def make(config: Config, clock):
        from console.io.hardware import HardwareBackend

        return HardwareBackend(config, clock, lidar=devices.get("lidar"),
                               thrusters=devices.get("thrusters"), qtm=devices.get("qtm"))

    return make


class ConsoleServer:
    """Runtime + viewer + API, started and stopped together (also used by the tests)."""

    def __init__(self, *, scenario: str = "open-water", host: str = "127.0.0.1", port: int = 8000,
                 viewer_port: int | None = None, config: Config | None = None, speed: float = 1.0,
                 seed: int = 0, quiet: bool = False, backend: str = "sim",
                 devices: dict[str, str] | None = None, token: str | None = None,
                 read_open: bool | None = None, env: Mapping[str, str] | None = None,
                 recordings: str | None = None, profile: str | None = None,
                 foxglove: int | None = None) -> None:
        """``token``/``read_open`` override ``config.server`` (``token`` also the environment's
        USV_CONSOLE_TOKEN); ``env`` replaces ``os.environ`` (tests).  An unusable token raises
        :class:`~console.api.auth.AuthConfigError` before any port opens."""
        from console.live.runtime import ConsoleRuntime

        settings = config.server if config is not None else ServerConfig()
        self._access(host, port, viewer_port, settings, token=token, read_open=read_open, env=env)
        self._assemble(ConsoleRuntime(scenario, config=config, seed=seed, speed=speed,
                                      backend=backend, hardware_factory=hardware_factory(devices),
                                      recordings=recordings or settings.recordings,
                                      profile=profile), quiet=quiet)
        self.foxglove = None
        if foxglove is not None:
            from console.apps.foxglove_live import FoxgloveLive

            self.foxglove = FoxgloveLive(self.runtime, host=host, port=foxglove, auth=self.auth)

    def _access(self, host: str, port: int, viewer_port: int | None, settings: ServerConfig, *,
                token: str | None = None, read_open: bool | None = None,
                env: Mapping[str, str] | None = None) -> None:
        """Addresses and the access policy (before any port opens)."""
        self.auth = server_auth(host, settings, token=token, read_open=read_open, env=env)
        self.host = host
        self.port = int(port)
        self.viewer_port = int(viewer_port) if viewer_port is not None else self.port + 1
        # read_open = false: viser streams the scene to every client before it can unlock, so
        # the viewer is then reachable from this machine only
        self.viewer_host = host if self.auth.read_open or not self.auth.required else "127.0.0.1"

    def _assemble(self, runtime, *, quiet: bool) -> None:
        """The viewer and the web server around ``runtime`` (a simulator, hardware or log
        replay runtime: console/apps/replay.py's ReplayServer assembles the same parts)."""
        import uvicorn
        import viser

        from console.api.app import create_app
        from console.web.scene import ConsoleView

        from console.web import viser_guard

        self.runtime = runtime
        # frames capped, Host checked on a loopback console (issue 17 items 3, 11)
        viser_guard.install(loopback_only=self.auth.loopback_origins)
        self.viser = viser.ViserServer(host=self.viewer_host, port=self.viewer_port, verbose=False)
        self.viewer_port = int(self.viser.get_port())  # viser moves on when the port is taken
        self.auth = dataclasses.replace(self.auth, ports=(self.port, self.viewer_port))
        self.view = ConsoleView(self.runtime, self.viser, auth=self.auth)
        self.viewer_url = f"http://{_shown_host(self.viewer_host)}:{self.viewer_port}"
        self.url = f"http://{_shown_host(self.host)}:{self.port}"
        self.view.api_url = self.url
        app = create_app(self.runtime, landing_html=landing_html(self.viewer_url),
                         viewer_url=self.viewer_url, auth=self.auth)
        install_log_redaction()  # uvicorn logs WebSocket paths with their ?token=
        cfg = uvicorn.Config(app, host=self.host, port=self.port,
                             log_level="warning" if quiet else "info", access_log=False,
                             lifespan="off")
        self.uvicorn = uvicorn.Server(cfg)
        self.uvicorn.install_signal_handlers = lambda: None  # type: ignore[method-assign]
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.runtime.start()
        self.view.start()
        if getattr(self, "foxglove", None) is not None:
            self.foxglove.start()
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
        from console.runtime.commands import CommandError

        try:
            self.runtime.stop()
        except CommandError:  # a log replay has no thrusters (and refuses STOP: read-only)
            pass
        self.runtime.shutdown()
        if getattr(self, "foxglove", None) is not None:
            self.foxglove.stop()
        self.view.stop()
        self.uvicorn.should_exit = True
        if self._thread is not None:
            self._thread.join(5.0)
        self.viser.stop()


def _shown_host(host: str) -> str:
    if host in ("0.0.0.0", "", "::"):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host


def server_auth(host: str, settings: ServerConfig, *, token: str | None = None,
                read_open: bool | None = None, env: Mapping[str, str] | None = None
                ) -> AuthPolicy:
    """The access policy of a console bound to ``host`` (docs/security.md): an explicit
    ``token``, else USV_CONSOLE_TOKEN, else ``settings.token``; with none, a non-loopback
    console gets a generated one."""
    env = os.environ if env is None else env
    if token is not None:
        env = {TOKEN_ENV: token}
    return decide_auth(host, configured=settings.token, env=env,
                       read_open=settings.read_open if read_open is None else read_open)


def access_lines(srv: ConsoleServer) -> list[str]:
    """What ``serve`` prints about access at start: a generated token in full (nobody else
    knows it), a configured one never."""
    a = srv.auth
    if not a.required:
        return [f"usv-console: listening on {srv.host} only: no token needed on this machine"]
    lines = []
    if a.generated:
        lines.append(f"usv-console: listening on {srv.host} (not loopback): commands need this "
                     f"token, generated now (set {TOKEN_ENV} or [server] token to choose one):")
        lines.append(f"usv-console: token {a.token}")
    else:
        lines.append(f"usv-console: commands need the configured token ({TOKEN_ENV} or "
                     "[server] token)")
    lines.append("usv-console: send it as 'Authorization: Bearer <token>'; in the viewer, type it "
                 "into 'token' and press 'unlock'")
    if a.read_open:
        lines.append("usv-console: reads (state, map, telemetry, the viewer's scene) stay open "
                     "([server] read_open = true)")
    else:
        lines.append("usv-console: reads need the token too; the viewer listens on "
                     f"{srv.viewer_host} only ([server] read_open = false)")
    return lines


def serve(*, scenario: str, host: str, port: int, config: Config | None, backend: str = "sim",
          devices: dict[str, str] | None = None, recordings: str | None = None,
          profile: str | None = None, foxglove: int | None = None) -> int:
    from console.io.hardware import HardwareError
    from console.apps.foxglove_live import FoxgloveError

    # building the session compiles the numba kernels on the first start after an install
    # (20-60 s on 2 cores; numba's cache makes later starts take a few seconds): say so
    print(f"usv-console: starting ({scenario}); the first start after an install compiles "
          "the GNC kernels, up to a minute", flush=True)
    try:
        srv = ConsoleServer(scenario=scenario, host=host, port=port, config=config,
                            backend=backend, devices=devices, recordings=recordings,
                            profile=profile, foxglove=foxglove)
    except (HardwareError, AuthConfigError, FoxgloveError) as e:
        print(f"usv-console: error: {e}", file=sys.stderr)
        return 2
    where = "the simulator" if backend == "sim" else "the hardware backend"
    return run_until_signal(
        srv, f"usv-console: console on {where} ({srv.runtime.scenario.name}) at {srv.url}  "
             f"(viewer {srv.viewer_url}, REST API {srv.url}/docs) — Ctrl-C to stop",
        stop_message="usv-console: stopping: thrusters zeroed")


def console_line(srv) -> str:
    """The line ``serve`` prints last: the address to open (the landing page embeds the
    viewer, so it is the only one an operator needs)."""
    return f"usv-console: open {srv.url}/"


def run_until_signal(srv, banner: str, stop_message: str | None = None) -> int:
    """Start ``srv`` (a ConsoleServer), print ``banner`` and the access lines, and serve
    until SIGINT/SIGTERM; a loop error is reported on stderr. 2 if it cannot start."""
    stop = threading.Event()

    def on_signal(signum, frame) -> None:  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        srv.start()
        srv.wait_ready()
    except (TimeoutError, RuntimeError) as e:  # FoxgloveError is a RuntimeError
        srv.stop()
        print(f"usv-console: error: {e}", file=sys.stderr)
        return 2
    print(banner, flush=True)
    print("\n".join(access_lines(srv)), flush=True)
    fox = getattr(srv, "foxglove", None)
    if fox is not None:
        print(f"usv-console: Foxglove live at {fox.url} (Open connection > Foxglove WebSocket)",
              flush=True)
    # last, on its own line, after viser's box with the viewer's address (issue 21 item 6)
    print(console_line(srv), flush=True)
    reported = None
    try:
        while not stop.is_set():
            stop.wait(0.5)
            err = srv.runtime.error
            if err is not None and err is not reported:  # once per error, not every 0.5 s
                reported = err
                print(f"usv-console: {srv.runtime.snapshot().message} (thrusters at zero; "
                      "reset or load a scenario to run again; Ctrl-C quits)", file=sys.stderr, flush=True)
    finally:
        if stop_message:
            print(stop_message, file=sys.stderr, flush=True)
        srv.stop()
    return 0


__all__ = ["ConsoleServer", "access_lines", "console_line", "landing_html", "run_until_signal", "serve",
           "server_auth", "Path"]
