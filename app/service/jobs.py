"""Scenario-evaluation jobs: an embedded SQLite store and a runner of job processes.

Each job has a directory ``<data_dir>/jobs/<id>/`` holding ``job.json`` (id, created,
name, runs), the submitted scenario (``scenario.json``) and the run directory (``out/``:
runs.jsonl, summary.json, plots). Every finished run is in ``out/runs.jsonl`` (fsync'd)
the moment it finishes, so the directories are the record and the SQLite file is an
index that can be rebuilt from them (a corrupt one is moved aside and rebuilt).

Each running job is its own process (its own process group, with its simulation workers
under it) that dies with the service (``app/scenarios/lifeline.py``). Cancelling kills
the group at once; stopping the service marks running jobs ``interrupted``; both keep
every finished run, and ``resume`` continues such a job from its runs.jsonl. A restart
after a crash marks running jobs ``interrupted`` and kills any of their processes that
are still alive.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import multiprocessing
import os
import signal
import sqlite3
import threading
import time
import uuid
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from app.scenarios.evaluate import evaluate, latest_records, read_records, summarise
from app.scenarios.format import Budget, ScenarioError, expand

log = logging.getLogger(__name__)

STATES = ("queued", "running", "done", "failed", "cancelled", "interrupted")
FINAL = ("done", "failed", "cancelled", "interrupted")
RESUMABLE = ("failed", "cancelled", "interrupted")

#: The columns of the jobs table, in the order of :class:`Job`'s fields.
COLUMNS = ("id", "state", "created", "started", "finished", "done", "total", "summary",
           "error", "name", "pid", "pid_start")  # fmt: skip
_SELECT = f"select {', '.join(COLUMNS)} from jobs"
_SCHEMA = """
create table if not exists jobs (
    id text primary key,
    state text not null,
    created real not null,
    started real,
    finished real,
    done integer not null default 0,
    total integer not null default 0,
    summary text,
    error text,
    name text,
    pid integer,
    pid_start text
)
"""
PROGRESS_PERIOD_S = 0.2  # how often a job process writes its progress
SUPERVISE_PERIOD_S = 0.2  # how often the runner looks at its job processes
JOIN_TIMEOUT_S = 2.0  # wait for a killed job process to be reaped
STOPPED = "the service stopped while this job ran"
JOB_NICENESS = 10  # inherited by the job's simulation workers


@dataclass
class Job:
    id: str
    state: str
    created: float
    started: float | None
    finished: float | None
    done: int
    total: int
    summary: dict[str, Any] | None
    error: str | None
    name: str | None
    pid: int | None = None
    pid_start: str | None = None


def _job(row: tuple[Any, ...]) -> Job:
    fields = dict(zip(COLUMNS, row, strict=True))
    fields["summary"] = json.loads(fields["summary"]) if fields["summary"] else None
    return Job(**fields)


class JobStore:
    """Jobs in SQLite (one connection per call: safe across threads and processes).

    Attributes:
        problem: why the index was rebuilt at start-up (corrupt file), else None.
    """

    def __init__(self, data_dir: Path) -> None:
        self.root = Path(data_dir)
        self.path = self.root / "jobs.sqlite3"
        self.problem: str | None = None
        self._ready = False

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.path, timeout=10, isolation_level=None)
        db.execute("pragma journal_mode=wal")
        return db

    def _open(self) -> None:
        (self.root / "jobs").mkdir(parents=True, exist_ok=True)
        try:
            with contextlib.closing(self._connect()) as db:
                check = db.execute("pragma quick_check").fetchone()[0]
                if check != "ok":
                    raise sqlite3.DatabaseError(f"quick_check: {check}")
                db.execute(_SCHEMA)
                have = {r[1] for r in db.execute("pragma table_info(jobs)")}
                for col in ("pid integer", "pid_start text"):  # stores of earlier versions
                    if col.split()[0] not in have:
                        db.execute(f"alter table jobs add column {col}")
                empty = db.execute("select count(*) from jobs").fetchone()[0] == 0
        except sqlite3.DatabaseError as exc:
            backup = self.path.with_name(f"{self.path.name}.corrupt-{int(time.time())}")
            self.path.replace(backup)
            for suffix in ("-wal", "-shm"):
                Path(f"{self.path}{suffix}").unlink(missing_ok=True)
            self.problem = (
                f"job store {self.path} was unreadable ({exc}); kept as {backup.name}, "
                f"index rebuilt from {self.root / 'jobs'}"
            )
            log.error("%s", self.problem)
            with contextlib.closing(self._connect()) as db:
                db.execute(_SCHEMA)
            empty = True
        self._ready = True
        if empty:
            self._rebuild()

    def _db(self) -> sqlite3.Connection:
        if not self._ready:
            # Opened on first use, so building the app (e.g. for its OpenAPI) writes nothing.
            self._open()
        return self._connect()

    def _rebuild(self) -> None:
        """Index rows for job directories the index does not know (after a corrupt or
        lost index): finished runs are on disk, so nothing finished is lost."""
        n = 0
        for d in sorted((self.root / "jobs").iterdir()):
            try:
                meta = json.loads((d / "job.json").read_text())
            except (OSError, ValueError):
                continue
            if self.get(meta["id"]) is not None:
                continue
            summary = _read_json(d / "out" / "summary.json")
            if summary is not None and summary.get("complete"):
                state, err = "done", None
            elif (d / "out").exists():
                state, err = "interrupted", "recovered from the job directory"
                summary = self.partial_summary(meta["id"], meta["runs"])
            else:
                state, err = "queued", None
            with contextlib.closing(self._connect()) as db:
                db.execute(
                    "insert into jobs (id, state, created, total, done, summary, error, name) "
                    "values (?, ?, ?, ?, ?, ?, ?, ?)",
                    (meta["id"], state, meta["created"], meta["runs"],
                     summary["runs"] if summary else 0,
                     json.dumps(summary) if summary else None, err, meta.get("name")),
                )  # fmt: skip
            n += 1
        if n:
            log.warning("job store: %d job(s) re-indexed from %s", n, self.root / "jobs")

    def job_dir(self, job_id: str) -> Path:
        return self.root / "jobs" / job_id

    def create(self, doc: Any, runs: int, name: str | None) -> Job:
        job_id = uuid.uuid4().hex
        created = time.time()
        self._db().close()
        d = self.job_dir(job_id)
        d.mkdir(parents=True)
        (d / "scenario.json").write_text(json.dumps(doc))
        meta = {"id": job_id, "created": created, "name": name, "runs": runs}
        (d / "job.json").write_text(json.dumps(meta))
        with contextlib.closing(self._db()) as db:
            db.execute(
                "insert into jobs (id, state, created, total, name) values (?, 'queued', ?, ?, ?)",
                (job_id, created, runs, name),
            )
        job = self.get(job_id)
        assert job is not None
        return job

    def get(self, job_id: str) -> Job | None:
        with contextlib.closing(self._db()) as db:
            row = db.execute(f"{_SELECT} where id = ?", (job_id,)).fetchone()
        return _job(row) if row else None

    def list(self, limit: int = 100, state: str | None = None) -> list[Job]:
        where, args = ("where state = ?", (state,)) if state else ("", ())
        with contextlib.closing(self._db()) as db:
            rows = db.execute(
                f"{_SELECT} {where} order by created desc limit ?", (*args, limit)
            ).fetchall()
        return [_job(r) for r in rows]

    def counts(self) -> dict[str, int]:
        with contextlib.closing(self._db()) as db:
            rows = db.execute("select state, count(*) from jobs group by state").fetchall()
        out = dict.fromkeys(STATES, 0)
        out.update({s: n for s, n in rows})
        return out

    def update(self, job_id: str, only_if: tuple[str, ...] = (), **fields: Any) -> bool:
        """Set fields; with ``only_if``, only while the job is in one of those states
        (so that a job process and a cancel cannot overwrite each other). True if done."""
        if "summary" in fields and fields["summary"] is not None:
            fields["summary"] = json.dumps(fields["summary"])
        unknown = set(fields) - set(COLUMNS)
        if unknown:
            raise ValueError(f"unknown job fields {sorted(unknown)}")
        cols = ", ".join(f"{k} = ?" for k in fields)
        sql = f"update jobs set {cols} where id = ?"
        args: tuple[Any, ...] = (*fields.values(), job_id)
        if only_if:
            sql += f" and state in ({', '.join('?' * len(only_if))})"
            args += only_if
        with contextlib.closing(self._db()) as db:
            return db.execute(sql, args).rowcount > 0

    def next_queued(self) -> Job | None:
        with contextlib.closing(self._db()) as db:
            row = db.execute(
                f"{_SELECT} where state = 'queued' order by created limit 1"
            ).fetchone()
        return _job(row) if row else None

    def recover(self) -> int:
        """At start-up: jobs left running by a previous process are interrupted (their
        processes, if any survived, are killed); their finished runs are kept."""
        running = self.list(limit=1_000_000, state="running")
        for job in running:
            if job.pid is not None and job.pid_start is not None:
                kill_group(job.pid, job.pid_start)
            self.finish(job.id, "interrupted", STOPPED)
        return len(running)

    def finish(self, job_id: str, state: str, error: str | None = None) -> bool:
        """Mark a running job final with the summary of the runs it finished."""
        job = self.get(job_id)
        if job is None:
            return False
        summary = self.partial_summary(job_id, job.total)
        return self.update(job_id, ("running",), state=state, finished=time.time(),
                           summary=summary, done=summary["runs"] if summary else job.done,
                           error=error)  # fmt: skip

    def partial_summary(self, job_id: str, total: int) -> dict[str, Any] | None:
        path = self.job_dir(job_id) / "out" / "runs.jsonl"
        if not path.exists():
            return None
        s = summarise(latest_records(read_records(path)), range(total))
        s["complete"] = s["runs"] == total
        return s


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (Linux /proc; None elsewhere or if gone), to
    tell a job process from an unrelated one that reuses its pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # field 22, starttime


def kill_group(pid: int, start: str | None) -> None:
    """SIGKILL the process group led by job process ``pid`` if it is still that process."""
    if start is not None and process_start(pid) != start:
        return
    with contextlib.suppress(OSError):
        os.killpg(pid, signal.SIGKILL)
    with contextlib.suppress(OSError):
        os.kill(pid, signal.SIGKILL)


def validate_submission(doc: Any, max_runs: int, max_work: float = 1e11) -> tuple[int, str | None]:
    """(runs, name) of a scenario document; ScenarioError naming the field if invalid,
    or starting ``runs:`` if too large (runs, agents, or work over all runs)."""
    runs = expand(doc, Budget(runs=max_runs, work=max_work))
    name = doc.get("name") if isinstance(doc, dict) else None
    return len(runs), name if isinstance(name, str) else None


def agent_steps(runs: list[Any]) -> int:
    """Agents x steps over expanded runs (what a recording of them costs)."""
    return sum(len(r[2]["agents"]) * int(r[2].get("max_steps", 1000)) for r in runs)


def job_main(
    root: str,
    job_id: str,
    workers: int | None,
    dask: str | None,
    parent: int,
    record_agent_steps: float = 0.0,
) -> None:
    """Entry point of a job process: run the job, record the outcome, exit."""
    from app.scenarios.lifeline import die_with_parent

    os.setsid()  # its own process group: the workers under it are killed with it
    die_with_parent(parent, group=True)
    with contextlib.suppress(OSError):
        os.nice(JOB_NICENESS)  # the service's requests come first when cores are short
    logging.basicConfig(level=logging.INFO, format="%(asctime)s job %(process)d %(message)s")
    store = JobStore(Path(root))
    d = store.job_dir(job_id)
    latest = [0, 0]
    flushed = [-1]
    finished = threading.Event()

    def flush() -> None:
        if latest[0] != flushed[0]:
            flushed[0] = latest[0]
            store.update(job_id, ("running",), done=latest[0], total=latest[1])

    def flusher() -> None:
        while not finished.wait(PROGRESS_PERIOD_S):
            flush()

    def progress(done: int, total: int) -> None:
        latest[:] = [done, total]

    threading.Thread(target=flusher, name="swarmvo-progress", daemon=True).start()
    try:
        # Small enough jobs are recorded for the console's playback (app/service/ui.py).
        work = agent_steps(expand(json.loads((d / "scenario.json").read_text())))
        record = 0 < work <= record_agent_steps
        summary = evaluate(d / "scenario.json", d / "out", workers=workers, dask=dask,
                           resume=True, progress=progress, trajectories=record)  # fmt: skip
        finished.set()
        flush()
        store.update(job_id, ("running",), state="done", finished=time.time(),
                     summary=summary, done=summary["runs"])  # fmt: skip
    except ScenarioError as exc:
        finished.set()
        store.update(job_id, ("running",), state="failed", finished=time.time(), error=str(exc))
    except Exception as exc:
        finished.set()
        log.exception("job %s failed", job_id)
        store.finish(job_id, "failed", f"{type(exc).__name__}: {exc}")


class JobRunner:
    """Starts queued jobs as processes, at most ``max_running`` at once, and watches them.

    With several service workers on one data directory (``swarmvo serve --workers N``),
    one runner leads: the one holding the lock ``<data_dir>/runner.lock`` (``flock``,
    released when its process ends) starts and supervises every job, so the limit holds
    across workers; the others take the lead when it is free (their loop tries each
    period). Any runner submits (a queued row), cancels (a queued row is marked, a
    running job's process group is killed by its recorded pid and the row finished) or
    resumes; the leader also kills a job process whose row another worker finished.
    """

    def __init__(
        self,
        store: JobStore,
        workers: int | None,
        dask: str | None,
        max_running: int = 2,
        record_agent_steps: float = 0.0,
    ) -> None:
        self.store = store
        self.record_agent_steps = record_agent_steps
        self.workers = workers
        self.dask = dask
        self.max_running = max_running
        self._procs: dict[str, BaseProcess] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._ctx = multiprocessing.get_context("spawn")
        self._lock_fd: int | None = None

    @property
    def leader(self) -> bool:
        """Whether this runner starts the jobs (holds the data directory's runner lock)."""
        return self._lock_fd is not None

    def _try_lead(self) -> bool:
        """Take the runner lock if it is free; on taking it, recover what a previous
        leader left running. True if this runner leads."""
        if self._lock_fd is not None:
            return True
        self.store.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.store.root / "runner.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        self._lock_fd = fd
        self.store.recover()
        return True

    def _release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    def start(self) -> None:
        self._stop.clear()
        self._try_lead()
        self._thread = threading.Thread(target=self._loop, name="swarmvo-jobs", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Kill running jobs (marked interrupted, resumable) and stop the runner."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        with self._lock:
            procs = dict(self._procs)
            self._procs.clear()
        for job_id, proc in procs.items():
            self._kill(proc)
            self.store.finish(job_id, "interrupted", STOPPED)
        self._release()

    def submit(self) -> None:
        self._wake.set()

    def cancel(self, job_id: str) -> Job | None:
        """Cancel a queued or running job; its finished runs are kept."""
        job = self.store.get(job_id)
        if job is None or job.state in FINAL:
            return job
        if not self.store.update(job_id, ("queued",), state="cancelled", finished=time.time()):
            with self._lock:
                proc = self._procs.pop(job_id, None)
            if proc is not None:
                self._kill(proc)
            elif job.pid is not None:
                kill_group(job.pid, job.pid_start)  # started by another worker's runner
            self.store.finish(job_id, "cancelled")
        return self.store.get(job_id)

    def resume(self, job_id: str) -> Job | None:
        """Queue an interrupted, cancelled or failed job again; it skips its finished runs.
        None if there is no such job; ValueError if it is not resumable."""
        job = self.store.get(job_id)
        if job is None:
            return None
        if not self.store.update(job_id, RESUMABLE, state="queued", finished=None, error=None):
            raise ValueError(
                f"job_id: job {job_id} is {job.state}; only {', '.join(RESUMABLE)} jobs resume"
            )
        self._wake.set()
        return self.store.get(job_id)

    def _kill(self, proc: BaseProcess) -> None:
        if proc.pid is not None:
            kill_group(proc.pid, None)
        proc.join(JOIN_TIMEOUT_S)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                if self._try_lead():
                    self._reap()
                    self._launch()
            except Exception:  # the runner must outlive a bad job or a busy database
                log.exception("job runner")
            self._wake.wait(SUPERVISE_PERIOD_S)
            self._wake.clear()

    def _reap(self) -> None:
        with self._lock:
            live = [(i, p) for i, p in self._procs.items() if p.exitcode is None]
        for job_id, proc in live:
            # Finished elsewhere (cancelled through another worker before its pid was
            # recorded): the row is final, the process must go.
            job = self.store.get(job_id)
            if job is not None and job.state in FINAL:
                self._kill(proc)
        with self._lock:
            ended = [(i, p) for i, p in self._procs.items() if p.exitcode is not None]
            for job_id, _ in ended:
                del self._procs[job_id]
        for job_id, proc in ended:
            proc.join(0)
            # A job process records its own outcome; one that did not was killed.
            job = self.store.get(job_id)
            if job is not None and job.state == "running":
                self.store.finish(
                    job_id, "failed", f"the job process died (exit code {proc.exitcode})"
                )

    def _launch(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                if len(self._procs) >= self.max_running:
                    return
            job = self.store.next_queued()
            if job is None:
                return
            # Under the lock from "running" to registered, so that a cancel in between
            # finds the process to kill.
            with self._lock:
                if not self.store.update(job.id, ("queued",), state="running",
                                         started=time.time(), pid=None, pid_start=None):  # fmt: skip
                    continue  # cancelled meanwhile
                proc = self._ctx.Process(
                    target=job_main,
                    args=(
                        str(self.store.root),
                        job.id,
                        self.workers,
                        self.dask,
                        os.getpid(),
                        self.record_agent_steps,
                    ),  # fmt: skip
                    name=f"swarmvo-job-{job.id[:8]}",
                )
                proc.start()
                assert proc.pid is not None
                self._procs[job.id] = proc
            self.store.update(job.id, pid=proc.pid, pid_start=process_start(proc.pid))
