"""The FastAPI service: ``create_app()`` builds it from :class:`Settings`.

Routes are thin: validation in :mod:`app.schemas`, decisions in :mod:`app.avoid`,
errors mapped to HTTP in one place (:func:`_install_error_handlers`).
"""

from __future__ import annotations

import json
import logging
import secrets
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from solver.backends import registry
from solver.select import warmup

from . import __version__
from .avoid import BadRequest, answer
from .schemas import AvoidRequest, AvoidResponse
from .settings import Settings

log = logging.getLogger(__name__)


class BodyLimit:
    """ASGI middleware: 413 for a body over ``limit`` bytes (declared or streamed)."""

    def __init__(self, app: Any, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared > self.limit or declared < 0:
                    await _send_json(send, 413, {"detail": f"body: larger than {self.limit} bytes"})
                    return
        seen = 0
        too_big = False

        async def limited_receive() -> Any:
            nonlocal seen, too_big
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    too_big = True
                    raise _TooLarge()
            return message

        try:
            await self.app(scope, limited_receive, send)
        except _TooLarge:
            await _send_json(send, 413, {"detail": f"body: larger than {self.limit} bytes"})


class _TooLarge(Exception):
    pass


async def _send_json(send: Any, status: int, body: dict[str, Any]) -> None:
    data = json.dumps(body).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(data)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": data})


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        parts = []
        for err in exc.errors():
            loc = ".".join(str(x) for x in err.get("loc", ()) if x != "body") or "body"
            msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
            parts.append(f"{loc}: {msg}" if loc and not msg.startswith(loc) else msg)
        return JSONResponse(status_code=422, content={"detail": "; ".join(parts) or "invalid body"})

    @app.exception_handler(BadRequest)
    async def _bad(_: Request, exc: BadRequest) -> JSONResponse:
        return JSONResponse(status_code=exc.status_code, content={"detail": str(exc)})

    @app.exception_handler(ValidationError)
    async def _pyd(_: Request, exc: ValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(exc)})


def create_app(settings: Settings | None = None) -> FastAPI:
    cfg = settings or Settings()

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        warmup()  # load the compiled kernels before the first request
        yield

    app = FastAPI(
        title="swarmvo",
        version=__version__,
        description="Collision-avoidance velocity selection for drone swarms.",
        lifespan=lifespan,
    )
    app.state.settings = cfg
    app.add_middleware(BodyLimit, limit=cfg.max_body_bytes)
    _install_error_handlers(app)

    def require_token(request: Request) -> None:
        if not cfg.token:
            return
        header = request.headers.get("authorization", "")
        scheme, _, value = header.partition(" ")
        if scheme.lower() != "bearer" or not secrets.compare_digest(value, cfg.token):
            raise HTTPException(status_code=401, detail="authorization: bearer token required",
                                headers={"WWW-Authenticate": "Bearer"})  # fmt: skip

    auth = [Depends(require_token)]

    @app.post(
        "/avoid",
        response_model=AvoidResponse,
        dependencies=auth,
        summary="A safe velocity for one agent",
        responses={413: {"description": "body or neighbour list too large"},
                   422: {"description": "invalid input; the message names the field"}},
    )  # fmt: skip
    async def avoid(req: AvoidRequest) -> dict[str, Any]:
        if len(req.neighbors) + len(req.obstacles) > cfg.max_neighbors:
            raise BadRequest(
                f"neighbors: {len(req.neighbors) + len(req.obstacles)} neighbours and obstacles "
                f"exceed the limit of {cfg.max_neighbors}",
                status_code=413,
            )
        return answer(req)

    @app.get("/solvers", dependencies=auth, summary="Backends, availability and capabilities")
    async def solvers() -> list[dict[str, Any]]:
        return registry.describe()

    @app.get("/healthz", summary="Liveness")
    async def healthz() -> dict[str, str]:
        return {"status": "ok", "version": __version__}

    return app
