"""``swarmvo run``: evaluate a scenario file, in worker processes or on a Dask cluster.

Outputs in the run directory:

* ``runs.jsonl``: one line per run, appended (and flushed to disk) as each finishes, so
  an interrupt loses no finished run; ``--resume`` skips the runs already there.
* ``summary.json``: the aggregate (keys: :func:`summarise`, with timing percentiles, and per
  sweep point when the file sweeps).
* ``run.json``: what was run (source file and its hash, run count, settings).
* plots: ``trajectories.png`` and ``separation.png`` of the first run, and for sweeps
  ``sweep_success.png`` and ``sweep_step_time.png``.
* with ``trajectories``: every step of every run under ``trajectories/`` (format and
  size in app/scenarios/trajectories.py), for the console's playback and ``swarmvo animate``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
import shutil
import time
from collections.abc import Callable, Iterable, Sized
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from datetime import datetime, timezone
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from app.scenarios.format import Budget, ScenarioError, load, to_spec
from app.scenarios.lifeline import worker_init

log = logging.getLogger(__name__)

Run = tuple[str, dict[str, Any], dict[str, Any]]

RECORD_FRAMES = 400


def run_one(run: Run, record: bool = False, trajectories: Path | None = None) -> dict[str, Any]:
    """Simulate one expanded run; the runs.jsonl record (plus plot data if record; every
    step under ``trajectories`` if given)."""
    from solver.sim import simulate

    run_id, labels, scenario = run
    spec = to_spec(scenario)
    recorder = None
    if trajectories is not None:
        from app.scenarios.trajectories import TrajectoryRecorder, run_key

        recorder = TrajectoryRecorder(trajectories / run_key(run_id), spec, run_id)
    t0 = time.perf_counter()
    try:
        res = simulate(spec, record_frames=RECORD_FRAMES if record else 0, recorder=recorder)
    finally:
        if recorder is not None:
            recorder.close()  # a failed run leaves no header: not a recording
    if recorder is not None:
        recorder.finish(res)
    rec: dict[str, Any] = {
        "id": run_id,
        "name": scenario.get("name", ""),
        "labels": labels,
        "seed": spec.seed,
        "dimension": spec.dim,
        "method": spec.options.method,
        "wall_s": time.perf_counter() - t0,
        **res.metrics(),
    }
    if record:
        rec["_plot"] = {
            "trajectory": res.trajectory,
            "times": res.frame_times,
            "separation": res.separation_trace,
            "dt": spec.dt,
            "radii": spec.radii,
            "goals": spec.goals,
            "obstacles": spec.obstacles,
            "obstacle_radii": spec.obstacle_radii,
            "shapes": spec.shapes.shapes if spec.shapes is not None else (),
        }
    return rec


def run_chunk(
    runs: list[Run], record_id: str | None = None, trajectories: Path | None = None
) -> list[dict[str, Any]]:
    from solver.sim.engine import warmup

    warmup()  # compiled kernels loaded before the first run's steps are timed
    out = []
    for r in runs:
        try:
            out.append(run_one(r, record=r[0] == record_id, trajectories=trajectories))
        except Exception as exc:  # one broken run must not take the others down
            log.exception("run %s failed", r[0])
            out.append({"id": r[0], "labels": r[1], "error": f"{type(exc).__name__}: {exc}"})
    return out


def _chunks(runs: list[Run], workers: int, per_worker: int = 8) -> list[list[Run]]:
    """Runs grouped for the workers: about ``per_worker`` chunks per worker (at most 64
    runs each). A finished chunk is the unit written to runs.jsonl, so local pools ask
    for many small chunks (see _execute)."""
    if not runs:
        return []
    size = max(1, min(64, math.ceil(len(runs) / (max(workers, 1) * per_worker))))
    return [runs[i : i + size] for i in range(0, len(runs), size)]


def read_records(path: Path) -> list[dict[str, Any]]:
    """Records of a runs.jsonl; a torn last line (from a crash mid-write) is dropped."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


class RunWriter:
    """Appends records to runs.jsonl, durable before the next one is started."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh = open(path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()

    def write(self, rec: dict[str, Any]) -> None:
        self._fh.write(json.dumps({k: v for k, v in rec.items() if not k.startswith("_")}) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


def _file_hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _drop_torn_tail(path: Path) -> None:
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        keep = data.rfind(b"\n") + 1
        with open(path, "r+b") as fh:
            fh.truncate(keep)


def evaluate(
    source: Path,
    out: Path,
    *,
    workers: int | None = None,
    dask: str | None = None,
    resume: bool = False,
    force: bool = False,
    plots: bool = True,
    progress: Callable[[int, int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    trajectories: bool = False,
    budget: Budget | None = None,
) -> dict[str, Any]:
    """Run every case of ``source`` into ``out``; returns the summary.

    Every run is appended to runs.jsonl (fsync'd) as soon as it finishes; ``budget``
    bounds the file before anything runs.

    Raises:
        ScenarioError: invalid file (nothing is run), or an output directory in the way.
    """
    runs = load(source, budget)
    out.mkdir(parents=True, exist_ok=True)
    runs_path = out / "runs.jsonl"
    meta_path = out / "run.json"
    digest = _file_hash(source)
    if runs_path.exists() and not resume and not force:
        raise ScenarioError(
            f"{runs_path}: exists; use --resume to continue or --force to start over"
        )
    if resume and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta.get("source_sha256") != digest:
            raise ScenarioError(f"{source}: changed since {out} was started; --force to start over")
    if force and not resume and runs_path.exists():
        runs_path.unlink()
    if force and not resume:
        shutil.rmtree(out / "trajectories", ignore_errors=True)
    _drop_torn_tail(runs_path)
    done = {r["id"] for r in read_records(runs_path) if "error" not in r}
    todo = [r for r in runs if r[0] not in done]
    n_workers = workers if workers is not None else min(os.cpu_count() or 1, max(len(todo), 1))
    meta_path.write_text(json.dumps({
        "source": str(source), "source_sha256": digest, "runs": len(runs),
        "workers": n_workers, "dask": dask, "started": utc_iso(time.time()),
    }, indent=2) + "\n")  # fmt: skip
    record_id = runs[0][0] if plots and runs and runs[0][0] not in done else None
    plot_data: dict[str, Any] | None = None
    writer = RunWriter(runs_path)
    finished = len(runs) - len(todo)
    t0 = time.perf_counter()
    try:
        traj = out / "trajectories" if trajectories else None
        for rec in _execute(todo, n_workers, dask, record_id, should_stop, traj):
            if "_plot" in rec:
                plot_data = rec.pop("_plot")
            writer.write(rec)
            finished += 1
            if progress is not None:
                progress(finished, len(runs))
    finally:
        writer.close()
    stopped = should_stop is not None and should_stop()
    missing = not (out / "trajectories.png").exists()
    if plots and plot_data is None and runs and missing and not stopped:
        # Resumed after the first run was done: simulate it again for its plots.
        try:
            plot_data = run_one(runs[0], record=True).get("_plot")
        except Exception:  # the run's own record already says what went wrong
            log.exception("run %s failed again while recording its plots", runs[0][0])
    records = latest_records(read_records(runs_path))
    summary = summarise(records, runs)
    summary["wall_s"] = time.perf_counter() - t0
    summary["workers"] = n_workers if dask is None else f"dask {dask}"
    summary["complete"] = summary["runs"] == len(runs)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    if plots:
        from app.scenarios.plots import write_plots

        write_plots(out, plot_data, summary)
    return summary


def latest_records(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One record per run id: the successful one when a resumed run was retried."""
    by_id: dict[str, dict[str, Any]] = {}
    for r in records:
        if r["id"] not in by_id or "error" in by_id[r["id"]]:
            by_id[r["id"]] = r
    return list(by_id.values())


def utc_iso(t: float) -> str:
    """ISO 8601 UTC of an epoch time [s], e.g. ``2026-01-02T03:04:05.678Z``."""
    return datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="milliseconds")[:-6] + "Z"


def _json_default(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x))


def _execute(
    todo: list[Run],
    workers: int,
    dask: str | None,
    record_id: str | None,
    should_stop: Callable[[], bool] | None,
    traj: Path | None = None,
) -> Iterable[dict[str, Any]]:
    if not todo:
        return
    if dask:
        yield from _execute_dask(_chunks(todo, workers), dask, record_id, should_stop, traj)
        return
    if workers <= 1 or len(todo) == 1:
        for r in todo:  # one at a time: each run is on disk before the next starts
            if should_stop is not None and should_stop():
                return
            yield from run_chunk([r], record_id, traj)
        return
    # Small chunks (about 256 per worker): a run reaches runs.jsonl within a chunk's time
    # of finishing, and a killed job loses at most the chunks in flight.
    chunks = _chunks(todo, workers, per_worker=256)
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                             initializer=worker_init) as pool:  # fmt: skip
        pending: set[Future[list[dict[str, Any]]]] = set()
        queue = list(chunks)
        try:
            while queue or pending:
                while queue and len(pending) < 2 * workers:
                    pending.add(pool.submit(run_chunk, queue.pop(0), record_id, traj))
                finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for fut in finished:
                    yield from fut.result()
                if should_stop is not None and should_stop():
                    _stop_pool(pool, pending)
                    return
        except BaseException:
            _stop_pool(pool, pending)
            raise


def _stop_pool(pool: ProcessPoolExecutor, pending: set[Future[Any]]) -> None:
    """Cancel what has not started and terminate the workers running the rest."""
    for fut in pending:
        fut.cancel()
    # The executor has no public way to stop running tasks (before Python 3.14).
    procs = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()


#: How long ``--dask`` waits for its scheduler before the run fails with a clear error [s].
DASK_CONNECT_TIMEOUT_S = 10.0


def _execute_dask(
    chunks: list[list[Run]],
    address: str,
    record_id: str | None,
    should_stop: Callable[[], bool] | None,
    traj: Path | None = None,
) -> Iterable[dict[str, Any]]:
    # Recordings are written by the workers: ``traj`` must be on a shared filesystem.
    from distributed import Client, as_completed

    try:
        client = Client(address, timeout=DASK_CONNECT_TIMEOUT_S)
    except OSError as exc:
        raise ScenarioError(f"--dask: cannot reach the scheduler at {address}: {exc}") from None
    try:
        futures = [client.submit(run_chunk, ch, record_id, traj, pure=False) for ch in chunks]
        for fut in as_completed(futures):
            yield from fut.result()
            if should_stop is not None and should_stop():
                client.cancel(futures)
                return
    finally:
        client.close()


def summarise(records: list[dict[str, Any]], runs: Sized) -> dict[str, Any]:
    """The summary.json aggregate over records (failed runs are counted, not averaged),
    in the runs' order whatever order they finished in (several workers): the same runs
    give the same summary, to the last bit of every mean, and groups in the runs' order."""
    records = sorted(records, key=_run_order)
    ok = [r for r in records if "error" not in r]
    failed = [r for r in records if "error" in r]
    s = _aggregate(ok)
    s["failed_runs"] = len(failed)
    if failed:
        s["errors"] = [{"id": r["id"], "error": r["error"]} for r in failed[:20]]
    keys = sorted({k for r in ok for k in r.get("labels", {}) if k != "rep"})
    if keys:
        groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
        for r in ok:
            groups.setdefault(tuple(json.dumps(r["labels"].get(k)) for k in keys), []).append(r)
        s["sweep_keys"] = keys
        s["groups"] = [
            {"labels": {k: json.loads(v) for k, v in zip(keys, g, strict=True)}, **_aggregate(rs)}
            for g, rs in groups.items()
        ]
    s["runs_total"] = len(runs)
    return s


def _run_order(record: dict[str, Any]) -> tuple[Any, ...]:
    """A run id's place among the runs: its numbers compared as numbers (``c2/s10`` after
    ``c2/s9``, as :func:`app.scenarios.format.expand` numbers them)."""
    parts = re.split(r"(\d+)", str(record.get("id", "")))
    return tuple((0, int(p)) if p.isdigit() else (1, p) for p in parts)


def _aggregate(rs: list[dict[str, Any]]) -> dict[str, Any]:
    def mean(key: str) -> float | None:
        vals = [r[key] for r in rs if r.get(key) is not None]
        return float(np.mean(vals)) if vals else None

    status: dict[str, int] = {}
    for r in rs:
        for k, v in r.get("status_counts", {}).items():
            status[k] = status.get(k, 0) + v
    seps = [r["min_separation_ratio"] for r in rs if r.get("min_separation_ratio") is not None]
    apart = [r["min_separation_ratio_apart"] for r in rs
             if r.get("min_separation_ratio_apart") is not None]  # fmt: skip
    makespans = [r["makespan_s"] for r in rs if r.get("makespan_s") is not None]
    reached_flags = [bool(r["all_reached"]) for r in rs if r.get("has_goals")]
    sensed = [r["sensing"] for r in rs if r.get("sensing")]

    def sensing_mean(key: str) -> float | None:
        vals = [s[key] for s in sensed if s.get(key) is not None]
        return float(np.mean(vals)) if vals else None

    return {
        "runs": len(rs),
        "agents": int(sum(r.get("agents", 0) for r in rs)),
        "success_rate": float(np.mean([r["collisions"] == 0 for r in rs])) if rs else None,
        "collisions": int(sum(r["collisions"] for r in rs)),
        "obstacle_collisions": int(sum(r.get("obstacle_collisions", 0) for r in rs)),
        "initial_overlaps": int(sum(r["initial_overlaps"] for r in rs)),
        # Turn-limited runs: answers outside the reachable set (solver/sim/engine.py).
        "unreachable_answers": int(sum(r.get("unreachable_answers", 0) for r in rs)),
        "min_separation_ratio": float(min(seps)) if seps else None,
        # Outside initial-overlap episodes (solver/sim/collisions.py).
        "min_separation_ratio_apart": float(min(apart)) if apart else None,
        "all_reached_rate": float(np.mean(reached_flags)) if reached_flags else None,
        "makespan_s": float(np.mean(makespans)) if makespans else None,
        "makespan_s_max": float(max(makespans)) if makespans else None,
        "mean_path_ratio": mean("mean_path_ratio"),
        "step_time_ms": mean("step_time_ms"),
        "step_time_ms_p50": mean("step_time_ms_p50"),
        "step_time_ms_p99": max((r["step_time_ms_p99"] for r in rs), default=None),
        "agent_step_us": mean("agent_step_us"),
        "status_counts": status,
        # Runs with a sensing model (solver/sim/sensing.py): means of their run means.
        **(
            {
                "sensing": {
                    "runs": len(sensed),
                    **{
                        k: sensing_mean(k)
                        for k in (
                            "mean_position_error_m",
                            "mean_velocity_error_m_s",
                            "mean_margin_m",
                            "delivered_ratio",
                        )
                    },
                }
            }
            if sensed
            else {}
        ),
    }
