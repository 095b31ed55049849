"""The FastAPI service: ``create_app()`` builds it from :class:`Settings`.

Routes live in :mod:`app.service.routes` (one router per resource), validation in
:mod:`app.schemas`, decisions in :mod:`app.avoid`, where they run in
:mod:`app.service.pool`, jobs in :mod:`app.service.jobs`; errors map to HTTP in one place
(:func:`_install_error_handlers`). The ASGI middlewares, outermost first: request
metrics, the bearer token (every path but /healthz), the body limit (413/408, body
buffered), the gate for selection requests (small /avoid answered there), the shortcut
of /healthz.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any, get_args

import orjson
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app import __version__
from app.avoid import (
    BadRequest,
    answer_or_error,
    decide_json,
    prepare_batch_json,
    prepare_json,
    stop_answer,
)
from app.schemas import Method, format_errors
from app.service.columnar import columns_router
from app.service.jobs import JobRunner, JobStore
from app.service.metrics import Metrics, RequestMetrics
from app.service.pool import SelectionPool
from app.service.routes import (
    avoid_router,
    batch_answer,
    health_body,
    jobs_router,
    system_router,
)
from app.service.settings import Settings
from app.service.ui import install_console
from solver.select import warmup

log = logging.getLogger(__name__)

OPEN_PATHS = ("/healthz", "/ui")
#: The console's static files (HTML/JS/CSS, no data: app/service/ui.py): a browser cannot
#: add a bearer header when it opens a page, so the page asks for the token and sends it
#: with every data request it makes.
OPEN_PREFIXES = ("/ui/",)


class BodyLimit:
    """ASGI middleware: 413 for a body over ``limit`` bytes (declared or streamed, e.g.
    chunked), 408 for one that takes longer than ``timeout_s`` to arrive (slow clients).

    The body is read here, bounded, and replayed to the app, so the limit answers 413
    before any parsing."""

    def __init__(self, app: Any, limit: int, timeout_s: float) -> None:
        self.app = app
        self.limit = limit
        self.timeout_s = timeout_s

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        too_large = {"detail": f"body: larger than {self.limit} bytes"}
        has_body = False
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared > self.limit or declared < 0:
                    await _send_json(send, 413, too_large)
                    return
                has_body = has_body or declared > 0
            elif name == b"transfer-encoding":
                has_body = True
        if not has_body:
            # Neither a length nor chunks (GET /healthz, /metrics...): HTTP/1.1 says no
            # body follows, so there is nothing to bound or to wait for.
            await self.app(scope, receive, send)
            return

        async def read() -> bytes | None:
            """The whole body; None once a 413 is sent or the client went away."""
            chunks: list[bytes] = []
            seen = 0
            while True:
                message = await receive()
                if message["type"] != "http.request":
                    return None
                body = message.get("body", b"")
                seen += len(body)
                if seen > self.limit:
                    await _send_json(send, 413, too_large)
                    return None
                chunks.append(body)
                if not message.get("more_body", False):
                    return b"".join(chunks)

        try:
            whole = await _within(read(), self.timeout_s)
        except asyncio.TimeoutError:
            await _send_json(send, 408, {"detail": f"body: not received within {self.timeout_s} s"})
            return
        if whole is None:
            return
        await self.app(scope, _replay(whole, receive), send)


async def _within(aw: Any, seconds: float) -> Any:
    """``await aw`` with a deadline: asyncio.timeout where there is one (Python 3.11+:
    no extra task per request, as wait_for makes), else wait_for."""
    timeout = getattr(asyncio, "timeout", None)
    if timeout is None:  # pragma: no cover - Python 3.10
        return await asyncio.wait_for(aw, seconds)
    async with timeout(seconds):
        return await aw


def _replay(body: bytes, receive: Any) -> Any:
    """An ASGI ``receive`` that hands the app the already-read ``body`` in one message,
    then passes on whatever comes next (a disconnect)."""
    replayed = False

    async def replay() -> Any:
        nonlocal replayed
        if not replayed:
            replayed = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


class HeavyGate:
    """ASGI middleware for large selection requests (body over ``threshold`` bytes, or of
    unknown length): at most ``slots`` at once, the others waiting before their bodies
    are read. A large ``POST /avoid`` is parsed and answered in a worker process
    (:func:`app.avoid.decide_json`): validating 1,000 neighbours takes about 15 ms of
    CPU, which on the event loop would delay /healthz by as much per request.

    It is also where the JSON fast paths are: a small ``POST /avoid`` and every JSON
    ``POST /avoid/batch`` are parsed by pydantic's JSON parser and answered here
    (:func:`app.avoid.prepare_json`, :func:`app.avoid.prepare_batch_json` with the
    route's :func:`app.service.routes.batch_answer`), without the router."""

    PATHS = ("/avoid", "/avoid/batch")

    def __init__(self, app: Any, slots: int, threshold: int, settings: Settings) -> None:
        self.app = app
        self.threshold = threshold
        self.cfg = settings
        self._slots = slots
        self._sem: asyncio.Semaphore | None = None

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["path"] not in self.PATHS:
            await self.app(scope, receive, send)
            return
        size = -1
        for name, value in scope.get("headers", ()):
            if name == b"content-length" and value.isdigit():
                size = int(value)
        path = scope["path"]
        # The fast paths: pydantic parses the raw JSON itself and the answer is sent as
        # it is, without the router's request and response models (the same validation,
        # bounds and answer; about 0.25 ms less per /avoid, half of a 1000-agent batch).
        batch = path == "/avoid/batch" and scope["method"] == "POST" and _is_json(scope)
        if 0 <= size <= self.threshold:
            if (path == "/avoid" and scope["method"] == "POST" and _is_json(scope)) or batch:
                message = await receive()  # the whole body: BodyLimit (outside) buffered it
                raw = message.get("body", b"")
                answer = self._answer_batch if batch else self._answer_small
                if await answer(scope, raw, send):
                    return
                await self.app(scope, _replay(raw, receive), send)
                return
            await self.app(scope, receive, send)
            return
        if self._sem is None:  # created in the serving loop
            self._sem = asyncio.Semaphore(self._slots)
        async with self._sem:
            if not batch and (path != "/avoid" or scope["method"] != "POST" or not _is_json(scope)):
                await self.app(scope, receive, send)
                return
            message = await receive()  # the whole body: BodyLimit (outside) buffered it
            raw = message.get("body", b"")
            if await (self._answer_batch if batch else self._answer)(scope, raw, send):
                return
            await self.app(scope, _replay(raw, receive), send)

    async def _answer_batch(self, scope: Any, raw: bytes, send: Any) -> bool:
        """Answer a JSON /avoid/batch as the route does (routes.batch_answer)."""
        cfg = self.cfg
        code, body, req, opts, work = prepare_batch_json(
            raw, cfg.max_agents, cfg.max_neighbors, cfg.max_batch_work, cfg.default_method,
            cfg.default_solver)  # fmt: skip
        headers = None
        if req is not None:
            code, body, headers = await batch_answer(scope["app"].state, req, opts, work)
        assert body is not None
        scope["route"] = _BATCH_ROUTE  # for the metrics' route label
        extra = [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
        await _send_raw(send, code, orjson.dumps(body), extra)
        return True

    async def _answer_small(self, scope: Any, raw: bytes, send: Any) -> bool:
        """Answer a small /avoid: inline when its work is at most ``inline_work``, else in
        a worker process under the time budget (as the route does); False to route it."""
        cfg = self.cfg
        code, body, req, work = prepare_json(raw, cfg.max_neighbors, cfg.max_avoid_work,
                                             cfg.default_method, cfg.default_solver)  # fmt: skip
        if req is not None:
            if work <= cfg.inline_work:
                code, body = answer_or_error(req)
            else:
                pool: SelectionPool = scope["app"].state.pool
                try:
                    code, body = await pool.run("process", cfg.builtin_budget_ms,
                                                answer_or_error, req)  # fmt: skip
                except asyncio.TimeoutError:
                    log.warning("selection ran past %s ms; answering stop", cfg.builtin_budget_ms)
                    code, body = 200, stop_answer(len(req.agent.position), req.options.method,
                                                  f"time budget: no answer within {cfg.builtin_budget_ms} ms")  # fmt: skip
        if body is None:
            return False  # an external backend: the route answers under its budget
        await self._send(scope, code, body, send)
        return True

    async def _send(self, scope: Any, code: int, body: dict[str, Any], send: Any) -> None:
        scope["route"] = _AVOID_ROUTE  # for the metrics' route label
        if code == 200:
            metrics: Metrics = scope["app"].state.metrics
            metrics.child("answers", body["status"]).inc()
            metrics.solve.observe(body["solve_time_us"] / 1e6)
        await _send_json(send, code, body)

    async def _answer(self, scope: Any, raw: bytes, send: Any) -> bool:
        """Answer a large /avoid from a worker process; False to route it normally."""
        cfg = self.cfg
        pool: SelectionPool = scope["app"].state.pool
        args = (raw, cfg.max_neighbors, cfg.max_avoid_work, cfg.default_method, cfg.default_solver)
        try:
            code, body = await pool.run("process", cfg.builtin_budget_ms, decide_json, *args)
        except asyncio.TimeoutError:
            log.warning("selection ran past %s ms; answering stop", cfg.builtin_budget_ms)
            dim, method = _stop_shape(raw, cfg.default_method)
            code, body = 200, stop_answer(dim, method,
                                          f"time budget: no answer within {cfg.builtin_budget_ms} ms")  # fmt: skip
        if code == 0 or body is None:
            return False
        await self._send(scope, code, body, send)
        return True


class _Route:
    """What the metrics read of a route (its template) for requests answered before the
    router."""

    def __init__(self, path: str) -> None:
        self.path = path


_AVOID_ROUTE = _Route("/avoid")
_BATCH_ROUTE = _Route("/avoid/batch")
_HEALTH_ROUTE = _Route("/healthz")


class Shortcuts:
    """ASGI middleware, innermost: ``GET /healthz`` answered without the router. Matching
    the path against every route and solving the route's dependencies costs more than
    the answer (liveness probes should cost what a bare route does). The metrics, the
    Server-Timing header and the body limit (outside) still apply; the route itself stays
    for the OpenAPI document and answers the same body (routes.health_body)."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http" and scope["path"] == "/healthz" and scope["method"] == "GET":
            scope["route"] = _HEALTH_ROUTE
            await _send_raw(send, 200, health_body(scope["app"].state.store))
            return
        await self.app(scope, receive, send)


def _is_json(scope: Any) -> bool:
    """Whether a request declares a JSON body (or none): others go to the router."""
    for name, value in scope.get("headers", ()):
        if name == b"content-type":
            return bytes(value).split(b";")[0].strip().lower() == b"application/json"
    return True


def _stop_shape(raw: bytes, default_method: str) -> tuple[int, str]:
    """A request's dimension (3 when its agent position has 3 components, else 2) and
    method (the default when it names none), for a stop answer only."""
    try:
        data = json.loads(raw)
    except ValueError:
        return 2, default_method
    try:
        dim = 3 if len(data["agent"]["position"]) == 3 else 2
    except (KeyError, TypeError):
        dim = 2
    try:
        method = data["options"]["method"]
    except (KeyError, TypeError):
        method = default_method
    return dim, method if method in get_args(Method) else default_method


class TokenGate:
    """ASGI middleware: with a token set, every path but ``OPEN_PATHS`` and the console's
    static files under ``OPEN_PREFIXES`` (the API, the
    OpenAPI document, /docs and its assets) needs ``Authorization: Bearer <token>``."""

    def __init__(self, app: Any, token: str | None) -> None:
        self.app = app
        self.token = token.encode() if token else None

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        path = scope.get("path", "")
        if (
            self.token is None
            or scope["type"] != "http"
            or path in OPEN_PATHS
            or path.startswith(OPEN_PREFIXES)
        ):
            await self.app(scope, receive, send)
            return
        value = b""
        for name, header in scope.get("headers", ()):
            if name == b"authorization":
                value = header
        scheme, _, given = value.partition(b" ")
        if scheme.lower() != b"bearer" or not secrets.compare_digest(given, self.token):
            await _send_json(send, 401, {"detail": "authorization: bearer token required"},
                             [(b"www-authenticate", b"Bearer")])  # fmt: skip
            return
        await self.app(scope, receive, send)


async def _send_json(
    send: Any, status: int, body: dict[str, Any], extra: list[tuple[bytes, bytes]] | None = None
) -> None:
    await _send_raw(send, status, orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY), extra)


async def _send_raw(
    send: Any, status: int, data: bytes, extra: list[tuple[bytes, bytes]] | None = None
) -> None:
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode())]
    await send(
        {"type": "http.response.start", "status": status, "headers": headers + (extra or [])}
    )
    await send({"type": "http.response.body", "body": data})


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": format_errors(exc.errors())})

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400:
            # Starlette's "error parsing the body" (e.g. not UTF-8): an invalid body.
            return JSONResponse(status_code=422, content={"detail": f"body: {exc.detail}"})
        return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail},
                            headers=getattr(exc, "headers", None))  # fmt: skip

    @app.exception_handler(BadRequest)
    async def _bad(_: Request, exc: BadRequest) -> JSONResponse:
        return JSONResponse(status_code=exc.status_code, content={"detail": str(exc)})

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        # Never a traceback to the client; this is a defect and is logged as one.
        log.exception("unhandled error on %s", request.url.path)
        return JSONResponse(status_code=500, content={"detail": "internal error (logged)"})


def _offline_docs(app: FastAPI) -> None:
    """Swagger UI at /docs from the swagger-ui-bundle package (no CDN: works offline)."""
    import swagger_ui_bundle
    from fastapi.openapi.docs import get_swagger_ui_html
    from fastapi.staticfiles import StaticFiles

    app.mount("/docs/assets", StaticFiles(directory=swagger_ui_bundle.swagger_ui_path), "docs")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> Any:
        return get_swagger_ui_html(openapi_url="/openapi.json", title="swarmvo API",
                                   swagger_js_url="/docs/assets/swagger-ui-bundle.js",
                                   swagger_css_url="/docs/assets/swagger-ui.css",
                                   swagger_favicon_url="/docs/assets/favicon-32x32.png")  # fmt: skip


def create_app(settings: Settings | None = None) -> FastAPI:
    cfg = settings or Settings()
    store = JobStore(cfg.data_dir)
    runner = JobRunner(store, cfg.workers, cfg.dask, cfg.max_running_jobs, cfg.record_agent_steps)
    pool = SelectionPool(cfg.solver_threads, cfg.solver_processes)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        warmup()  # load the compiled kernels before the first request
        runner.start()
        try:
            yield
        finally:
            runner.stop()
            pool.shutdown()

    app = FastAPI(
        title="swarmvo",
        version=__version__,
        description="Collision-avoidance velocity selection for drone swarms.",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        # The service's own metrics are Prometheus (/metrics); FastAPI's OpenTelemetry
        # hooks only when asked for (their per-request check is not free).
        telemetry=None if cfg.otel else {"tracing": False, "metrics": False, "logs": False},
    )
    app.state.settings = cfg
    app.state.store = store
    app.state.runner = runner
    app.state.pool = pool
    app.state.metrics = Metrics(store.counts)
    app.add_middleware(Shortcuts)
    app.add_middleware(HeavyGate, slots=cfg.solver_processes, threshold=cfg.inline_bytes,
                       settings=cfg)  # fmt: skip
    app.add_middleware(BodyLimit, limit=cfg.max_body_bytes, timeout_s=cfg.body_timeout_s)
    app.add_middleware(TokenGate, token=cfg.token)
    app.add_middleware(RequestMetrics, metrics=app.state.metrics)
    _install_error_handlers(app)
    _offline_docs(app)
    app.include_router(avoid_router)
    app.include_router(columns_router)
    app.include_router(jobs_router)
    app.include_router(system_router)
    install_console(app)
    return app
