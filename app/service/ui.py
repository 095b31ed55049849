"""The web console: static pages at ``/ui`` and the data routes they read under ``/console``.

Token: the pages (``/ui/**``: HTML, JS, CSS, no data) are served without it, because a
browser cannot put a bearer header on a navigation; everything they show comes from the
token-protected API (``/jobs``, ``/avoid``, ``/console/...``): the page asks for the token
once, keeps it in the tab's ``sessionStorage`` and sends it as ``Authorization: Bearer``
on every fetch. The live stream is read with ``fetch`` streaming for the same reason, so
the token never appears in a URL (or in access logs).

Nothing is loaded from elsewhere: the files are in app/service/static/.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import APIRouter, FastAPI, Query, Request
from fastapi.responses import FileResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles

from app.avoid import BadRequest, check_count
from app.scenarios.evaluate import read_records
from app.scenarios.trajectories import DIRNAME, FILES, list_runs, read_header
from app.schemas import AvoidRequest, to_domain
from app.service.monitor import BeaconMonitor
from solver.constraints import build_constraints

log = logging.getLogger(__name__)

STATIC = Path(__file__).parent / "static"
#: How often the live stream sends a snapshot when beacons arrive [s], and at least [s].
STREAM_PERIOD_S = 0.1
STREAM_KEEPALIVE_S = 1.0
#: A stream ends after this long [s] (the page reconnects): no connection outlives a
#: shutdown by more, and every response is bounded.
STREAM_MAX_S = 60.0
#: Per-run rows returned to the job page at most (the table sorts them in the browser).
MAX_RECORDS = 20_000
_KEY = re.compile(r"^[0-9a-f]{16}$")
_MEDIA = {".json": "application/json", ".f32": "application/octet-stream",
          ".u8": "application/octet-stream"}  # fmt: skip

ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "bearer token missing or wrong"},
    404: {"description": "no such job, run or file"},
    422: {"description": "invalid input; the message names the field"},
}


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    cfg = app.state.settings
    app.state.monitor = None
    if cfg.monitor:
        app.state.monitor = await BeaconMonitor.open(cfg.monitor, cfg.monitor_origin)
    try:
        yield
    finally:
        if app.state.monitor is not None:
            app.state.monitor.close()


console_router = APIRouter(prefix="/console", tags=["console"], lifespan=_lifespan)


def install_console(app: FastAPI) -> None:
    """The console's data routes and its static pages at /ui (see the module docstring)."""
    app.include_router(console_router)
    # A mount is outside the app-wide token dependency: these files hold no data.
    app.mount("/ui", StaticFiles(directory=STATIC, html=True), name="ui")


def _out_dir(request: Request, job_id: str) -> Path:
    store = request.app.state.store
    if not re.fullmatch(r"[0-9a-f]{32}", job_id) or store.get(job_id) is None:
        raise BadRequest(f"job_id: no job {job_id!r}", 404)
    return Path(store.job_dir(job_id)) / "out"


@console_router.get("/jobs/{job_id}/runs", responses=ERRORS,
                    summary="A job's per-run records and its recorded trajectories")  # fmt: skip
async def job_runs(
    job_id: str, request: Request, limit: int = Query(MAX_RECORDS, ge=1, le=MAX_RECORDS)
) -> dict[str, Any]:
    out = _out_dir(request, job_id)
    records = read_records(out / "runs.jsonl")
    return {"records": records[:limit], "total": len(records), "recorded": list_runs(out)}


@console_router.get("/jobs/{job_id}/runs/{key}/{name}", responses=ERRORS,
                    summary="A file of a recorded run (header.json or a raw array; Range allowed)")  # fmt: skip
async def run_file(job_id: str, key: str, name: str, request: Request) -> FileResponse:
    out = _out_dir(request, job_id)
    if not _KEY.match(key):
        raise BadRequest(f"key: {key!r} is not a recording key", 404)
    if name not in FILES:
        raise BadRequest(f"name: {name!r} is not one of {', '.join(FILES)}", 404)
    d = out / DIRNAME / key
    try:
        read_header(d)  # complete recordings only
    except ValueError:
        raise BadRequest(f"key: no complete recording {key!r} in this job", 404) from None
    return FileResponse(d / name, media_type=_MEDIA[Path(name).suffix])


@console_router.post("/constraints", responses=ERRORS,
                     summary="The constraint rows (half-spaces) /avoid builds for a request")  # fmt: skip
async def constraints(req: AvoidRequest, request: Request) -> dict[str, Any]:
    """For drawing: ``normal . v >= offset`` per row [m/s], hard (obstacles, limits) or not,
    and the speed radius used. The velocity itself comes from POST /avoid."""
    check_count(len(req.neighbors) + len(req.obstacles), request.app.state.settings.max_neighbors)
    try:
        agent, neighbors, obstacles, options = to_domain(req)
        cs = build_constraints(agent, neighbors, obstacles, options)
    except ValueError as exc:
        raise BadRequest(str(exc)) from None
    return {
        "rows": [
            {"label": label, "normal": normal.tolist(), "offset": offset, "hard": hard}
            for label, normal, offset, hard in cs.halfspaces()
        ],
        "speed_radius": cs.speed_radius,
        "max_speed": cs.max_speed,
    }


def _monitor(request: Request) -> BeaconMonitor:
    mon = getattr(request.app.state, "monitor", None)
    if mon is None:
        raise BadRequest(
            "monitor: not listening; start with SWARMVO_MONITOR=HOST:PORT or swarmvo monitor",
            404,
        )
    return mon  # type: ignore[no-any-return]


@console_router.get("/monitor", responses=ERRORS, summary="Live swarm: the latest beacons")
async def monitor_snapshot(request: Request) -> dict[str, Any]:
    return _monitor(request).snapshot()


@console_router.get("/monitor/stream", responses=ERRORS,
                    summary="Live swarm as server-sent events (one snapshot per event)")  # fmt: skip
async def monitor_stream(request: Request) -> StreamingResponse:
    mon = _monitor(request)

    async def events() -> AsyncIterator[bytes]:
        seen = -1
        loop = asyncio.get_running_loop()
        last = 0.0
        end = loop.time() + STREAM_MAX_S
        while loop.time() < end and not await request.is_disconnected():
            now = loop.time()
            if mon.version != seen or now - last >= STREAM_KEEPALIVE_S:
                seen, last = mon.version, now
                yield b"data: " + json.dumps(mon.snapshot()).encode() + b"\n\n"
            await asyncio.sleep(STREAM_PERIOD_S)

    return StreamingResponse(events(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-store"})  # fmt: skip
