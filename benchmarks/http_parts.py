"""Where a request's server time goes, in process (no sockets): CPU per call of the parts
of one ``/avoid`` (10 neighbours, the bodies of ``swarmvo bench http``), of one
``/avoid/batch`` of 1000 agents, and whole ASGI calls of the app (``/healthz``,
``/avoid``, ``/avoid/batch``) against a bare FastAPI route.

    PYTHONPATH=$PWD python benchmarks/http_parts.py

CPU time (``time.process_time``), the best of 7 rounds: on a shared machine the wall
clock also counts the other work.
"""

from __future__ import annotations

import asyncio
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from app.avoid import answer_or_error, answer_swarm, prepare_batch_json, prepare_json
from app.schemas import to_domain
from app.service.main import create_app
from app.service.settings import Settings
from app.tools.bench_http import avoid_body, batch_body
from solver.select import select_velocity, warmup


def best(f: Callable[[int], Any], n: int, rounds: int = 7) -> float:
    """CPU [us] per call of f(i), i = 0..n-1, the best of ``rounds``."""
    out = float("inf")
    for _ in range(rounds):
        t0 = time.process_time()
        for i in range(n):
            f(i)
        out = min(out, (time.process_time() - t0) / n * 1e6)
    return out


def _scope(method: str, path: str, body: bytes) -> dict[str, Any]:
    headers = [(b"host", b"x")]
    if body:
        headers += [(b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode())]  # fmt: skip
    return {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
            "method": method, "path": path, "raw_path": path.encode(), "query_string": b"",
            "headers": headers, "scheme": "http", "server": ("127.0.0.1", 80),
            "client": ("127.0.0.1", 5), "root_path": ""}  # fmt: skip


async def _call(app: Any, method: str, path: str, body: bytes = b"") -> int:
    status = [0]

    async def receive() -> dict[str, Any]:
        return {"type": "http.request", "body": body, "more_body": False}

    async def send(message: dict[str, Any]) -> None:
        if message["type"] == "http.response.start":
            status[0] = message["status"]

    await app(_scope(method, path, body), receive, send)
    return status[0]


async def _asgi(app: Any, bare: Any, bodies: list[bytes], big: bytes) -> dict[str, float]:
    loop_cpu: dict[str, float] = {}

    async def timed(name: str, a: Any, method: str, path: str, get: Any, n: int) -> None:
        for i in range(min(n, 50)):
            assert await _call(a, method, path, get(i)) == 200
        out = float("inf")
        for _ in range(7):
            t0 = time.process_time()
            for i in range(n):
                await _call(a, method, path, get(i))
            out = min(out, (time.process_time() - t0) / n * 1e6)
        loop_cpu[name] = out

    async with app.router.lifespan_context(app):
        await timed("bare FastAPI GET route", bare, "GET", "/bare", lambda i: b"", 2000)
        await timed("GET /healthz", app, "GET", "/healthz", lambda i: b"", 2000)
        await timed("POST /avoid", app, "POST", "/avoid", lambda i: bodies[i % 64], 1000)
        await timed("POST /avoid/batch (1000)", app, "POST", "/avoid/batch", lambda i: big, 10)
    return loop_cpu


def main() -> None:
    from fastapi import FastAPI

    warmup()
    cfg = Settings(data_dir=tempfile.mkdtemp(prefix="swarmvo-parts-"))
    rng = np.random.default_rng(7)
    bodies = [avoid_body(rng) for _ in range(64)]
    big = batch_body(rng)
    args = (cfg.max_neighbors, cfg.max_avoid_work, cfg.default_method, cfg.default_solver)
    reqs = [prepare_json(b, *args)[2] for b in bodies]
    doms = [to_domain(r) for r in reqs]  # type: ignore[arg-type]
    rows = {
        "/avoid: prepare_json (validation, bounds)": best(
            lambda i: prepare_json(bodies[i % 64], *args), 1000),
        "/avoid: to_domain": best(lambda i: to_domain(reqs[i % 64]), 1000),  # type: ignore[arg-type]
        "/avoid: select_velocity": best(lambda i: select_velocity(*doms[i % 64]), 1000),
        "/avoid: answer_or_error (the whole answer)": best(
            lambda i: answer_or_error(reqs[i % 64]), 1000),  # type: ignore[arg-type]
    }  # fmt: skip
    bargs = (cfg.max_agents, cfg.max_neighbors, cfg.max_batch_work, cfg.default_method,
             cfg.default_solver)  # fmt: skip
    _, _, breq, bopts, _ = prepare_batch_json(big, *bargs)
    rows["/avoid/batch 1000: prepare_batch_json"] = best(
        lambda i: prepare_batch_json(big, *bargs), 5
    )
    rows["/avoid/batch 1000: answer_swarm"] = best(lambda i: answer_swarm(breq, bopts), 5)  # type: ignore[arg-type]
    bare = FastAPI()

    @bare.get("/bare")
    async def _bare() -> dict[str, str]:
        return {"status": "ok", "version": "0"}

    for name, us in asyncio.run(_asgi(create_app(cfg), bare, bodies, big)).items():
        rows[f"whole ASGI call: {name}"] = us
    for name, us in rows.items():
        print(f"{name:58s} {us:10.1f} us")


if __name__ == "__main__":
    main()
