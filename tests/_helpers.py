"""Small pieces several test modules build the same way (imported as ``_helpers``: pytest
puts this folder on sys.path for the test modules in it)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

from console.runtime.session import Session


REPO_ROOT = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    """The public test data: ``../shared/data`` beside the repository root (the layout of
    every checkout and of CI's clone), or ``$USV_TEST_DATA`` when set."""
    env = os.environ.get("USV_TEST_DATA")
    return Path(env).resolve() if env else REPO_ROOT.parent / "shared" / "data"


def data_file(*parts: str) -> Path:
    """``data_root()/parts...``, or skip the test, naming the path looked for."""
    path = data_root().joinpath(*parts)
    if not path.exists():
        pytest.skip(f"public test data absent: looked for {path} "
                    f"(../shared/data beside the repository, or $USV_TEST_DATA)")
    return path


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def sim_loop(sc, cfg=None, *, seed: int = 0, virtual_source=None):
    """The headless closed loop of ``usv-console run`` on scenario ``sc``, mission set, not
    stepped yet: ``(loop, stack, backend, clock)``."""
    s = Session.simulated(sc, seed=seed, config=cfg, virtual_source=virtual_source)
    return s.loop, s.stack, s.backend, s.clock


def live_api_client(scenario: str = "open-water"):
    """Yields (runtime, TestClient) of a started console on the simulator at full speed and
    shuts it down after: the body of test_api's and test_api_mission's ``live`` fixtures."""
    import warnings

    from console.api.app import create_app
    from console.live.runtime import ConsoleRuntime

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    rt = ConsoleRuntime(scenario, speed=0)
    rt.start()
    try:
        with TestClient(create_app(rt)) as c:
            yield rt, c
    finally:
        rt.shutdown()
    assert not rt.running


def masked_messages(path):
    """(topic, log time, sequence, data) of every message of an MCAP file in file order; the
    wall-clock parts masked (the planner's ms in event texts, the start time in /config):
    what two writers of the same run must agree on."""
    import json
    import re

    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=False):
            d = m.data
            if ch.topic in ("/events", "/log"):
                d = re.sub(rb"\d+\.\d ms", b"X ms", d)
            elif ch.topic == "/config":
                j = json.loads(d)
                j["recorder"].pop("started_unix_s")
                d = json.dumps(j).encode()
            out.append((ch.topic, m.log_time, m.sequence, d))
    return out
