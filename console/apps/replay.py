"""``usv-console replay FILE``: the console on a recording (its web server and viewer), or
``--resim``: the stack re-run on the recorded sensors, compared with the recorded decisions.

The replay itself (streams, the log backend, re-simulation) is :mod:`console.recording.replay`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from console.apps.server import ConsoleServer
from console.recording.reader import LogError, McapLog
from console.live.replay import replay_runtime
from console.recording.replay import resimulate

__all__ = ["ReplayServer", "add_parser", "main"]


class ReplayServer(ConsoleServer):
    """The console (runtime + viser view + REST API) on a replay runtime: a
    :class:`console.apps.server.ConsoleServer` assembled around :func:`replay_runtime`."""

    def __init__(self, log: McapLog | str | Path, *, host: str = "127.0.0.1", port: int = 8000,
                 viewer_port: int | None = None, config: Any = None, speed: float = 1.0,
                 quiet: bool = False, token: str | None = None) -> None:
        from console.config import ServerConfig

        self._access(host, port, viewer_port, ServerConfig(), token=token)
        self._assemble(replay_runtime(log, config=config, speed=speed), quiet=quiet)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "replay", help="open the console on a recorded run (timeline: play, pause, seek, speed), "
                       "or re-simulate it with another config (--resim)")
    p.add_argument("file", metavar="FILE.mcap", help="a recording (usv-console run … --record)")
    p.add_argument("--config", default=None,
                   help="TOML overrides on top of the recording's own configuration")
    p.add_argument("--resim", action="store_true",
                   help="no console: re-simulate the decisions headless and compare them with "
                        "the recorded ones")
    p.add_argument("--out", default=None, metavar="FILE.json",
                   help="--resim: write the comparison (summary and every tick) here")
    p.add_argument("--gaps", choices=["auto", "nan", "skip"], default="auto",
                   help="empty sensor slots: NaN samples (simulator logs) or nothing")
    p.add_argument("--host", default="127.0.0.1", help="console bind address")
    p.add_argument("--port", type=int, default=8000, help="API port; the viewer uses port + 1")
    p.add_argument("--speed", type=float, default=1.0,
                   help="replay speed factor (0 = as fast as possible)")
    p.set_defaults(func=main)
    return p


def _config_for(log: McapLog, path: str | None):
    if not path:
        return None
    from console.config import load_config

    return load_config(path, base=log.config())


def main(args: argparse.Namespace) -> int:
    import json

    from console.errors import CLIError
    from console.config import ConfigError

    try:
        log = McapLog(args.file)
        cfg = _config_for(log, args.config)
        log.scenario()
    except (LogError, ConfigError) as e:
        raise CLIError(str(e)) from None
    if args.resim:
        from console.apps.runner import ProgressBar

        bar = ProgressBar(f"resim {log.scenario_name}")
        res = resimulate(log, cfg, gaps=args.gaps, progress=bar)
        bar.close()
        s = res.summary
        if args.out:
            p = Path(args.out)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(res.to_dict(), indent=1) + "\n", encoding="utf-8")
        print(json.dumps(s, indent=2))
        verdict = ("identical decisions" if s["identical"] else
                   f"{s['matching']}/{s['compared']} ticks agree; first divergence at "
                   f"{s['first_divergence_s']} s ({s['first_divergence']})")
        print(f"usv-console: resim of {log.scenario_name}: {verdict}", file=sys.stderr)
        return 0
    if not 1 <= args.port <= 65534:
        raise CLIError(f"--port must be in [1, 65534], got {args.port}")
    if not (args.speed == 0 or 0.1 <= args.speed <= 50):
        raise CLIError("--speed must be 0 or in [0.1, 50]")
    return _serve(log, cfg, args)


def _serve(log: McapLog, cfg: Any, args: argparse.Namespace) -> int:

    from console.api.auth import AuthConfigError
    from console.apps.server import run_until_signal

    try:
        srv = ReplayServer(log, host=args.host, port=args.port, config=cfg, speed=args.speed)
    except AuthConfigError as e:
        print(f"usv-console: error: {e}", file=sys.stderr)
        return 2
    return run_until_signal(
        srv, f"usv-console: replay of {log.path} ({log.scenario_name}, "
             f"{srv.runtime.replay_end:.1f} s) at {srv.url}  (viewer {srv.viewer_url}) — Ctrl-C to stop")
