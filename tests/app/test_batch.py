"""swarmvo run: expansion, validation, persistence, resume, workers and Dask."""

import json

import pytest
from typer.testing import CliRunner

from app.cli import app
from app.scenarios.evaluate import evaluate, read_records
from app.scenarios.format import ScenarioError, expand

SMALL = {
    "generator": "circle",
    "params": {"agents": 4, "radius": 6.0},
    "avoidance": {"time_horizon": 3.0, "fallback": ["relaxed"]},
}

TIMING = ("wall_s", "step_time_ms", "step_time_ms_p50", "step_time_ms_p99", "agent_step_us")


def strip(records):
    return sorted(
        ({k: v for k, v in r.items() if k not in TIMING} for r in records), key=lambda r: r["id"]
    )


def write(tmp_path, doc, name="sc.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def test_expand_cases_sweeps_and_counts():
    doc = {
        "avoidance": {"time_horizon": 4.0},
        "cases": [
            dict(SMALL, sweep={"params.agents": [2, 3], "avoidance.method": ["vo", "orca"]}),
            {"generator": "random-pair", "count": 5, "seed": 9},
        ],
    }
    runs = expand(doc)
    assert len(runs) == 4 + 5
    ids = [r[0] for r in runs]
    assert len(set(ids)) == len(ids)
    first = runs[0][2]
    # Case keys override the top level; nested dicts merge key by key.
    assert first["avoidance"]["time_horizon"] == 3.0 and first["avoidance"]["method"] == "vo"
    assert len(first["agents"]) == 2
    seeds = {r[2]["seed"] for r in runs[4:]}
    assert len(seeds) == 5  # Monte-Carlo repetitions get distinct derived seeds
    assert expand(doc)[5][2] == runs[5][2]  # and the same ones every time
    swept = expand(
        {"generator": "random-pair", "count": 3, "sweep": {"avoidance.method": ["vo", "orca"]}}
    )
    # Common random numbers: every sweep point sees the same samples.
    assert [r[2]["agents"] for r in swept[:3]] == [r[2]["agents"] for r in swept[3:]]


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        ({"dimension": 4, "agents": []}, "dimension"),
        (
            {
                "dimension": 2,
                "agents": [
                    {"id": 1, "position": [0, 0], "goal": [1, 1, 1], "radius": 1, "max_speed": 1}
                ],
            },
            "agents.0.goal",
        ),
        (
            {
                "dimension": 2,
                "agents": [
                    {"id": 1, "position": [0, 0], "goal": [1, 1], "radius": -1, "max_speed": 1}
                ],
            },
            "agents.0.radius",
        ),
        (
            {
                "dimension": 2,
                "agents": [{"id": 1, "position": [0, 0], "radius": 1, "max_speed": 1}],
            },
            "agents.0",
        ),
        ({"generator": "circle", "params": {"agentz": 3}}, "params.agentz"),
        ({"generator": "circle", "avoidance": {"method": "magic"}}, "avoidance.method"),
        ({"generator": "circle", "avoidance": {"solver": "magic"}}, "avoidance.solver"),
        ({"cases": [SMALL, dict(SMALL, dt=-1)]}, "cases.1.dt"),
        ({"generator": "circle", "sweep": {"params.agents": []}}, "sweep"),
        ({"generator": "circle", "count": 0}, "count"),
        ([1, 2], "file"),
    ],
)
def test_bad_files_name_the_field(doc, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        expand(doc)


def test_nothing_runs_on_a_half_valid_file(tmp_path):
    src = write(tmp_path, {"cases": [SMALL, dict(SMALL, max_steps=0)]})
    with pytest.raises(ScenarioError, match="cases.1.max_steps"):
        evaluate(src, tmp_path / "out", plots=False)
    assert not (tmp_path / "out" / "runs.jsonl").exists()


def test_outputs_and_resume_after_interrupt(tmp_path):
    src = write(tmp_path, dict(SMALL, sweep={"params.agents": [2, 3, 4]}))
    out = tmp_path / "out"
    full = evaluate(src, out, workers=1)
    assert full["runs"] == 3 and full["complete"] and full["success_rate"] == 1.0
    for name in ("summary.json", "runs.jsonl", "run.json", "trajectories.png", "separation.png",
                 "sweep_success.png", "sweep_step_time.png"):  # fmt: skip
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    for key in ("runs", "agents", "success_rate", "collisions", "initial_overlaps", "min_separation_ratio",
                "all_reached_rate", "makespan_s", "mean_path_ratio", "step_time_ms", "agent_step_us",
                "status_counts"):  # fmt: skip
        assert key in summary
    assert len(summary["groups"]) == 3
    records = read_records(out / "runs.jsonl")
    # Simulate an interrupt after the first run, mid-way through writing the second.
    lines = (out / "runs.jsonl").read_text().splitlines()
    (out / "runs.jsonl").write_text(lines[0] + "\n" + lines[1][:20])
    with pytest.raises(ScenarioError, match="--resume"):
        evaluate(src, out, workers=1)
    again = evaluate(src, out, workers=1, resume=True)
    assert again["runs"] == 3
    resumed = read_records(out / "runs.jsonl")
    assert len(resumed) == 3
    assert resumed[0] == records[0]  # the finished run was not redone
    assert strip(resumed) == strip(records)
    # A changed source is refused on resume.
    src.write_text(json.dumps(dict(SMALL, sweep={"params.agents": [2, 5]})))
    with pytest.raises(ScenarioError, match="changed"):
        evaluate(src, out, resume=True)


def test_worker_processes_match_in_process(tmp_path):
    src = write(tmp_path, dict(SMALL, sweep={"params.agents": [2, 3, 4, 5]}))
    one = evaluate(src, tmp_path / "a", workers=1, plots=False)
    two = evaluate(src, tmp_path / "b", workers=2, plots=False)
    assert strip(read_records(tmp_path / "a" / "runs.jsonl")) == strip(
        read_records(tmp_path / "b" / "runs.jsonl")
    )
    assert one["collisions"] == two["collisions"]
    # The summaries too, whatever order the workers finished in: every aggregate and the
    # groups in the runs' order.
    summary_timing = TIMING + ("workers", "complete")

    def same(s):
        return {k: v for k, v in s.items() if not any(t in k for t in summary_timing)}

    assert [g["labels"] for g in two["groups"]] == [{"params.agents": a} for a in (2, 3, 4, 5)]
    assert {k: v for k, v in same(one).items() if k != "groups"} == {
        k: v for k, v in same(two).items() if k != "groups"
    }


def test_a_summary_is_the_same_whatever_order_the_runs_finished_in(tmp_path):
    from app.scenarios.evaluate import summarise

    agents = list(range(2, 13))  # ids c0/s0 .. c0/s10: s10 sorts after s9, not after s1
    src = write(tmp_path, dict(SMALL, sweep={"params.agents": agents}))
    evaluate(src, tmp_path / "a", workers=1, plots=False)
    records = read_records(tmp_path / "a" / "runs.jsonl")
    ref = summarise(records, records)
    shuffled = records[::-1][4:] + records[::-1][:4]
    assert summarise(shuffled, records) == ref
    assert [g["labels"]["params.agents"] for g in ref["groups"]] == agents


def test_dask_cluster_matches_local_run(tmp_path):
    distributed = pytest.importorskip("distributed")
    src = write(tmp_path, dict(SMALL, sweep={"params.agents": [2, 3, 4]}))
    local = evaluate(src, tmp_path / "local", workers=1, plots=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:  # fmt: skip
        remote = evaluate(src, tmp_path / "dask", dask=cluster.scheduler_address, plots=False)
    assert strip(read_records(tmp_path / "local" / "runs.jsonl")) == strip(
        read_records(tmp_path / "dask" / "runs.jsonl")
    )
    assert remote["workers"].startswith("dask")
    assert remote["success_rate"] == local["success_rate"]


def test_unreachable_dask_scheduler_is_a_clear_error(tmp_path, monkeypatch):
    import app.scenarios.evaluate as ev

    monkeypatch.setattr(ev, "DASK_CONNECT_TIMEOUT_S", 1.0)  # the same error, sooner
    src = write(tmp_path, SMALL)
    with pytest.raises(ScenarioError, match="--dask"):
        evaluate(src, tmp_path / "x", dask="tcp://127.0.0.1:9", plots=False)


def test_cli_generate_and_run(tmp_path):
    runner = CliRunner()
    f = tmp_path / "c.json"
    r = runner.invoke(
        app, ["generate", "circle", "-p", "agents=3", "-p", "radius=5", "--out", str(f)]
    )
    assert r.exit_code == 0, r.output
    assert len(json.loads(f.read_text())["agents"]) == 3
    r = runner.invoke(
        app, ["run", str(f), "--out", str(tmp_path / "o"), "--workers", "1", "--no-plots"]
    )
    assert r.exit_code == 0, r.output
    assert "success" in r.stdout and (tmp_path / "o" / "summary.json").exists()
    r = runner.invoke(app, ["generate", "circle", "-p", "bad=1"])
    assert r.exit_code == 2 and "params.bad" in r.stderr
    bad = write(tmp_path, {"dimension": 2, "agents": "none"}, "bad.json")
    r = runner.invoke(app, ["run", str(bad), "--out", str(tmp_path / "b")])
    assert r.exit_code == 2 and "agents" in r.stderr and "Traceback" not in r.output
