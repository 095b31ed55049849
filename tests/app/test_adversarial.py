"""An adversarial pass over the service's fast paths (HeavyGate, BodyLimit, Shortcuts):
the same request answers the same whichever path it takes (declared length or chunked,
small or large), as the route answers it."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from app.service.main import create_app
from app.service.settings import Settings

AGENT = {"position": [0.0, 0.0], "velocity": [1.0, 0.0], "preferred_velocity": [1.0, 0.0],
         "radius": 0.5, "max_speed": 2.0}  # fmt: skip
AVOID = {"agent": AGENT, "neighbors": [{"position": [3.0, 0.0], "velocity": [-1.0, 0.0],
                                        "radius": 0.5}]}  # fmt: skip


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    cfg = Settings(data_dir=tmp_path_factory.mktemp("adv"), solver_processes=1)
    with TestClient(create_app(cfg)) as c:
        yield c


def _chunked(raw: bytes):
    """A body without a content-length (httpx sends a generator chunked)."""
    yield raw[:10]
    yield raw[10:]


@pytest.mark.parametrize("ctype", ["text/plain", "application/x-www-form-urlencoded"])
def test_a_chunked_body_of_another_type_is_refused_as_a_sized_one_is(client, ctype):
    raw = json.dumps(AVOID).encode()
    sized = client.post("/avoid", content=raw, headers={"content-type": ctype})
    chunked = client.post("/avoid", content=_chunked(raw), headers={"content-type": ctype})
    assert sized.status_code == 422, sized.text
    assert (chunked.status_code, chunked.json()) == (sized.status_code, sized.json())


TRIANGLE = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]  # counter-clockwise
SQUARE = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]


@pytest.mark.parametrize(
    "vertices",
    [TRIANGLE, SQUARE, [[0.3, -1.0], [0.3, 1.0]]],  # agent on a vertex, inside, on a segment
    ids=["on-a-vertex", "inside", "segment-through-the-agent"],
)
def test_an_agent_touching_a_polygon_is_not_answered_safe_for_the_horizon(client, vertices):
    """The agent (radius 0.5 at the origin) already overlaps the polygon: no answer is clear
    of it for the full horizon, so none may be optimal/grid with safe_horizon_s = tau
    (README "Statuses": shapes count in safe_horizon_s). RVO2's obstacle query, which the
    horizon check uses to skip far agents, takes only edges the agent is outside of."""
    body = {"agent": AGENT, "obstacles": [{"type": "polygon", "vertices": vertices}]}
    r = client.post("/avoid", json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["safe_horizon_s"] < 5.0, out
    assert out["status"] in ("relaxed", "stop"), out


@pytest.mark.parametrize("ctype", ["application/json", "application/merge-patch+json"])
@pytest.mark.parametrize("bad_id", [True, False, 1.0])
def test_batch_ids_are_strings_or_integers_not_booleans(client, ctype, bad_id):
    """JSON true/false are not numbers here (app/schemas.py): an id of true was taken as 1
    (and so matched an agent with id 1); on the fast path and the router alike."""
    body = {"agents": [dict(AGENT, id=bad_id), dict(AGENT, id=2, position=[3.0, 0.0])]}
    r = client.post("/avoid/batch", content=json.dumps(body), headers={"content-type": ctype})
    assert r.status_code == 422, r.text
    assert "agents.0.id" in r.json()["detail"]


def test_a_large_avoid_past_its_budget_answers_stop_in_the_requests_method(tmp_path):
    """A body over inline_bytes is answered in a worker process; past the budget the stop
    answer names the request's method (as the route's and the small path's do), not the
    service default."""
    cfg = Settings(data_dir=tmp_path, inline_bytes=0, solver_processes=1, builtin_budget_ms=1e-3)
    agent = dict(AGENT, position=[0.0, 0.0, 0.0], velocity=[1.0, 0.0, 0.0],
                 preferred_velocity=[1.0, 0.0, 0.0])  # fmt: skip
    body = {"agent": agent, "options": {"method": "vo"}}
    with TestClient(create_app(cfg)) as c:
        out = c.post("/avoid", json=body).json()
    assert out["status"] == "stop" and "time budget" in out["diagnostics"]["error"], out
    assert out["method"] == "vo" and out["velocity"] == [0.0, 0.0, 0.0]
