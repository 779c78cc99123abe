"""A secret never enters a recording, a report or a log line (issue 17 items 1 and 10).

The token is the one secret of the configuration (``[server] token``): whoever holds it
drives the boat, and recordings download without one. Each test below fails on the code
before the fix (the recording held ``config.to_dict()`` verbatim; uvicorn logged the
telemetry socket's ``?token=``).
"""

from __future__ import annotations

import json
import logging
import time

import pytest
from _helpers import free_port

from console.config import SECRET_FIELDS, config_from_dict, redact

TOKEN = "s3cret-token-for-the-tests-0123456789"


def _all_text(path) -> str:
    """Every message payload, schema and metadata record of an MCAP file, decompressed."""
    from mcap.reader import make_reader

    parts: list[str] = []
    with open(path, "rb") as f:
        r = make_reader(f)
        for schema, _channel, message in r.iter_messages():
            parts.append(message.data.decode("utf-8", "replace"))
            if schema is not None:
                parts.append(schema.data.decode("utf-8", "replace"))
    with open(path, "rb") as f:
        for m in make_reader(f).iter_metadata():
            parts.append(json.dumps(dict(m.metadata)))
    return "\n".join(parts)


def test_the_config_knows_its_secrets_and_leaves_them_out():
    assert ("server", "token") in SECRET_FIELDS
    cfg = config_from_dict({"server": {"token": TOKEN}})
    assert cfg.server.token == TOKEN
    assert cfg.to_dict()["server"]["token"] == ""
    assert cfg.to_dict(secrets=True)["server"]["token"] == TOKEN
    assert TOKEN not in repr(cfg)
    raw = {"name": "s", "config": {"server": {"token": TOKEN, "port": 8100}},
           "list": [{"token": TOKEN}], "token": ""}
    clean = redact(raw)
    assert TOKEN not in json.dumps(clean)
    assert clean["config"]["server"]["port"] == 8100 and raw["config"]["server"]["token"] == TOKEN


def test_a_token_never_enters_a_recording(tmp_path):
    """The recorder's header carries the config and the scenario's raw table: a token in
    either (a config file's ``[server]``, a scenario's ``[config.server]``) is left out, and
    the reader never hands one on even from an older file."""
    pytest.importorskip("mcap")
    from _helpers import sim_loop

    from console.missions.scenario import scenario_from_dict
    from console.recording.reader import McapLog
    from console.recording.writer import Recorder

    raw = {"name": "secret-run", "time_limit_s": 5.0, "map": {"builtin": "mclab", "known": True},
           "start": {"pose": [2.0, 3.2, 0.0]}, "goal": {"position": [4.0, 3.2]},
           "config": {"server": {"token": TOKEN}}}
    sc = scenario_from_dict(raw)
    cfg = sc.config
    assert cfg.server.token == TOKEN  # the scenario's config does carry it
    loop, *_ = sim_loop(sc, cfg)
    out = tmp_path / "secret.mcap"
    rec = Recorder(out, cfg, run={"scenario": sc.name, "scenario_raw": sc.raw}).start()
    for k in range(30):
        t, g_ms = loop.step()
        rec.record_tick(t, loop, guidance=g_ms is not None)
    summary = rec.close()
    assert summary["messages"]["/cmd/thrust"] == 30
    text = _all_text(out)
    assert "secret-run" in text and '"server"' in text  # the header is there, searched
    assert TOKEN not in text
    assert TOKEN.encode() not in out.read_bytes()
    log = McapLog(out)
    assert log.config().server.token == ""


def test_uvicorn_never_logs_a_token(monkeypatch):
    """A telemetry WebSocket with ``?token=`` (the right one and a wrong guess): uvicorn
    logs each handshake with its path, and the line has the token replaced."""
    pytest.importorskip("websockets")
    from websockets.sync.client import connect

    from console.api.auth import TOKEN_ENV, redact_text
    from console.apps.server import ConsoleServer

    assert redact_text("GET /api/telemetry?token=abc&x=1") == "GET /api/telemetry?token=<redacted>&x=1"
    assert redact_text("Authorization: Bearer abc.def") == "Authorization: Bearer <redacted>"
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    keep = Keep(level=logging.DEBUG)
    port = free_port()
    srv = ConsoleServer(scenario="open-water", port=port, viewer_port=free_port(), quiet=False,
                        speed=1.0, token=TOKEN, read_open=False)
    lg = logging.getLogger("uvicorn.error")
    lg.addHandler(keep)
    try:
        srv.start()
        srv.wait_ready()
        wrong = "wrong-guess-" + "x" * 20
        for tok in (TOKEN, wrong):
            try:
                with connect(f"ws://127.0.0.1:{port}/api/telemetry?token={tok}",
                             open_timeout=30) as ws:
                    ws.recv(timeout=30)
            except Exception:  # noqa: BLE001 - the wrong guess is refused: that is fine
                pass
        t0 = time.monotonic()
        while sum("telemetry" in s for s in lines) < 2 and time.monotonic() - t0 < 30:
            time.sleep(0.05)
    finally:
        lg.removeHandler(keep)
        srv.stop()
    ws_lines = [s for s in lines if "telemetry" in s]
    assert len(ws_lines) >= 2, lines  # both handshakes were logged: the check has lines to read
    assert not any(TOKEN in s or wrong in s for s in lines), ws_lines
    assert all("token=<redacted>" in s for s in ws_lines), ws_lines
