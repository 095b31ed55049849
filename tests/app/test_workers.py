"""Several service workers on one data directory (``swarmvo serve --workers N``): one job
runner leads, so the running-jobs limit holds across workers; a job submitted through one
worker is listed, fetched and cancelled through another; metrics sum over workers."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.service.main import create_app
from app.service.settings import Settings
from tests.app.conftest import alive, wait_for
from tests.app.test_jobs import FINAL, ONE_LONG_RUN, job, state_in


@pytest.mark.slow
def test_two_apps_on_one_store_share_jobs_and_the_limit(tmp_path):
    cfg = Settings(data_dir=tmp_path, workers=1, max_running_jobs=1)
    with TestClient(create_app(cfg)) as a, TestClient(create_app(cfg)) as b:
        assert a.app.state.runner.leader and not b.app.state.runner.leader
        long_id = b.post("/scenarios/evaluate", json=ONE_LONG_RUN).json()["id"]
        small_id = b.post("/scenarios/evaluate", json={"generator": "random-pair"}).json()["id"]
        wait_for(lambda: state_in(a, long_id, ("running",)), 60)
        pid = wait_for(lambda: a.app.state.store.get(long_id).pid, 10)
        assert alive(pid)
        # One slot over both apps: the second job waits, as seen from either.
        assert job(a, small_id)["state"] == job(b, small_id)["state"] == "queued"
        assert {j["id"] for j in a.get("/jobs").json()} == {long_id, small_id}
        assert b.get("/jobs").json() == a.get("/jobs").json()
        # Cancelled through the app that does not run it.
        r = b.delete(f"/jobs/{long_id}")
        assert r.status_code == 200 and r.json()["state"] == "cancelled"
        wait_for(lambda: not alive(pid), 2.0, period=0.02)
        assert wait_for(lambda: state_in(b, small_id, FINAL), 60)["state"] == "done"
        assert job(a, long_id)["state"] == "cancelled"


def test_a_follower_takes_the_lead_when_the_leader_stops(tmp_path):
    cfg = Settings(data_dir=tmp_path, workers=1)
    first = create_app(cfg).state.runner
    second = create_app(cfg).state.runner
    first.start()
    second.start()
    try:
        assert first.leader and not second.leader
        first.stop()
        assert not first.leader
        assert wait_for(lambda: second.leader, 5.0)
    finally:
        first.stop()
        second.stop()


def _counter(text: str, name: str, **labels: str) -> float:
    total = 0.0
    for line in text.splitlines():
        if line.startswith(name + "{") and all(f'{k}="{v}"' in line for k, v in labels.items()):
            total += float(line.rsplit(" ", 1)[1])
    return total


AVOID = {"agent": {"position": [0, 0], "velocity": [1, 0], "preferred_velocity": [1, 0],
                   "radius": 0.5, "max_speed": 2},
         "neighbors": [{"position": [3, 0], "velocity": [-1, 0], "radius": 0.5}]}  # fmt: skip


@pytest.mark.slow
def test_live_service_with_two_workers(served):
    s = served(SWARMVO_HTTP_WORKERS="2", SWARMVO_MAX_RUNNING_JOBS="1", SWARMVO_WORKERS="1")
    # Every request on a fresh connection: the workers take turns accepting them.
    n = 40
    for _ in range(n):
        code, body = s.request("POST", "/avoid", AVOID)
        assert code == 200 and body["status"] == "optimal"
    for _ in range(6):  # whichever worker answers, the counts are the service's
        code, text = s.request("GET", "/metrics")
        assert code == 200
        text = text.decode()
        assert _counter(text, "swarmvo_requests_total", route="/avoid", code="200") == n
        assert _counter(text, "swarmvo_answers_total") == n
        assert re.search(r'swarmvo_request_seconds_count\{route="/avoid"\} 40\.0', text)
    code, acc = s.request("POST", "/scenarios/evaluate", ONE_LONG_RUN)
    assert code == 202
    long_id = acc["id"]
    small_id = s.request("POST", "/scenarios/evaluate", {"generator": "random-pair"})[1]["id"]
    wait_for(lambda: s.request("GET", f"/jobs/{long_id}")[1]["state"] == "running", 60)
    for _ in range(8):
        jobs = {j["id"]: j["state"] for j in s.request("GET", "/jobs")[1]}
        assert jobs == {long_id: "running", small_id: "queued"}  # the limit holds
    code, body = s.request("DELETE", f"/jobs/{long_id}")
    assert code == 200 and body["state"] == "cancelled"
    done = wait_for(lambda: s.request("GET", f"/jobs/{small_id}")[1]["state"] in FINAL, 60)
    assert done
    for _ in range(6):
        assert s.request("GET", f"/jobs/{long_id}")[1]["state"] == "cancelled"
        assert s.request("GET", f"/jobs/{small_id}")[1]["state"] == "done"
    code, text = s.request("GET", "/metrics")
    assert 'swarmvo_jobs{state="done"} 1.0' in text.decode()
    s.stop()
    log = s.proc.stderr.read().decode()  # type: ignore[union-attr]
    shared = re.search(r"metrics in (\S+)", log)
    assert shared and not Path(shared.group(1)).exists()  # the run's directory is removed
