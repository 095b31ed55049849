"""HTTP routes, one router per resource; handlers stay a few lines."""

from __future__ import annotations

import asyncio
import logging
import re
from pathlib import Path
from typing import Any

import orjson
from fastapi import APIRouter, Body, Request, Response
from fastapi.responses import FileResponse

from app import __version__
from app.avoid import (
    BadRequest,
    answer,
    answer_swarm,
    check_batch,
    check_count,
    check_work,
    stop_answer,
)
from app.scenarios.evaluate import utc_iso
from app.scenarios.format import ScenarioError
from app.schemas import (
    AvoidBatchRequest,
    AvoidBatchResponse,
    AvoidRequest,
    AvoidResponse,
    JobAccepted,
    JobOut,
)
from app.service.jobs import Job, JobStore, validate_submission
from solver.backends import registry

log = logging.getLogger(__name__)

ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "bearer token missing or wrong"},
    413: {"description": "body, neighbour or agent list too large"},
    422: {"description": "invalid input; the message names the field"},
}

avoid_router = APIRouter(tags=["avoid"])
jobs_router = APIRouter(tags=["jobs"])
system_router = APIRouter(tags=["system"])

#: Built-in backends: bounded by the work limits; the others also get the time budget.
_BUILTIN = ("auto", "exact", "grid")
#: Result files a job may have besides its PNG plots.
_FILES = ("runs.jsonl", "summary.json", "run.json")
_FILE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}")


def _defaults(options: Any, cfg: Any) -> Any:
    """The service's default method and solver where a request names none."""
    update = {}
    if "method" not in options.model_fields_set:
        update["method"] = cfg.default_method
    if "solver" not in options.model_fields_set:
        update["solver"] = cfg.default_solver
    return options.model_copy(update=update) if update else options


@avoid_router.post("/avoid", response_model=AvoidResponse, responses=ERRORS,
                   summary="A safe velocity for one agent")  # fmt: skip
async def avoid(req: AvoidRequest, request: Request) -> dict[str, Any]:
    cfg = request.app.state.settings
    req = req.model_copy(update={"options": _defaults(req.options, cfg)})
    check_count(len(req.neighbors) + len(req.obstacles), cfg.max_neighbors)
    work = check_work(req, cfg.max_avoid_work)
    builtin = req.options.solver in _BUILTIN
    pool = request.app.state.pool
    try:
        if builtin and work <= cfg.inline_work:
            out = answer(req)  # cheaper than any hop off the loop
        elif builtin:
            out = await pool.run("process", cfg.builtin_budget_ms, answer, req)
        else:
            out = await pool.run("thread", cfg.time_budget_ms, answer, req)
    except asyncio.TimeoutError:
        if builtin:
            log.warning("selection ran past %s ms; answering stop", cfg.builtin_budget_ms)
            out = stop_answer(len(req.agent.position), req.options.method,
                              f"time budget: no answer within {cfg.builtin_budget_ms} ms")  # fmt: skip
        else:
            # External backends may be slow: after the budget, the built-in solver answers.
            log.warning("solver %s ran past %s ms; answering with exact", req.options.solver,
                        cfg.time_budget_ms)  # fmt: skip
            fallback = req.model_copy(
                update={"options": req.options.model_copy(update={"solver": "exact"})}
            )
            try:
                out = await pool.run("process", cfg.builtin_budget_ms, answer, fallback)
            except asyncio.TimeoutError:
                out = stop_answer(len(req.agent.position), req.options.method,
                                  f"time budget: no answer within {cfg.builtin_budget_ms} ms")  # fmt: skip
            out["diagnostics"]["time_budget"] = (
                f"{req.options.solver} ran past {cfg.time_budget_ms} ms"
            )
    m = request.app.state.metrics
    m.child("answers", out["status"]).inc()
    m.solve.observe(out["solve_time_us"] / 1e6)
    return out


@avoid_router.post("/avoid/batch", response_model=AvoidBatchResponse,
                   responses={**ERRORS, 503: {"description": "no answer within the time budget"}},
                   summary="Safe velocities for a whole swarm; neighbours found server-side")  # fmt: skip
async def avoid_batch(req: AvoidBatchRequest, request: Request) -> Response:
    # A JSON body is answered before the router (app/service/main.py HeavyGate, with the
    # same checks and answer); this route takes the others and documents the API.
    cfg = request.app.state.settings
    opts, work = check_batch(req, cfg.max_agents, cfg.max_neighbors, cfg.max_batch_work,
                             cfg.default_method, cfg.default_solver)  # fmt: skip
    code, body, headers = await batch_answer(request.app.state, req, opts, work)
    return Response(orjson.dumps(body), status_code=code, headers=headers,
                    media_type="application/json")  # fmt: skip


async def batch_answer(
    state: Any, req: AvoidBatchRequest, opts: Any, work: float
) -> tuple[int, dict[str, Any], dict[str, str] | None]:
    """(status, body, headers) of a checked /avoid/batch: inline when small, else in a
    worker process under the time budget (503 past it); the answers are counted."""
    cfg = state.settings
    try:
        if len(req.agents) <= cfg.inline_agents and work <= cfg.max_batch_work / 20:
            body = answer_swarm(req, opts)  # about 5 ms for 1000 agents: not worth a hop
        else:
            body = await state.pool.run("process", cfg.builtin_budget_ms, answer_swarm, req, opts)
    except asyncio.TimeoutError:
        detail = f"busy: no answer within {cfg.builtin_budget_ms} ms"
        return 503, {"detail": detail}, {"Retry-After": "1"}
    except BadRequest as exc:
        return exc.status_code, {"detail": str(exc)}, None
    m = state.metrics
    for status, n in body["status_counts"].items():
        if n:
            m.child("answers", status).inc(n)
    # Built to the documented AvoidBatchResponse; re-validating 1000 answers would cost
    # more than the selection itself.
    return 200, body, None


def _job_out(store: JobStore, job: Job) -> dict[str, Any]:
    base = f"/jobs/{job.id}"
    out_dir = store.job_dir(job.id) / "out"
    files = {}
    if out_dir.exists():
        for p in sorted(out_dir.iterdir()):
            if p.name in _FILES or p.suffix == ".png":
                files[p.name] = f"{base}/files/{p.name}"
    iso = lambda t: None if t is None else utc_iso(t)  # noqa: E731
    return {
        "id": job.id, "state": job.state, "name": job.name, "created": iso(job.created),
        "started": iso(job.started), "finished": iso(job.finished),
        "progress": {"done": job.done, "total": job.total}, "summary": job.summary,
        "error": job.error, "links": {"self": base, "files": files},
    }  # fmt: skip


@jobs_router.post("/scenarios/evaluate", status_code=202, response_model=JobAccepted, responses=ERRORS,
                  summary="Evaluate a scenario file (the JSON of `swarmvo run`) as a job")  # fmt: skip
async def evaluate_scenario(
    request: Request,
    response: Response,
    doc: Any = Body(..., examples=[{"generator": "circle", "params": {"agents": 16}}]),  # noqa: B008
) -> dict[str, Any]:
    cfg = request.app.state.settings
    try:
        runs, name = await asyncio.to_thread(
            validate_submission, doc, cfg.max_job_runs, cfg.max_job_agent_steps
        )
    except ScenarioError as exc:
        code = 413 if str(exc).startswith("runs:") else 422
        raise BadRequest(str(exc), code) from None
    store: JobStore = request.app.state.store
    job = store.create(doc, runs, name)
    request.app.state.runner.submit()
    response.headers["Location"] = f"/jobs/{job.id}"
    return {"id": job.id, "state": job.state, "runs": runs, "url": f"/jobs/{job.id}"}


@jobs_router.get("/jobs", response_model=list[JobOut], responses=ERRORS, summary="Recent jobs")
async def list_jobs(request: Request) -> list[dict[str, Any]]:
    store: JobStore = request.app.state.store
    return [_job_out(store, j) for j in store.list()]


@jobs_router.get("/jobs/{job_id}", response_model=JobOut,
                 responses={**ERRORS, 404: {"description": "no such job"}},
                 summary="State, progress, summary and result files of a job")  # fmt: skip
async def get_job(job_id: str, request: Request) -> dict[str, Any]:
    store: JobStore = request.app.state.store
    job = store.get(job_id)
    if job is None:
        raise BadRequest(f"job_id: no job {job_id!r}", 404)
    return _job_out(store, job)


@jobs_router.delete("/jobs/{job_id}", response_model=JobOut,
                    responses={**ERRORS, 404: {"description": "no such job"}},
                    summary="Cancel a job (its workers stop; finished runs are kept)")  # fmt: skip
async def cancel_job(job_id: str, request: Request) -> dict[str, Any]:
    store: JobStore = request.app.state.store
    job = request.app.state.runner.cancel(job_id)
    if job is None:
        raise BadRequest(f"job_id: no job {job_id!r}", 404)
    return _job_out(store, job)


@jobs_router.post("/jobs/{job_id}/resume", response_model=JobOut,
                  responses={**ERRORS, 404: {"description": "no such job"},
                             409: {"description": "the job is not interrupted, cancelled or failed"}},
                  summary="Continue an interrupted, cancelled or failed job from its finished runs")  # fmt: skip
async def resume_job(job_id: str, request: Request) -> dict[str, Any]:
    store: JobStore = request.app.state.store
    try:
        job = request.app.state.runner.resume(job_id)
    except ValueError as exc:
        raise BadRequest(str(exc), 409) from None
    if job is None:
        raise BadRequest(f"job_id: no job {job_id!r}", 404)
    return _job_out(store, job)


@jobs_router.get("/jobs/{job_id}/files/{name}", responses={**ERRORS, 404: {"description": "no such file"}},
                 summary="A result file of a job (runs.jsonl, summary.json, plots)")  # fmt: skip
async def job_file(job_id: str, name: str, request: Request) -> FileResponse:
    store: JobStore = request.app.state.store
    if store.get(job_id) is None:
        raise BadRequest(f"job_id: no job {job_id!r}", 404)
    # Names are checked before they reach the file system (no NUL, no separators).
    if not _FILE_NAME.fullmatch(name) or (name not in _FILES and not name.endswith(".png")):
        raise BadRequest("name: not a result file of this job (runs.jsonl, summary.json, "
                         "run.json or a .png plot)", 404)  # fmt: skip
    path = (store.job_dir(job_id) / "out" / name).resolve()
    if path.parent != (store.job_dir(job_id) / "out").resolve() or not Path(path).is_file():
        raise BadRequest(f"name: {name!r} does not exist (yet)", 404)
    media = "image/png" if name.endswith(".png") else "application/json"
    return FileResponse(path, media_type=media)


@system_router.get("/solvers", responses=ERRORS, summary="Backends, availability and capabilities")
async def solvers() -> list[dict[str, Any]]:
    return registry.describe()


_HEALTH = orjson.dumps({"status": "ok", "version": __version__})


def health_body(store: JobStore) -> bytes:
    """GET /healthz's JSON (pre-serialised when all is well); answered by the route and,
    without the router, by app/service/main.py's ``Shortcuts``."""
    problem = store.problem
    if not problem:
        return _HEALTH
    return orjson.dumps({"status": "ok", "version": __version__, "warnings": [problem]})


@system_router.get("/healthz", summary="Liveness (and any problem found at start-up)",
                   response_class=Response,
                   responses={200: {"content": {"application/json": {"example": {
                       "status": "ok", "version": __version__}}}}})  # fmt: skip
async def healthz(request: Request) -> Response:
    return Response(health_body(request.app.state.store), media_type="application/json")


@system_router.get("/metrics", summary="Prometheus metrics", response_class=Response,
                   responses={200: {"content": {"text/plain": {}}}})  # fmt: skip
async def metrics(request: Request) -> Response:
    return Response(request.app.state.metrics.render(), media_type="text/plain; version=0.0.4")
