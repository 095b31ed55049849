"""The /avoid answer's one-call path (request models straight to the compiled selection,
app.avoid._answer_builtin) against the general path (value objects, select_velocity):
the same answer for every request, including the ones the one-call path hands over."""

import json

import numpy as np
import pytest

import app.avoid as A
from app.avoid import answer, prepare_json

LIMITS = (1000, 2e7, "orca", "auto")


def _request(rng: np.random.Generator, dim: int, extra: dict) -> bytes:
    def vec(lo: float, hi: float) -> list[float]:
        return rng.uniform(lo, hi, dim).tolist()

    nbs = []
    for k in range(int(rng.integers(0, 12))):
        nb: dict = {"position": vec(-8, 8), "radius": float(rng.uniform(0.2, 1.0))}
        if k % 3:
            nb["velocity"] = vec(-1.5, 1.5)
        if k % 4 == 1:
            nb["cooperative"] = False
        if k % 5 == 2:
            nb["responsibility"] = float(rng.uniform(0.1, 1.0))
        if k % 6 == 3:
            nb["max_speed"] = 3.0
        if k % 7 == 4:
            nb["priority"] = 2.0
        nbs.append(nb)
    obs = [{"position": vec(-8, 8), "radius": float(rng.uniform(0.3, 1.5))}
           for _ in range(int(rng.integers(0, 3)))]  # fmt: skip
    body = {
        "agent": {"position": vec(-1, 1), "velocity": vec(-1, 1),
                  "preferred_velocity": vec(-1.5, 1.5), "radius": 0.5, "max_speed": 2.0},
        "neighbors": nbs,
        "obstacles": obs,
        **extra,
    }  # fmt: skip
    return json.dumps(body).encode()


def _general(req):
    saved = A._answer_builtin
    A._answer_builtin = lambda r: None  # type: ignore[assignment]
    try:
        return answer(req)
    finally:
        A._answer_builtin = saved


OPTIONS = [
    {},
    {"options": {"method": "vo"}},
    {"options": {"method": "rvo", "max_acceleration": 6.0}},
    {"options": {"solver": "exact", "fallback": ["grid", "relaxed"], "safety_margin": 0.1}},
    {"options": {"time_horizon": 2.0, "weights": None}},
    {"options": {"solver": "grid"}},  # handed over: grid-first
    {"options": {"method": "report"}},  # handed over: the report's method
]


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("extra", OPTIONS)
def test_one_call_answer_equals_the_general_answer(dim, extra):
    rng = np.random.default_rng(dim * 100 + len(json.dumps(extra)))
    for _ in range(25):
        code, err, req, _work = prepare_json(_request(rng, dim, extra), *LIMITS)
        assert code == 0 and req is not None, err
        quick = answer(req)
        general = _general(req)
        quick.pop("solve_time_us")
        general.pop("solve_time_us")
        assert quick == general


def test_requests_the_one_call_path_does_not_take_are_handed_over():
    rng = np.random.default_rng(5)
    for extra in ({"options": {"solver": "grid"}}, {"options": {"method": "report"}}):
        _, _, req, _ = prepare_json(_request(rng, 2, extra), *LIMITS)
        assert A._answer_builtin(req) is None
    turn = json.loads(_request(rng, 2, {}))
    turn["agent"]["max_turn_rate"] = 1.0
    _, _, req, _ = prepare_json(json.dumps(turn).encode(), *LIMITS)
    assert A._answer_builtin(req) is None
    wall = json.loads(_request(rng, 2, {}))
    wall["obstacles"] = [{"type": "polygon", "vertices": [[3, -1], [4, -1], [4, 1], [3, 1]]}]
    _, _, req, _ = prepare_json(json.dumps(wall).encode(), *LIMITS)
    assert A._answer_builtin(req) is None
    _, _, req, _ = prepare_json(_request(rng, 2, {}), *LIMITS)
    assert A._answer_builtin(req) is not None
