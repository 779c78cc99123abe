"""Every endpoint documents itself (issue 18 item 5): a summary written for it (not FastAPI's
default from the function name), a description, and every error status its handler can
raise, found in the handler's own source."""

from __future__ import annotations

import inspect
import re

import pytest
from fastapi.routing import APIRoute

from console.api.app import create_app
from console.live.runtime import ConsoleRuntime


@pytest.fixture(scope="module")
def app():
    rt = ConsoleRuntime("open-water", speed=0, autostart=False)
    yield create_app(rt)
    rt.shutdown()


def _default_summary(route: APIRoute) -> str:
    return route.name.replace("_", " ").title()


def test_every_operation_has_a_summary_and_a_description(app):
    spec = app.openapi()
    routes = {r.path: r for r in app.routes if isinstance(r, APIRoute) and r.include_in_schema}
    missing = []
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            r = next(x for x in app.routes if isinstance(x, APIRoute) and x.path == path
                     and method.upper() in x.methods)
            if not op.get("summary") or op["summary"] == _default_summary(r):
                missing.append(f"{method.upper()} {path}: no summary")
            if not op.get("description"):
                missing.append(f"{method.upper()} {path}: no description")
    assert routes and not missing, missing


_RAISED = re.compile(r"HTTPException\(\s*(\d{3})|status\s*=\s*(\d{3})")


def test_every_error_a_handler_raises_is_documented(app):
    spec = app.openapi()
    undocumented = []
    for r in app.routes:
        if not isinstance(r, APIRoute) or not r.include_in_schema:
            continue
        src = inspect.getsource(r.endpoint)
        codes = {int(a or b) for a, b in _RAISED.findall(src)}
        if "_cmd(" in src:
            codes.add(422)  # _cmd's default status
        for method in r.methods:
            op = spec["paths"][r.path][method.lower()]
            documented = {int(c) for c in op.get("responses", {})}
            for c in sorted(codes - documented - {r.status_code or 200}):
                undocumented.append(f"{method} {r.path}: raises {c}, not documented")
            assert 403 in documented, f"{method} {r.path}: the middleware's 403 undocumented"
    assert not undocumented, undocumented


@pytest.mark.slow  # a browser / a console process: scheduled first (conftest.py)
def test_docs_render_with_the_network_cut(app):
    """/docs and /redoc work offline (issue 21 item 6): every request that is not to this
    machine is aborted, and Swagger UI still lists the operations and ReDoc the summaries."""
    import shutil
    import threading
    import time
    from urllib.parse import urlsplit

    import uvicorn

    from tests._helpers import free_port
    from tests.test_browser import CHROME_ARGS

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning",
                                           lifespan="off"))
    server.install_signal_handlers = lambda: None
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    t0 = time.monotonic()
    while not server.started:
        assert time.monotonic() - t0 < 15, "uvicorn did not start"
        time.sleep(0.05)
    cut: list[str] = []

    def offline(route):
        if urlsplit(route.request.url).hostname in ("127.0.0.1", "localhost"):
            route.continue_()
        else:
            if route.request.resource_type in ("script", "stylesheet", "fetch", "xhr"):
                cut.append(route.request.url)  # (ReDoc's "powered by" logo is an image)
            route.abort("internetdisconnected")

    n_ops = sum(len(v) for v in app.openapi()["paths"].values())
    summary = app.openapi()["paths"]["/api/state"]["get"]["summary"]
    try:
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=chromium, headless=True, args=CHROME_ARGS)
            page = b.new_page()
            page.set_default_timeout(60_000)
            page.route("**/*", offline)
            page.goto(f"http://127.0.0.1:{port}/docs")
            page.locator(".opblock-summary").first.wait_for(state="visible")
            shown = page.locator(".opblock-summary").count()
            page.goto(f"http://127.0.0.1:{port}/redoc")
            page.get_by_text(summary).first.wait_for(state="attached")
            b.close()
    finally:
        server.should_exit = True
        th.join(5)
    assert shown == n_ops, (shown, n_ops)
    assert not cut, cut
