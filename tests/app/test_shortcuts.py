"""GET /healthz is answered before the router (app/service/main.py Shortcuts) and bodiless
requests skip the body buffering: what they still get is the route's body, the metrics,
the Server-Timing header, the body limit and (elsewhere) the token."""

from __future__ import annotations

import asyncio

from fastapi.testclient import TestClient

from app.service.main import create_app
from app.service.routes import healthz
from app.service.settings import Settings


def _count(text: str, route: str) -> float:
    for line in text.splitlines():
        if line.startswith("swarmvo_requests_total{") and f'route="{route}"' in line:
            return float(line.rsplit(" ", 1)[1])
    return 0.0


def test_healthz_is_counted_timed_and_the_route_s_body(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, token="t"))) as c:
        for _ in range(3):
            r = c.get("/healthz")  # open without the token
            assert r.status_code == 200 and r.json()["status"] == "ok"
            assert r.headers["content-type"] == "application/json"
            assert r.headers["server-timing"].startswith("app;dur=")
        metrics = c.get("/metrics", headers={"Authorization": "Bearer t"}).text
        assert _count(metrics, "/healthz") == 3
        # The shortcut answers what the route would.
        store = c.app.state.store
        store.problem = "job store was unreadable"

        class Req:
            app = c.app

        route = asyncio.run(healthz(Req()))  # type: ignore[arg-type]
        fast = c.get("/healthz")
        assert fast.content == route.body and "unreadable" in fast.json()["warnings"][0]
        assert c.get("/metrics").status_code == 401  # the token still guards the rest


def test_bodiless_and_declared_bodies_keep_the_limit(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, max_body_bytes=2048))) as c:
        big = b"x" * 4096
        r = c.request("GET", "/healthz", content=big)
        assert r.status_code == 413 and "body" in r.json()["detail"]
        assert c.get("/solvers").status_code == 200  # no body: routed as before
        r = c.post("/avoid", content=b"", headers={"content-type": "application/json"})
        assert r.status_code == 422
