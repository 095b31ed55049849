"""Recorded trajectories replay exactly what the simulator did."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from app.cli import app
from app.scenarios.format import load as load_scenario
from app.scenarios.format import to_spec
from app.scenarios.trajectories import (
    TrajectoryError,
    TrajectoryRecorder,
    find_run,
    list_runs,
    load,
    run_key,
    size_bytes,
)
from solver.sim import simulate
from solver.types import STATUS_BY_CODE

runner = CliRunner()


def _scenario(tmp_path: Path, doc: dict) -> Path:
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps(doc))
    return path


def _direct(doc_path: Path, index: int = 0):
    run = load_scenario(doc_path)[index]
    spec = to_spec(run[2])
    # record_frames = max_steps keeps a float64 frame after every step (solver/sim/engine.py).
    return run, spec, simulate(spec, record_frames=spec.max_steps)


@pytest.mark.parametrize(
    "doc",
    [
        {"generator": "circle", "params": {"agents": 12}, "max_steps": 200},
        {"generator": "sphere", "params": {"agents": 10}, "max_steps": 150},
        {
            "generator": "circle",
            "params": {"agents": 6},
            "max_steps": 120,
            "dynamics": {"right_hand_bias": 0.2, "perturbation": 0.001},
        },
    ],  # fmt: skip
)
def test_run_with_trajectories_replays_the_direct_simulation(tmp_path, doc):
    src = _scenario(tmp_path, doc)
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", str(src), "--out", str(out), "--trajectories", "--no-plots"])
    assert res.exit_code == 0, res.output
    _, spec, direct = _direct(src)
    traj = load(find_run(out, None))
    assert traj.header["steps"] == direct.steps
    assert traj.positions.shape == (direct.steps + 1, spec.n, spec.dim)
    # Every step: the stored float32 positions are the simulator's, rounded once.
    assert np.array_equal(traj.positions, direct.trajectory.astype(np.float32))
    # The velocity of frame k+1 is the one flown from frame k to k+1.
    moved = (direct.trajectory[1:] - direct.trajectory[:-1]) / spec.dt
    assert np.allclose(traj.velocities[1:], moved, atol=1e-4)
    assert np.array_equal(traj.velocities[0], spec.velocities.astype(np.float32))
    # The statuses add up to the simulator's per-status counts.
    coop = np.asarray(traj.status)[:, spec.cooperative]
    counts = {s.value: int((coop == c).sum()) for c, s in enumerate(STATUS_BY_CODE)}
    assert counts == direct.status_counts
    # The file sizes are the documented ones.
    d = find_run(out, None)
    total = sum(p.stat().st_size for p in d.iterdir() if p.name != "header.json")
    assert total == size_bytes(spec.n, direct.steps, spec.dim) == traj.header["bytes"]


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    n=st.integers(2, 9),
    seed=st.integers(0, 10_000),
    dim=st.sampled_from([2, 3]),
)
def test_recorder_keeps_every_step_of_random_scenes(tmp_path_factory, n, seed, dim):
    gen = "circle" if dim == 2 else "sphere"
    tmp = tmp_path_factory.mktemp("rec")
    src = _scenario(tmp, {"generator": gen, "params": {"agents": n}, "seed": seed,
                          "max_steps": 60})  # fmt: skip
    run, spec, direct = _direct(src)
    rec = TrajectoryRecorder(tmp / run_key(run[0]), spec, run[0])
    again = simulate(spec, recorder=rec)
    rec.finish(again)
    traj = load(tmp / run_key(run[0]))
    assert np.array_equal(traj.positions, direct.trajectory.astype(np.float32))
    # Recording changes nothing the simulator reports.
    assert again.collisions == direct.collisions and again.steps == direct.steps
    # The sampled separation is the smallest pair ratio of each stored frame (when in reach).
    p = direct.trajectory
    i, j = np.triu_indices(spec.n, 1)
    ratio = np.linalg.norm(p[:, i] - p[:, j], axis=2) / (spec.radii[i] + spec.radii[j])
    best = ratio.min(axis=1)
    shown = np.asarray(traj.separation)
    finite = np.isfinite(shown)
    assert np.allclose(shown[finite], best[finite], rtol=1e-5)
    assert np.all(best[~finite] > 2.0 - 1e-9)


def test_contact_episodes_are_found(tmp_path):
    # Two non-cooperative agents fly through each other: one episode, pair (0, 1).
    doc = {
        "dimension": 2, "dt": 0.1, "max_steps": 40,
        "agents": [
            {"id": "a", "position": [-2, 0], "goal": [2, 0], "radius": 0.5, "max_speed": 1.0,
             "cooperative": False},
            {"id": "b", "position": [2, 0], "goal": [-2, 0], "radius": 0.5, "max_speed": 1.0,
             "cooperative": False},
        ],
    }  # fmt: skip
    src = _scenario(tmp_path, doc)
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", str(src), "--out", str(out), "--trajectories", "--no-plots"])
    assert res.exit_code in (0, 1), res.output
    h = load(find_run(out, None)).header
    assert h["episodes_total"] == 1, h["episodes"]
    ep = h["episodes"][0]
    assert ep["pair"] == [0, 1] and ep["min_ratio"] < 0.5
    # In contact while |x| < 0.5 per agent: about 1 s at 1 m/s closing speed 2 m/s.
    assert 0.8 <= ep["end_s"] - ep["start_s"] <= 1.2
    assert h["closest_pairs"][0]["pair"] == [0, 1]


def test_force_replaces_old_recordings_and_failed_runs_leave_none(tmp_path, monkeypatch):
    src = _scenario(tmp_path, {"generator": "circle", "params": {"agents": 4}, "max_steps": 30,
                               "sweep": {"params.agents": [4, 5]}})  # fmt: skip
    out = tmp_path / "out"
    args = ["run", str(src), "--out", str(out), "--trajectories", "--no-plots", "--workers", "1"]
    assert runner.invoke(app, args).exit_code == 0
    assert len(list_runs(out)) == 2
    src.write_text(json.dumps({"generator": "circle", "params": {"agents": 4}, "max_steps": 30}))
    assert runner.invoke(app, [*args, "--force"]).exit_code == 0
    assert [r["n"] for r in list_runs(out)] == [4]

    import solver.sim.engine as engine

    real = engine.select_velocities
    calls = {"n": 0}

    def fail_later(*a, **k):
        calls["n"] += 1
        if calls["n"] > 5:
            raise RuntimeError("injected")
        return real(*a, **k)

    monkeypatch.setattr(engine, "select_velocities", fail_later)
    monkeypatch.setattr(engine, "swarm_selector", lambda *a, **k: None)  # every step through it
    res = runner.invoke(app, [*args, "--force"])
    assert res.exit_code == 1  # the run failed and is reported as such
    assert list_runs(out) == []  # its partial recording has no header


def test_broken_recordings_are_named(tmp_path):
    with pytest.raises(TrajectoryError, match="no recorded trajectories"):
        find_run(tmp_path, None)
    src = _scenario(tmp_path, {"generator": "circle", "params": {"agents": 4}, "max_steps": 30})
    out = tmp_path / "out"
    assert runner.invoke(app, ["run", str(src), "--out", str(out), "--trajectories",
                               "--no-plots"]).exit_code == 0  # fmt: skip
    with pytest.raises(TrajectoryError, match="--run: no recorded run 'nope'"):
        find_run(out, "nope")
    d = find_run(out, list_runs(out)[0]["run_id"])
    with open(d / "positions.f32", "ab") as fh:
        fh.write(b"\0\0\0\0")
    with pytest.raises(TrajectoryError, match="positions.f32: .* bytes, expected"):
        load(d)


def test_documented_size_of_a_large_recording():
    # The figures in app/scenarios/trajectories.py's docstring.
    assert round(size_bytes(1000, 10_000, 2) / 1e6) == 250
    assert round(size_bytes(1000, 10_000, 3) / 1e6) == 370


@pytest.mark.parametrize("keep", [1, 2, 10])
def test_closest_pairs_are_the_brute_force_ones(tmp_path, monkeypatch, keep):
    import app.scenarios.trajectories as T

    monkeypatch.setattr(T, "CLOSEST_PAIRS", keep)  # small: the pruning runs often
    rng = np.random.default_rng(keep)
    pts = rng.uniform(-4, 4, size=(16, 2))
    doc = {"dimension": 2, "dt": 0.1, "max_steps": 60,
           "agents": [{"id": f"a{k}", "position": p.tolist(), "goal": (-p).tolist(),
                       "radius": 0.4, "max_speed": 1.5} for k, p in enumerate(pts)]}  # fmt: skip
    src = _scenario(tmp_path, doc)
    run, spec, direct = _direct(src)
    rec = TrajectoryRecorder(tmp_path / "rec", spec, run[0])
    simulate(spec, recorder=rec)
    header = rec.finish()
    p = direct.trajectory  # the float64 positions the recorder was handed
    i, j = np.triu_indices(spec.n, 1)
    ratio = np.linalg.norm(p[:, i] - p[:, j], axis=2) / (spec.radii[i] + spec.radii[j])
    ratio = np.where(ratio <= 2.0, ratio, np.inf)  # the recorder's reach: 4 radii
    best = ratio.min(axis=0)
    order = np.argsort(best, kind="stable")[:keep]
    want = [(int(i[k]), int(j[k])) for k in order if np.isfinite(best[k])]
    got = [tuple(c["pair"]) for c in header["closest_pairs"]]
    assert got == want
    for c, k in zip(header["closest_pairs"], order, strict=False):
        assert c["min_ratio"] == pytest.approx(best[k], rel=1e-5)
        assert c["frame"] == int(np.argmin(ratio[:, k]))


def test_worker_processes_record_every_run(tmp_path):
    doc = {"generator": "circle", "params": {"agents": 5}, "max_steps": 40,
           "sweep": {"params.agents": [3, 4, 5, 6]}}  # fmt: skip
    src = _scenario(tmp_path, doc)
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", str(src), "--out", str(out), "--trajectories", "--no-plots",
                              "--workers", "2"])  # fmt: skip
    assert res.exit_code == 0, res.output
    runs = list_runs(out)
    assert sorted(r["n"] for r in runs) == [3, 4, 5, 6]
    for k, r in enumerate(load_scenario(src)):
        _, spec, direct = _direct(src, k)
        traj = load(find_run(out, r[0]))
        assert np.array_equal(traj.positions, direct.trajectory.astype(np.float32))


def test_recordings_carry_the_outlines_of_polygon_and_box_obstacles(tmp_path):
    """The playback draws every obstacle kind: polygons as given, boxes by their corners
    (yaw applied), circles as before."""
    square = [[4.0, -1.0], [6.0, -1.0], [6.0, 1.0], [4.0, 1.0]]
    doc2 = {"dimension": 2, "dt": 0.25, "max_steps": 60,
            "agents": [{"id": "a", "position": [0, 0], "goal": [10, 0], "radius": 0.5, "max_speed": 2}],
            "obstacles": [{"type": "polygon", "vertices": square},
                          {"type": "polygon", "vertices": [[0, 3], [8, 3]], "closed": False},
                          {"position": [2, -4], "radius": 1}]}  # fmt: skip
    doc3 = {"dimension": 3, "dt": 0.25, "max_steps": 40,
            "agents": [{"id": "a", "position": [0, 0, 5], "goal": [10, 0, 5], "radius": 0.5, "max_speed": 2}],
            "obstacles": [{"type": "box", "center": [5, 0, 5], "half_size": [1, 2, 3], "yaw": 0.5},
                          {"type": "ground", "height": 0}]}  # fmt: skip
    for name, doc in (("2d", doc2), ("3d", doc3)):
        src = tmp_path / f"{name}.json"
        src.write_text(json.dumps(doc))
        out = tmp_path / name
        res = runner.invoke(
            app, ["run", str(src), "--out", str(out), "--trajectories", "--no-plots"]
        )
        assert res.exit_code == 0, res.output
        header = load(find_run(out, None)).header
        if name == "2d":
            assert header["obstacles"] == [{"position": [2.0, -4.0], "radius": 1.0}]
            assert header["shapes"] == [
                {"type": "polygon", "points": square, "closed": True},
                {"type": "polygon", "points": [[0.0, 3.0], [8.0, 3.0]], "closed": False},
            ]
        else:
            (box,) = header["shapes"]  # the ground has no outline
            pts = np.array(box["points"])
            assert box["type"] == "solid" and pts.shape == (8, 3)
            # The corners are the box's: centre, extent along its yawed axes, height.
            assert np.allclose(pts.mean(axis=0), [5, 0, 5])
            u = np.array([np.cos(0.5), np.sin(0.5)])
            along = (pts[:, :2] - [5, 0]) @ u
            assert np.allclose(sorted(set(np.round(np.abs(along), 9))), [1.0])
            assert np.allclose(sorted(set(pts[:, 2])), [2.0, 8.0])
