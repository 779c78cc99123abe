"""The console on a recording: a :class:`console.live.runtime.ConsoleRuntime` whose backend
plays the log back (``usv-console replay FILE``; the server around it is
:mod:`console.apps.replay`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from console.recording.reader import McapLog
from console.recording.replay import LogBackend, ReplayStreams

__all__ = ["replay_runtime"]


def replay_runtime(log: McapLog | str | Path, *, config: Any = None, speed: float = 1.0,
                   gaps: str = "auto", autostart: bool = True):
    """A :class:`console.live.runtime.ConsoleRuntime` driven by the log (backend ``"replay"``):
    the stack runs on the recorded sensors, the timeline ends at the log's last tick."""
    from dataclasses import replace

    from console.live.runtime import ConsoleRuntime  # noqa: PLC0415 - the runtime is heavy

    if not isinstance(log, McapLog):
        log = McapLog(log)
    sc = log.scenario()
    if config is not None:
        sc = replace(sc, config=config)
    streams = ReplayStreams(log, gaps=gaps)

    def factory(scenario: Any, cfg: Any, clock: Any) -> LogBackend:
        return LogBackend(streams, clock, lidar=cfg.lidar)

    return ConsoleRuntime(sc, speed=speed, backend="replay", backend_factory=factory,
                          replay_end=streams.t_end, autostart=autostart,
                          commands=log.commands(), replay_dw=config is None)
