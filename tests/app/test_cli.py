"""The swarmvo command line."""

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from app.cli import app

REQ = {
    "agent": {
        "position": [0, 0, 5],
        "velocity": [1, 0, 0],
        "preferred_velocity": [1, 0, 0],
        "radius": 0.5,
        "max_speed": 2,
    },
    "neighbors": [{"position": [6, 0, 5], "velocity": [-1, 0, 0], "radius": 0.5}],
}
runner = CliRunner()


def test_avoid_one_pretty_printed_object():
    r = runner.invoke(app, ["avoid"], input=json.dumps(REQ, indent=2))
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["status"] == "optimal" and len(out["velocity"]) == 3


def test_avoid_json_lines_with_a_bad_line(tmp_path):
    bad = dict(REQ, agent=dict(REQ["agent"], radius=-2))
    f = tmp_path / "reqs.jsonl"
    f.write_text("\n".join(json.dumps(x) for x in (REQ, bad, REQ)) + "\n")
    r = runner.invoke(app, ["avoid", str(f)])
    assert r.exit_code == 1
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(lines) == 3
    assert lines[0]["status"] == "optimal" and lines[2]["status"] == "optimal"
    assert "agent.radius" in lines[1]["error"] and lines[1]["line"] == 2
    assert "agent.radius" in r.stderr


def test_avoid_errors_without_traceback(tmp_path):
    r = runner.invoke(app, ["avoid", str(tmp_path / "missing.json")])
    assert r.exit_code == 2 and "missing.json" in r.stderr
    r = runner.invoke(app, ["avoid"], input="{not json")
    assert r.exit_code == 1 and "not JSON" in r.stdout
    assert "Traceback" not in r.output


def test_solvers_json():
    r = runner.invoke(app, ["solvers", "--json"])
    assert r.exit_code == 0
    rows = json.loads(r.stdout)
    assert rows[0]["name"] == "exact" and rows[0]["available"]


def test_console_script_runs():
    p = subprocess.run(
        [sys.executable, "-m", "app.cli", "--help"], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 0 and "avoid" in p.stdout and "bench" in p.stdout


def test_unexpected_errors_are_one_line(monkeypatch, capsys):
    import pytest

    import app.cli as cli

    def boom(*a, **k):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(cli, "app", boom)
    monkeypatch.delenv("SWARMVO_DEBUG", raising=False)
    with pytest.raises(SystemExit) as e:
        cli.main()
    assert e.value.code == 1
    err = capsys.readouterr().err
    assert "internal error: RuntimeError: kaboom" in err and "Traceback" not in err


@pytest.mark.slow
def test_bench_swarm_compares_with_rvo2_the_way_a_user_types_it(tmp_path):
    pytest.importorskip("pyrvo")
    cmd = [sys.executable, "-m", "app.cli", "bench", "swarm", "--out", str(tmp_path),
           "--scenario", "circle-250", "--max-steps", "20", "--no-both-cores", "--no-extras"]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    res = json.loads((tmp_path / "swarm.json").read_text())
    (row,) = res["rows"]
    assert row["scenario"] == "circle-250" and row["swarmvo_steps"] == row["pyrvo_steps"] == 20
    assert row["ratio_cpu"] > 0 and set(row["swarmvo_phases_us"]) >= {"neighbors", "select"}
    assert "pyrvo" in (tmp_path / "swarm.md").read_text()
    bad = subprocess.run([*cmd[:5], "--scenario", "circle-7"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--scenario: unknown 'circle-7'" in bad.stderr
