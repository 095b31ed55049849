"""`swarmvo` as a user types it: input mistakes are one line on stderr with exit 2 (or 1
for a bad request among good ones), never an internal error or a traceback (issue 10)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
REQ = {"agent": {"position": [0, 0], "velocity": [1, 0], "preferred_velocity": [1, 0],
                 "radius": 0.5, "max_speed": 2}}  # fmt: skip


def swarmvo(*args: str, stdin: bytes | None = None, cwd: Path | None = None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("SWARMVO_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "app.cli", *args], input=stdin, cwd=cwd,
                          capture_output=True, timeout=300, env=env)  # fmt: skip


def one_line_error(p, code: int, *needles: str) -> str:
    err = p.stderr.decode()
    assert p.returncode == code, (p.returncode, err)
    assert "Traceback" not in err and "internal error" not in err, err
    lines = [x for x in err.splitlines() if x.startswith("swarmvo:")]
    assert len(lines) >= 1, err
    for n in needles:
        assert n in err, (n, err)
    return err


def test_version():
    p = swarmvo("--version")
    assert p.returncode == 0 and p.stdout.decode().startswith("swarmvo ")


def test_avoid_dash_reads_stdin():
    p = swarmvo("avoid", "-", stdin=json.dumps(REQ).encode())
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["status"] == "optimal"


def test_avoid_binary_file(tmp_path):
    f = tmp_path / "photo.png"
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    one_line_error(swarmvo("avoid", str(f)), 2, "photo.png", "UTF-8")


def test_bad_jsonl_line_is_not_doubled(tmp_path):
    f = tmp_path / "reqs.jsonl"
    f.write_text("\n".join([json.dumps(REQ), json.dumps(REQ), "{nope", json.dumps(REQ)]) + "\n")
    p = swarmvo("avoid", str(f))
    err = one_line_error(p, 1, "line 3: not JSON")
    assert "line 3: line 3" not in err and "line 3: line 3" not in p.stdout.decode()
    assert len(p.stdout.decode().splitlines()) == 4


def test_run_with_out_an_existing_file(tmp_path):
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps({"generator": "random-pair"}))
    target = tmp_path / "taken"
    target.write_text("mine")
    one_line_error(swarmvo("run", str(scenario), "--out", str(target)), 2, "--out")
    assert target.read_text() == "mine"


def test_run_binary_scenario(tmp_path):
    f = tmp_path / "s.json"
    f.write_bytes(bytes(range(256)))
    one_line_error(swarmvo("run", str(f), "--out", str(tmp_path / "o")), 2, "UTF-8")


@pytest.mark.parametrize("param, field", [
    ("agents=-5", "params.agents"), ("agents=0", "params.agents"), ("agents=2.5", "params.agents"),
    ("radius=0", "params.radius"), ("agent_radius=-1", "params.agent_radius"),
    ("dt=0", "params.dt"), ("agents=true", "params.agents"), ("nope=1", "params.nope"),
])  # fmt: skip
def test_generate_refuses_invalid_params(tmp_path, param, field):
    out = tmp_path / "g.json"
    one_line_error(swarmvo("generate", "circle", "-p", param, "--out", str(out)), 2, field)
    assert not out.exists()


def test_generate_refuses_an_unbounded_sweep(tmp_path):
    p = swarmvo("generate", "sar-sweep", "-p", "width=1e7", "-p", "height=1e7",
                "-p", "lane_spacing=0.01")  # fmt: skip
    one_line_error(p, 2, "waypoints")
    assert p.stdout == b""


def test_reproduce_report_keeps_the_committed_doc(tmp_path):
    doc = tmp_path / "report.md"
    doc.write_text("the committed table")
    p = swarmvo(
        "reproduce-report", "--pairs", "10", "--doc", str(doc), "--out", str(tmp_path / "o")
    )
    one_line_error(p, 2, "--force")
    assert doc.read_text() == "the committed table"


def test_serve_refuses_bad_settings():
    env_port = dict(os.environ, SWARMVO_PORT="99999", PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "app.cli", "serve"], env=env_port,
                       capture_output=True, timeout=120)  # fmt: skip
    one_line_error(p, 2, "port")
    p = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--workers", "0"],
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True,
                       timeout=120)  # fmt: skip
    one_line_error(p, 2, "http_workers")


def test_make_serve_passes_host_and_port_only_when_given():
    make = ["make", "-n", "-s", "serve", "VENV=/nonexistent"]
    p = subprocess.run(make, cwd=ROOT, capture_output=True, text=True,
                       env=dict(os.environ, HOST="shellhost", PORT="1"))  # fmt: skip
    line = p.stdout.strip().splitlines()[-1]
    assert line.split()[-1] == "serve", line  # the environment's SWARMVO_* then apply
    p = subprocess.run([*make, "HOST=0.0.0.0", "PORT=9000"], cwd=ROOT, capture_output=True,
                       text=True)  # fmt: skip
    assert "--host 0.0.0.0 --port 9000" in p.stdout


def test_run_resume_writes_the_plots(tmp_path):
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps({"generator": "random-pair", "count": 2}))
    out = tmp_path / "o"
    assert swarmvo("run", str(scenario), "--out", str(out), "--workers", "1").returncode == 0
    for png in out.glob("*.png"):
        png.unlink()
    p = swarmvo("run", str(scenario), "--out", str(out), "--resume", "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert (out / "trajectories.png").exists() and (out / "separation.png").exists()
    assert len((out / "runs.jsonl").read_text().splitlines()) == 2  # nothing ran twice
