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
