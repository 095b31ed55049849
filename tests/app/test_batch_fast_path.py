"""POST /avoid/batch with a JSON body is answered before the router (HeavyGate, pydantic's
JSON parser, no response model): the same answers, statuses and error messages as the
route, which still takes what the gate does not."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.service.main import HeavyGate, create_app
from app.service.settings import Settings

TIMINGS = ("solve_time_us", "neighbor_us", "build_us")


def _agents(n: int, d: int = 2, seed: int = 3) -> list[dict]:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-8, 8, (n, d))
    pref = rng.normal(size=(n, d))
    return [{"id": i if i % 2 else f"a{i}", "position": pos[i].tolist(),
             "velocity": pref[i].tolist(), "preferred_velocity": pref[i].tolist(),
             "radius": 0.5, "max_speed": 2.0} for i in range(n)]  # fmt: skip


BODIES = [
    {"agents": _agents(40)},
    {"agents": _agents(12, 3), "options": {"time_horizon": 4.0, "method": "vo"}},
    {"agents": _agents(10), "obstacles": [{"position": [0.0, 9.0], "radius": 1.0}]},
    {"agents": _agents(5) + [dict(_agents(1)[0], id="a0")]},  # duplicate id
    {"agents": [dict(_agents(1)[0], position=[0, 0, 0])] + _agents(3)[1:]},  # dimensions
    {"agents": _agents(61)},  # over max_agents
    {"agents": []},
    {"agents": _agents(3), "options": {"solver": "nope"}},
    {"agents": _agents(3), "options": {"grid_rings": "x"}},
    {"agents": [dict(_agents(1)[0], radius=-1)]},
    {"agents": [dict(_agents(1)[0], min_speed=5.0)]},  # over max_speed
    {"agents": _agents(3), "extra": 1},
]


def _answers(client: TestClient, body: object, raw: bytes | None = None) -> tuple[int, dict]:
    data = raw if raw is not None else json.dumps(body).encode()
    r = client.post("/avoid/batch", content=data, headers={"content-type": "application/json"})
    out = r.json()
    for key in TIMINGS:
        out.pop(key, None)
    return r.status_code, out


@pytest.fixture
def both(tmp_path):
    cfg = Settings(data_dir=tmp_path, max_agents=60)
    fast = create_app(cfg)
    routed = create_app(cfg)
    routed.user_middleware = [m for m in routed.user_middleware if m.cls is not HeavyGate]
    with TestClient(fast) as a, TestClient(routed) as b:
        yield a, b


@pytest.mark.parametrize("k", range(len(BODIES)))
def test_fast_path_answers_as_the_route(both, k):
    fast, routed = both
    code, out = _answers(fast, BODIES[k])
    assert (code, out) == _answers(routed, BODIES[k])
    assert code < 500
    if code == 200:
        assert len(out["answers"]) == len(BODIES[k]["agents"])  # type: ignore[index]
    else:
        assert out["detail"]


def test_fast_path_invalid_json_and_metrics(both):
    fast, routed = both
    for client in both:  # not an object: both name the body (pydantic words it its way)
        code, out = _answers(client, [1, 2])
        assert code == 422 and out["detail"].startswith("body: Input should be")
    code, out = _answers(fast, None, raw=b'{"agents": [')
    assert code == 422 and out["detail"].startswith("body: not valid JSON")
    assert _answers(routed, None, raw=b'{"agents": [')[0] == 422
    fast.post("/avoid/batch", json=BODIES[0])
    text = fast.get("/metrics").text
    assert 'swarmvo_requests_total{code="200",method="POST",route="/avoid/batch"}' in text
    assert 'swarmvo_answers_total{status="optimal"}' in text
