"""Work is bounded before it starts, and bad input is a 4xx naming the field (issue 10)."""

import json
import time

import pytest
from fastapi.testclient import TestClient

from app.service import routes
from app.service.main import create_app
from app.service.settings import Settings
from solver.sim.generators import generate

REQ = {
    "agent": {"position": [0, 0], "velocity": [1, 0], "preferred_velocity": [1, 0],
              "radius": 0.5, "max_speed": 2},
    "neighbors": [{"position": [5, 0], "velocity": [-1, 0], "radius": 0.5}],
}  # fmt: skip


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with TestClient(create_app(Settings(data_dir=tmp_path_factory.mktemp("d"), workers=1))) as c:
        yield c


def req3d(neighbors: int, **options):
    return {
        "agent": {"position": [0, 0, 10], "velocity": [1, 0, 0],
                  "preferred_velocity": [1, 0, 0], "radius": 0.5, "max_speed": 2},
        "neighbors": [{"position": [2 + 0.01 * i, 1, 10], "velocity": [-1, 0, 0], "radius": 0.5}
                      for i in range(neighbors)],
        "options": options,
    }  # fmt: skip


def test_dense_3d_request_with_the_finest_grid_is_refused_before_work(client, monkeypatch):
    # Refused before any selection starts, inline or in a worker (it would cost 0.93 s of CPU):
    # both paths are replaced by spies for the refused request.
    started: list[str] = []

    async def pool_run(*args, **kwargs):
        started.append("pool")

    with monkeypatch.context() as m:
        m.setattr(routes, "answer", lambda req: started.append("inline"))
        m.setattr(client.app.state.pool, "run", pool_run)
        r = client.post("/avoid", json=req3d(1000, grid_rings=64, grid_directions=2048))
    assert r.status_code == 413, r.text
    assert "options.grid_rings x options.grid_directions" in r.json()["detail"]
    assert started == []
    # The same neighbours at the default grid are answered.
    assert client.post("/avoid", json=req3d(1000)).status_code == 200


def test_report_method_lattice_is_bounded(client):
    req = dict(REQ, agent=dict(REQ["agent"], max_speed=1000.0),
               options={"method": "report", "report_grid_step": 0.01})  # fmt: skip
    r = client.post("/avoid", json=req)
    assert r.status_code == 413 and "options.report_grid_step" in r.json()["detail"]


def test_batch_work_is_bounded(tmp_path):
    cfg = Settings(data_dir=tmp_path, max_batch_work=1e6)
    agents = [{"id": i, "position": [3.0 * i, 0], "preferred_velocity": [1, 0], "radius": 0.5,
               "max_speed": 2} for i in range(200)]  # fmt: skip
    with TestClient(create_app(cfg)) as c:
        r = c.post("/avoid/batch", json={"agents": agents,
                                         "options": {"grid_rings": 64, "max_neighbors": 50}})  # fmt: skip
        assert r.status_code == 413 and "options.max_neighbors" in r.json()["detail"]
        assert c.post("/avoid/batch", json={"agents": agents[:20]}).status_code == 200


@pytest.mark.parametrize(
    "doc, field",
    [
        ({"generator": "sar-sweep", "params": {"width": 1e7, "height": 1e7, "lane_spacing": 0.01}},
         "waypoints"),
        ({"generator": "circle", "params": {"dt": 0}}, "params.dt"),
        ({"generator": "sar-sweep", "params": {"lane_spacing": 0}}, "params.lane_spacing"),
        ({"generator": "crossing", "params": {"speed": 0}}, "params.speed"),
        ({"generator": "circle", "params": {"agents": 2.5}}, "params.agents"),
        ({"generator": "circle", "params": {"agents": -5}}, "params.agents"),
        ({"generator": "circle", "params": {"agents": 0}}, "params.agents"),
        ({"generator": "circle", "params": {"radius": 0}}, "params.radius"),
        ({"generator": "circle", "params": {"agent_radius": -1}}, "params.agent_radius"),
        ({"generator": "circle", "params": {"agents": True}}, "params.agents"),
    ],
)  # fmt: skip
def test_generator_params_are_422_naming_the_param(client, doc, field):
    t0 = time.perf_counter()
    r = client.post("/scenarios/evaluate", json=doc)
    assert r.status_code == 422, r.text
    assert field in r.json()["detail"]
    assert time.perf_counter() - t0 < 2.0
    assert client.get("/healthz").status_code == 200


def test_generate_refuses_the_same_params():
    with pytest.raises(ValueError, match="waypoints"):
        generate("sar-sweep", {"width": 1e7, "height": 1e7, "lane_spacing": 0.01})
    with pytest.raises(ValueError, match="params.radius"):
        generate("circle", {"agents": 16, "radius": 0})
    doc = generate("sar-sweep", {"width": 1e4, "height": 1e4, "lane_spacing": 100})
    assert sum(len(a["waypoints"]) for a in doc["agents"]) <= 100_000


def test_count_is_refused_before_expansion(client):
    t0 = time.perf_counter()
    r = client.post("/scenarios/evaluate", json={"generator": "random-pair", "count": 200000})
    assert r.status_code == 413 and r.json()["detail"].startswith("runs:")
    assert time.perf_counter() - t0 < 2.0  # not 200,000 runs built first
    sweep = {"generator": "random-pair", "sweep": {"seed": list(range(1000)),
                                                   "params.extent": list(range(1, 1001))}}  # fmt: skip
    r = client.post("/scenarios/evaluate", json=sweep)
    assert r.status_code == 413 and "runs" in r.json()["detail"]


def test_job_work_is_a_setting(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, max_job_agent_steps=1e5))) as c:
        r = c.post("/scenarios/evaluate", json={"generator": "circle", "params": {"agents": 64}})
        assert r.status_code == 413 and "agent-steps" in r.json()["detail"]


@pytest.mark.parametrize("value", [True, "0.5", [0.5], None])
def test_numbers_are_strict(client, value):
    r = client.post("/avoid", json=dict(REQ, agent=dict(REQ["agent"], radius=value)))
    assert r.status_code == 422 and "agent.radius" in r.json()["detail"]


def test_strict_options_and_flags(client):
    r = client.post("/avoid", json=dict(REQ, options={"time_horizon": "5"}))
    assert r.status_code == 422 and "options.time_horizon" in r.json()["detail"]
    r = client.post("/avoid", json=dict(REQ, options={"grid_rings": 12.5}))
    assert r.status_code == 422 and "options.grid_rings" in r.json()["detail"]
    nb = dict(REQ["neighbors"][0], cooperative="yes")
    r = client.post("/avoid", json=dict(REQ, neighbors=[nb]))
    assert r.status_code == 422 and "neighbors.0.cooperative" in r.json()["detail"]
    # Integers are numbers.
    assert client.post("/avoid", json=dict(REQ, options={"time_horizon": 5})).status_code == 200


@pytest.mark.parametrize("option", [("altitude_min", 1.0), ("altitude_max", 50.0),
                                    ("max_vertical_speed", 1.0)])  # fmt: skip
def test_3d_only_options_in_2d_are_refused(client, option):
    name, value = option
    r = client.post("/avoid", json=dict(REQ, options={name: value}))
    assert r.status_code == 422 and f"options.{name}" in r.json()["detail"]
    agents = [dict(REQ["agent"], id="a")]
    r = client.post("/avoid/batch", json={"agents": agents, "options": {name: value}})
    assert r.status_code == 422 and f"options.{name}" in r.json()["detail"]
    r = client.post("/scenarios/evaluate", json={"generator": "circle", "avoidance": {name: value}})
    assert r.status_code == 422 and f"avoidance.{name}" in r.json()["detail"]
    # In 3D they are meaningful.
    assert client.post("/avoid", json=req3d(1, **{name: value})).status_code == 200


def test_nul_in_a_file_name_is_404_and_not_logged_raw(client, caplog):
    job = client.post("/scenarios/evaluate", json={"generator": "random-pair"}).json()
    for name in ("runs.jsonl%00.png", "%00", "a%0Ab.png", "%2E%2E.png", "..%2F..%2Fjobs.sqlite3"):
        r = client.get(f"/jobs/{job['id']}/files/{name}")
        assert r.status_code == 404, (name, r.text)
        assert "\x00" not in r.text
    assert "\x00" not in caplog.text


def test_chunked_body_over_the_limit_is_413(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path))) as c:

        def chunks():
            piece = b" " * 100_000
            for _ in range(29):  # 2.9 MB, no content-length
                yield piece

        r = c.post("/avoid", content=chunks(), headers={"content-type": "application/json"})
        assert r.status_code == 413 and "body" in r.json()["detail"]


def test_unreachable_speed_is_said(client):
    req = dict(REQ, agent=dict(REQ["agent"], velocity=[100, 0]),
               options={"max_acceleration": 10.0})  # fmt: skip
    out = client.post("/avoid", json=req).json()
    speed = (out["velocity"][0] ** 2 + out["velocity"][1] ** 2) ** 0.5
    assert speed > 2.0  # the acceleration limit keeps it over max_speed for this step...
    assert "speed_limit_unreachable" in out["diagnostics"]  # ...and the answer says so


def test_job_times_are_iso_utc(client):
    job = client.post("/scenarios/evaluate", json={"generator": "random-pair"}).json()
    out = client.get(f"/jobs/{job['id']}").json()
    assert out["created"].endswith("Z") and "T" in out["created"]
    json.dumps(out)


def test_docs_are_served_offline_and_behind_the_token(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path))) as c:
        page = c.get("/docs")
        assert page.status_code == 200 and "cdn" not in page.text.lower()
        assert "/docs/assets/swagger-ui-bundle.js" in page.text
        js = c.get("/docs/assets/swagger-ui-bundle.js")
        assert js.status_code == 200 and len(js.content) > 100_000
    with TestClient(create_app(Settings(data_dir=tmp_path, token="t"))) as c:
        for path in ("/docs", "/docs/assets/swagger-ui.css", "/openapi.json"):
            assert c.get(path).status_code == 401, path
        assert c.get("/openapi.json", headers={"Authorization": "Bearer t"}).status_code == 200
        assert c.get("/healthz").status_code == 200


def test_large_bodies_answered_in_a_worker_process_like_small_ones(tmp_path):
    reqs = [req3d(300), req3d(300, grid_rings=64, grid_directions=2048),
            dict(REQ, agent=dict(REQ["agent"], radius=True)),
            dict(REQ, neighbors=REQ["neighbors"] * 1001)]  # fmt: skip
    answers = []
    for threshold in (10**9, 0):  # inline, then every body through the worker path
        cfg = Settings(data_dir=tmp_path, inline_bytes=threshold, solver_processes=1)
        with TestClient(create_app(cfg)) as c:
            out = [c.post("/avoid", json=r) for r in reqs]
            metrics = c.get("/metrics").text
            # An external backend is routed as usual (under its time budget).
            ext = c.post("/avoid", json=dict(REQ, options={"solver": "daqp"})).json()
            assert ext["solver"] in ("daqp", "exact")
        answers.append(out)
    for small, large in zip(*answers, strict=True):
        assert small.status_code == large.status_code, (small.text, large.text)
        a, b = small.json(), large.json()
        for body in (a, b):
            body.pop("solve_time_us", None)
        assert a == b
    assert [r.status_code for r in answers[1]] == [200, 413, 422, 413]
    assert 'swarmvo_requests_total{code="200",method="POST",route="/avoid"}' in metrics


def test_small_avoid_fast_path_inline_or_in_a_worker_by_its_work(client, monkeypatch):
    """A small /avoid is parsed from its raw JSON and answered inline when its work is at
    most inline_work, else in a worker process (the same answer either way)."""
    from app.avoid import answer, parse_request

    pool = client.app.state.pool
    calls: list[str] = []
    real_run = pool.run

    async def spy(kind, budget, fn, *args):
        calls.append(kind)
        return await real_run(kind, budget, fn, *args)

    monkeypatch.setattr(pool, "run", spy)
    cheap = client.post("/avoid", json=REQ)
    assert cheap.status_code == 200 and calls == []
    heavy_req = dict(REQ, options={"grid_rings": 64, "grid_directions": 2048})
    heavy = client.post("/avoid", content=json.dumps(heavy_req).encode(),
                        headers={"content-type": "application/json; charset=utf-8"})  # fmt: skip
    assert heavy.status_code == 200 and calls == ["process"]
    for r, body in ((cheap, REQ), (heavy, heavy_req)):
        direct = answer(parse_request(body))
        got = r.json()
        assert got["velocity"] == direct["velocity"] and got["status"] == direct["status"]
        assert set(got) == set(direct)


def test_neighbours_and_obstacles_are_bounded_together_everywhere(tmp_path):
    # 600 neighbours and 600 obstacles: each list under the default limit of 1000, both
    # together over it. The service, the console's /constraints and `swarmvo avoid` (as a
    # user types it) refuse it alike, before any validation or selection.
    import subprocess
    import sys

    from app.avoid import BadRequest, parse_request

    nb = REQ["neighbors"][0]
    body = dict(REQ, neighbors=[nb] * 600,
                obstacles=[{"position": [0, 9 + i], "radius": 0.5} for i in range(600)])  # fmt: skip
    detail = "neighbors: 1200 neighbours and obstacles exceed the limit of 1000"
    with pytest.raises(BadRequest) as exc:
        parse_request(body)
    assert exc.value.status_code == 413 and str(exc.value) == detail
    with TestClient(create_app(Settings(data_dir=tmp_path))) as c:
        for path in ("/avoid", "/console/constraints"):
            r = c.post(path, json=body)
            assert r.status_code == 413 and r.json()["detail"] == detail, (path, r.text)
    req = tmp_path / "req.json"
    req.write_text(json.dumps(body))
    out = subprocess.run([sys.executable, "-m", "app.cli", "avoid", str(req)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 1 and detail in out.stderr, (out.stdout, out.stderr)
    assert json.loads(out.stdout) == {"error": detail, "line": 1}
