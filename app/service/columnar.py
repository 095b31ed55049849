"""``POST /avoid/columns``: a whole swarm as arrays per field, JSON or msgpack.

The columnar form of ``/avoid/batch`` for swarms of 10,000 and more: no object per
agent on the way in or out. The body holds one array per field (``positions`` (n, d),
``preferred_velocities`` (n, d), optional ``velocities`` (n, d), ``radii`` /
``max_speeds`` / ``priorities`` (n,) or one number for all, ``cooperative`` (n,)
booleans, ``obstacle_positions`` (O, d) with ``obstacle_radii`` (O,), ``options`` as for
``/avoid/batch``). Each array is nested lists (JSON or msgpack), or, in msgpack, the
raw bytes of little-endian float64 values in row-major order (then ``dimension`` says
d). The answer has ``velocities`` (n, d) and ``status`` (n,) names, plus the batch
timings; a msgpack request gets a msgpack answer with ``velocities`` as raw float64
bytes. Errors name the field (HTTP 422), too many agents or obstacles give 413.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
import orjson
from fastapi import APIRouter, Request, Response
from numpy.typing import NDArray
from pydantic import ValidationError

from app.avoid import BadRequest
from app.schemas import LIMIT, SwarmOptionsIn, format_validation_error, to_options
from app.service.routes import _defaults
from solver.backends import registry
from solver.select import select_velocities
from solver.types import STATUS_BY_CODE

MSGPACK_TYPES = ("application/msgpack", "application/x-msgpack", "application/vnd.msgpack")
_FIELDS = {"dimension", "positions", "velocities", "preferred_velocities", "radii", "max_speeds",
           "priorities", "cooperative", "obstacle_positions", "obstacle_radii", "options"}  # fmt: skip
_NAMES = np.array([s.value for s in STATUS_BY_CODE])

columns_router = APIRouter(tags=["avoid"])


def _matrix(doc: dict[str, Any], key: str, d: int | None, rows: int | None) -> NDArray[np.float64]:
    """Field ``key`` as a finite (rows, d) float array (d from the data when None)."""
    raw = doc[key]
    if isinstance(raw, bytes):
        if d is None:
            raise BadRequest(f"{key}: raw bytes need 'dimension' (2 or 3)")
        if len(raw) % (8 * d):
            raise BadRequest(f"{key}: {len(raw)} bytes are not whole {d}D float64 vectors")
        a = np.frombuffer(raw, dtype="<f8").reshape(-1, d)
    else:
        a = _numbers(raw, key, "an array of numbers")
    if a.ndim != 2 or a.shape[1] not in (2, 3) or (d is not None and a.shape[1] != d):
        want = f"(n, {d})" if d else "(n, 2) or (n, 3)"
        raise BadRequest(f"{key}: expected shape {want}, got {a.shape}")
    if rows is not None and a.shape[0] != rows:
        raise BadRequest(f"{key}: has {a.shape[0]} rows, positions has {rows}")
    _finite(a, key)
    return a


def _vector(
    doc: dict[str, Any], key: str, n: int, default: float | None, positive: bool
) -> NDArray[np.float64]:
    """Field ``key`` as (n,) floats: an array, one number for all, or the default."""
    raw = doc.get(key)
    if raw is None:
        if default is None:
            raise BadRequest(f"{key}: required")
        return np.full(n, default)
    if isinstance(raw, bytes):
        if len(raw) % 8:
            raise BadRequest(f"{key}: {len(raw)} bytes are not whole float64 values")
        a = np.frombuffer(raw, dtype="<f8")
    elif isinstance(raw, (int, float)) and not isinstance(raw, bool):
        a = np.full(n, float(raw))
    else:
        a = _numbers(raw, key, "a number or an array of numbers")
    if a.shape != (n,):
        raise BadRequest(f"{key}: expected {n} values, got shape {a.shape}")
    _finite(a, key)
    if positive and not np.all(a > 0):
        raise BadRequest(f"{key}: must be positive (index {int(np.argmin(a > 0))})")
    return a


def _numbers(raw: Any, key: str, what: str) -> NDArray[np.float64]:
    """Nested lists of numbers (not strings, booleans or ragged rows) as floats."""
    try:
        a = np.asarray(raw)
    except (TypeError, ValueError):
        raise BadRequest(f"{key}: expected {what} (rows of equal length)") from None
    if a.dtype.kind not in "iuf":
        raise BadRequest(f"{key}: expected {what}")
    return a.astype(np.float64, copy=False)


def _finite(a: NDArray[np.float64], key: str) -> None:
    ok = np.isfinite(a) & (np.abs(a) <= LIMIT)
    if not ok.all():
        bad = np.argwhere(~ok)[0]
        where = ".".join(str(int(x)) for x in bad)
        raise BadRequest(f"{key}.{where}: must be a finite number within ±{LIMIT:g}")


def parse_columns(doc: Any, max_agents: int, max_obstacles: int) -> dict[str, Any]:
    """The validated arrays and options of a columnar request (BadRequest naming the field)."""
    if not isinstance(doc, dict):
        raise BadRequest(
            "body: expected an object of arrays (positions, preferred_velocities, ...)"
        )
    unknown = sorted(str(k) for k in doc if k not in _FIELDS)
    if unknown:
        raise BadRequest(f"{unknown[0]}: unknown field")
    for key in ("positions", "preferred_velocities"):
        if key not in doc:
            raise BadRequest(f"{key}: required")
    d = doc.get("dimension")
    if d is not None and (isinstance(d, bool) or d not in (2, 3)):
        raise BadRequest("dimension: expected 2 or 3")
    # Bounded before any array is built: the row count of positions.
    raw = doc["positions"]
    count = (
        len(raw) // (8 * d)
        if isinstance(raw, bytes) and d
        else len(raw)
        if isinstance(raw, (list, bytes))
        else None
    )
    if count is not None and count > max_agents:
        raise BadRequest(f"positions: {count} agents exceed the limit of {max_agents}", 413)
    P = _matrix(doc, "positions", d, None)
    n, d = P.shape
    if n == 0:
        raise BadRequest("positions: at least one agent")
    VP = _matrix(doc, "preferred_velocities", d, n)
    V = _matrix(doc, "velocities", d, n) if doc.get("velocities") is not None else np.zeros_like(P)
    coop_raw = doc.get("cooperative")
    if coop_raw is None:
        coop = np.ones(n, dtype=bool)
    else:
        if not isinstance(coop_raw, list) or any(not isinstance(c, bool) for c in coop_raw):
            raise BadRequest("cooperative: expected an array of booleans")
        coop = np.asarray(coop_raw, dtype=bool)
        if coop.shape != (n,):
            raise BadRequest(f"cooperative: expected {n} values, got {coop.shape[0]}")
    out: dict[str, Any] = {
        "positions": P, "velocities": V, "preferred": VP,
        "radii": _vector(doc, "radii", n, None, True),
        "max_speeds": _vector(doc, "max_speeds", n, None, True),
        "priorities": _vector(doc, "priorities", n, 1.0, True), "cooperative": coop,
        "obstacles": None, "obstacle_radii": None,
    }  # fmt: skip
    if doc.get("obstacle_positions") is not None:
        raw = doc["obstacle_positions"]
        if isinstance(raw, list) and len(raw) > max_obstacles:
            raise BadRequest(
                f"obstacle_positions: {len(raw)} exceed the limit of {max_obstacles}", 413
            )
        OP = _matrix(doc, "obstacle_positions", d, None)
        if OP.shape[0] > max_obstacles:
            raise BadRequest(
                f"obstacle_positions: {OP.shape[0]} exceed the limit of {max_obstacles}", 413
            )
        if OP.shape[0]:
            out["obstacles"] = OP
            out["obstacle_radii"] = _vector(doc, "obstacle_radii", OP.shape[0], None, True)
    elif doc.get("obstacle_radii") is not None:
        raise BadRequest("obstacle_radii: given without obstacle_positions")
    try:
        opts_in = SwarmOptionsIn.model_validate(doc.get("options") or {})
    except ValidationError as exc:
        raise BadRequest("options." + format_validation_error(exc)) from None
    out["options_in"] = opts_in
    return out


def _decode(body: bytes, msgpack_body: bool) -> Any:
    try:
        if msgpack_body:
            return msgpack.unpackb(body, raw=False, strict_map_key=True)
        return orjson.loads(body)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        kind = "msgpack" if msgpack_body else "JSON"
        raise BadRequest(f"body: not valid {kind} ({exc})") from None


@columns_router.post(
    "/avoid/columns",
    summary="Safe velocities for a whole swarm, arrays per field (JSON or msgpack)",
    responses={
        401: {"description": "bearer token missing or wrong"},
        413: {"description": "body, agent or obstacle list too large"},
        422: {"description": "invalid input; the message names the field"},
    },
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {
                    "schema": {
                        "type": "object",
                        "example": {
                            "positions": [[0, 0], [4, 0]],
                            "preferred_velocities": [[1, 0], [-1, 0]],
                            "radii": 0.5,
                            "max_speeds": 2.0,
                        },
                    }
                },  # fmt: skip
                "application/msgpack": {"schema": {"type": "object"}},
            },
        }
    },
)
async def avoid_columns(request: Request) -> Response:
    cfg = request.app.state.settings
    ctype = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
    packed = ctype in MSGPACK_TYPES
    if not packed and ctype not in ("application/json", ""):
        raise BadRequest(f"content-type: {ctype!r} is neither JSON nor msgpack", 415)
    doc = _decode(await request.body(), packed)
    cols = parse_columns(doc, cfg.max_agents, cfg.max_neighbors)
    try:
        opts = to_options(_defaults(cols.pop("options_in"), cfg))
        backend = registry.resolve(opts.solver)
        res = select_velocities(
            cols["positions"], cols["velocities"], cols["preferred"], cols["radii"],
            cols["max_speeds"], priorities=cols["priorities"], cooperative=cols["cooperative"],
            obstacles=cols["obstacles"], obstacle_radii=cols["obstacle_radii"], options=opts,
        )  # fmt: skip
    except ValueError as exc:
        raise BadRequest(str(exc)) from None
    counts = res.status_counts()
    m = request.app.state.metrics
    for status, k in counts.items():
        if k:
            m.child("answers", status).inc(k)
    vel = res.velocities + 0.0  # + 0.0: no -0.0 in the answer
    body: dict[str, Any] = {
        "status": _NAMES[res.status].tolist(),
        "status_counts": counts,
        "solver": "grid" if backend is None else backend.name,
        "method": opts.method,
        "neighbor_us": res.neighbor_us,
        "build_us": res.build_us,
        "solve_us": res.solve_us,
    }
    if packed:
        body["dimension"] = int(vel.shape[1])
        body["velocities"] = np.ascontiguousarray(vel, dtype="<f8").tobytes()
        return Response(msgpack.packb(body), media_type="application/msgpack")
    body["velocities"] = vel
    return Response(orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY),
                    media_type="application/json")  # fmt: skip
