"""The ``swarmvo`` command line (typer)."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(
    help="swarmvo: collision-avoidance velocity selection for drone swarms.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(
    help="Benchmarks; results go under benchmarks/results/.", no_args_is_help=True
)
app.add_typer(bench_app, name="bench")


def _fail(message: str, code: int = 2) -> None:
    typer.echo(f"swarmvo: {message}", err=True)
    raise typer.Exit(code)


def _version(value: bool) -> None:
    if value:
        from app import __version__

        typer.echo(f"swarmvo {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="print the version"),
    ] = False,
) -> None:
    """swarmvo: collision-avoidance velocity selection for drone swarms."""


#: Largest request file `swarmvo avoid` reads [bytes] (JSON Lines of many requests).
MAX_INPUT_BYTES = 100_000_000


def _read_text(file: Path | None) -> str:
    """The text of ``file`` (``-`` or None: stdin); one-line failure for a missing,
    oversized or binary file."""
    try:
        if file is None or str(file) == "-":
            data = sys.stdin.buffer.read(MAX_INPUT_BYTES + 1)
            where = "stdin"
        else:
            where = str(file)
            if file.stat().st_size > MAX_INPUT_BYTES:
                _fail(f"{file}: larger than {MAX_INPUT_BYTES} bytes")
            data = file.read_bytes()
    except OSError as exc:
        _fail(f"{file}: {exc.strerror or exc}")
        return ""
    if len(data) > MAX_INPUT_BYTES:
        _fail(f"{where}: larger than {MAX_INPUT_BYTES} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        _fail(f"{where}: not a UTF-8 text file (byte {exc.start}); expected JSON")
        return ""


@app.command()
def serve(
    host: Annotated[str | None, typer.Option(help="bind address (default 127.0.0.1)")] = None,
    port: Annotated[int | None, typer.Option(help="port (default 8000)")] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            help="uvicorn worker processes (default 1, SWARMVO_HTTP_WORKERS); several "
            "share the port, the metrics and the job store",
        ),
    ] = None,
    access_log: Annotated[
        bool, typer.Option(help="log every request (GET /metrics counts them either way)")
    ] = False,
) -> None:
    """Run the HTTP service (POST /avoid, GET /solvers, GET /healthz)."""
    import uvicorn
    from pydantic import ValidationError

    from app.schemas import format_validation_error
    from app.service.settings import Settings
    from solver.select import warmup

    overrides: dict[str, Any] = {}
    if host is not None:
        overrides["host"] = host
    if port is not None:
        overrides["port"] = port
    if workers is not None:
        overrides["http_workers"] = workers
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        _fail(f"bad settings (SWARMVO_*): {format_validation_error(exc)}")
        return
    if settings.http_workers > 1:
        _serve_workers(settings, access_log)
        return
    from app.service.main import create_app

    # The first start compiles the kernels (about 30 s); later ones load them from cache.
    typer.echo("swarmvo: loading the compiled kernels (compiling on a first start)...", err=True)
    import time

    t0 = time.perf_counter()
    warmup()
    typer.echo(f"swarmvo: kernels ready in {time.perf_counter() - t0:.1f} s", err=True)
    from app.service.protocol import protocol

    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info",
                access_log=access_log, http=protocol(settings.header_timeout_s))  # fmt: skip


def _serve_workers(settings: Any, access_log: bool) -> None:
    """``settings.http_workers`` uvicorn workers (spawned processes, each building the
    app from the same ``SWARMVO_*`` environment) on one socket; their metrics go to a
    fresh prometheus multiprocess directory, removed when the service stops."""
    import os
    import shutil
    import tempfile

    import uvicorn

    from app.service.metrics import MULTIPROC_ENV
    from app.service.protocol import WORKERS_PROTOCOL
    from solver.select import warmup

    typer.echo("swarmvo: loading the compiled kernels (compiling on a first start)...", err=True)
    warmup()  # compiled once here; the workers load them from the cache
    shared = tempfile.mkdtemp(prefix="swarmvo-metrics-")
    os.environ[MULTIPROC_ENV] = shared
    # The workers read their settings from the environment, as this process did.
    os.environ["SWARMVO_HOST"] = settings.host
    os.environ["SWARMVO_PORT"] = str(settings.port)
    os.environ["SWARMVO_HTTP_WORKERS"] = str(settings.http_workers)
    typer.echo(f"swarmvo: {settings.http_workers} workers, metrics in {shared}", err=True)
    try:
        uvicorn.run("app.service.main:create_app", factory=True, host=settings.host,
                    port=settings.port, workers=settings.http_workers, log_level="info",
                    access_log=access_log, http=WORKERS_PROTOCOL)  # fmt: skip
    finally:
        shutil.rmtree(shared, ignore_errors=True)


def _documents(text: str) -> list[tuple[int, str]]:
    """One JSON document (possibly spanning lines), or JSON Lines: (line number, text)."""
    stripped = text.strip()
    if not stripped:
        return []
    try:
        json.loads(stripped)
        return [(1, stripped)]
    except json.JSONDecodeError:
        pass
    return [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip()]


@app.command()
def avoid(
    file: Annotated[
        Path | None, typer.Argument(help="request JSON or JSON Lines; - or none: stdin")
    ] = None,
) -> None:
    """Answer /avoid requests: one object, or JSON Lines of them; one response per line.

    A bad request prints {"error": ..., "line": N} in its place and the command exits 1.
    """
    from app.avoid import BadRequest
    from app.avoid import avoid as decide

    text = _read_text(file)
    docs = _documents(text)
    if not docs:
        _fail("no request on input")
    from solver.select import warmup

    warmup()
    errors = 0
    for line_no, doc in docs:
        try:
            out: dict[str, Any] = decide(json.loads(doc))
        except json.JSONDecodeError as exc:
            out = {"error": f"not JSON ({exc.msg})", "line": line_no}
        except BadRequest as exc:
            out = {"error": str(exc), "line": line_no}
        if "error" in out:
            errors += 1
            typer.echo(f"swarmvo: line {line_no}: {out['error']}", err=True)
        sys.stdout.write(json.dumps(out) + "\n")
    sys.stdout.flush()
    if errors:
        raise typer.Exit(1)


@app.command()
def solvers(
    as_json: Annotated[bool, typer.Option("--json", help="print JSON instead of a table")] = False,
) -> None:
    """List the backends: available or why not, how the speed limit is enforced."""
    from rich.console import Console
    from rich.table import Table

    from solver.backends import registry

    rows = registry.describe()
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title="swarmvo solvers")
    for col in ("name", "available", "speed limit", "tolerance", "reason"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            r["name"],
            "yes" if r["available"] else "no",
            r["speed_limit"],
            "" if r["tolerance"] is None else f"{r['tolerance']:g}",
            r["reason"],
        )
    Console().print(table)


def _parse_params(items: list[str]) -> dict[str, Any]:
    params: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            _fail(f"--param {item!r}: expected KEY=VALUE")
        try:
            params[key] = json.loads(raw)
        except json.JSONDecodeError:
            params[key] = raw
    return params


@app.command()
def generate(
    kind: Annotated[
        str,
        typer.Argument(
            help="circle, sphere, random-pair, crossing, sar-sweep, fixed-wing-circle, racetracks"
        ),
    ],
    param: Annotated[
        list[str] | None, typer.Option("--param", "-p", help="KEY=VALUE (JSON value)")
    ] = None,
    out: Annotated[Path | None, typer.Option(help="write here instead of stdout")] = None,
) -> None:
    """Write an explicit scenario file from a generator, e.g.
    `swarmvo generate circle -p agents=64 -p radius=200 --out circle64.json`."""
    from solver.sim.generators import generate as make

    try:
        doc = make(kind, _parse_params(param or []))
    except ValueError as exc:
        _fail(str(exc))
        return
    text = json.dumps(doc, indent=1) + "\n"
    if out is None:
        sys.stdout.write(text)
        return
    if out.is_dir():
        _fail(f"--out {out}: is a directory; give a file name")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    except OSError as exc:
        _fail(f"--out {out}: {exc.strerror or exc}")
    typer.echo(f"wrote {out} ({len(doc['agents'])} agents)", err=True)


@app.command()
def run(
    scenario: Annotated[
        Path, typer.Argument(help="scenario file (explicit, generator, cases, sweep)")
    ],
    out: Annotated[
        Path | None, typer.Option(help="run directory (default out/<file name>)")
    ] = None,
    workers: Annotated[
        int | None, typer.Option(min=1, max=256, help="local worker processes")
    ] = None,
    dask: Annotated[
        str | None, typer.Option(help="Dask scheduler address, e.g. tcp://host:8786")
    ] = None,
    resume: Annotated[bool, typer.Option(help="continue from runs.jsonl")] = False,
    force: Annotated[bool, typer.Option(help="discard an earlier runs.jsonl in --out")] = False,
    plots: Annotated[bool, typer.Option(help="write PNG plots")] = True,
    trajectories: Annotated[
        bool, typer.Option(help="record every step of every run (console, swarmvo animate)")
    ] = False,
) -> None:
    """Evaluate a scenario file: runs.jsonl, summary.json and plots in the run directory."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from app.scenarios.evaluate import evaluate
    from app.scenarios.format import ScenarioError

    target = out or Path("out") / scenario.stem
    if target.exists() and not target.is_dir():
        _fail(f"--out {target}: is a file; the run directory must be a directory")
    console = Console(stderr=True)
    try:
        with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console, transient=True) as bar:  # fmt: skip
            task = bar.add_task(f"running {scenario.name}", total=None)

            def tick(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            summary = evaluate(scenario, target, workers=workers, dask=dask, resume=resume,
                               force=force, plots=plots, progress=tick,
                               trajectories=trajectories)  # fmt: skip
    except ScenarioError as exc:
        _fail(str(exc))
        return
    except KeyboardInterrupt:
        _fail(
            f"interrupted; finished runs are in {target / 'runs.jsonl'} (--resume continues)", 130
        )
        return
    print_summary(summary)
    typer.echo(f"results in {target}/ (summary.json, runs.jsonl, plots)")
    if summary.get("failed_runs"):
        raise typer.Exit(1)


def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def print_summary(summary: dict[str, Any]) -> None:
    """Metrics down, runs/sweep points across (stays narrow for any number of metrics)."""
    from rich.console import Console
    from rich.table import Table

    metrics = [("runs", "runs", "d"), ("success rate", "success_rate", ".4g"),
               ("collisions", "collisions", "d"), ("initial overlaps", "initial_overlaps", "d"),
               ("min separation ratio", "min_separation_ratio", ".3f"),
               ("all reached rate", "all_reached_rate", ".3g"), ("makespan (s)", "makespan_s", ".1f"),
               ("mean path ratio", "mean_path_ratio", ".3f"), ("step time (ms)", "step_time_ms", ".3g"),
               ("per agent-step (us)", "agent_step_us", ".3g")]  # fmt: skip
    groups = summary.get("groups", [])[:8]
    table = Table(title="swarmvo run")
    table.add_column("metric")
    table.add_column("all", justify="right")
    for g in groups:
        table.add_column("\n".join(f"{k}={v}" for k, v in g["labels"].items()), justify="right")
    for head, key, spec in metrics:
        table.add_row(head, _fmt(summary.get(key), spec), *(_fmt(g.get(key), spec) for g in groups))
    Console().print(table)
    counts = summary.get("status_counts", {})
    if counts:
        Console().print("statuses: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    sensing = summary.get("sensing")
    if sensing:
        Console().print(
            f"sensing ({sensing['runs']} runs): mean perception error "
            f"{_fmt(sensing['mean_position_error_m'], '.3f')} m, "
            f"{_fmt(sensing['mean_velocity_error_m_s'], '.3f')} m/s; mean margin "
            f"{_fmt(sensing['mean_margin_m'], '.3f')} m; beacons delivered "
            f"{_fmt(sensing['delivered_ratio'], '.3f')}"
        )


def gateway(**values: Any) -> None:
    """Run the drone gateway: vehicle state -> /avoid (or the local solver) -> vehicle.

    MAVLink: link, readiness, mode, arm, takeoff, then fly while the vehicle stays in charge.

    Exits with the reason it stopped: 0 when completed, 3 when it could not complete."""
    import time as _time

    started = _time.monotonic()
    from drivers.gateway.assemble import main as run_gateway
    from drivers.gateway.settings import GatewaySettings

    try:
        settings = GatewaySettings(**values)
        summary = run_gateway(settings, started)
    except (ValueError, ConnectionError, TimeoutError) as exc:
        _fail(str(exc))
        return
    typer.echo(json.dumps(summary))
    if not summary.get("completed", True):
        _fail(f"gateway stopped: {summary.get('reason')}", code=3)


def _gateway_signature() -> inspect.Signature:
    """The command's options, one per field of ``GatewaySettings`` (its flag, help and
    bounds): the settings are defined once, in ``drivers/gateway/settings.py``."""
    import dataclasses
    import typing

    from rich.markup import escape

    from drivers.gateway.settings import GatewaySettings

    hints = typing.get_type_hints(GatewaySettings)
    params = []
    for f in dataclasses.fields(GatewaySettings):
        m = f.metadata
        # rich reads [...] in help texts as markup: escape the units and the JSON example.
        opt = typer.Option(m["flag"], help=escape(m["help"]), min=m["min"], max=m["max"], hidden=m["hidden"],
                           envvar="SWARMVO_TOKEN" if f.name == "token" else None)  # fmt: skip
        default = inspect.Parameter.empty if f.name == "id" else f.default
        params.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=default,
                                        annotation=Annotated[hints[f.name], opt]))  # fmt: skip
    return inspect.Signature(params)


gateway.__signature__ = _gateway_signature()  # type: ignore[attr-defined]
app.command()(gateway)


#: The pair count of the committed docs/report-reproduction.md.
FULL_PAIRS = 10000


@app.command("reproduce-report")
def reproduce_report(
    pairs: Annotated[
        int, typer.Option(min=10, max=1_000_000, help="random pairs per method")
    ] = FULL_PAIRS,
    out: Annotated[Path, typer.Option(help="raw results")] = Path("out/reproduce"),
    doc: Annotated[Path, typer.Option(help="the Markdown written")] = Path(
        "docs/report-reproduction.md"
    ),
    workers: Annotated[int | None, typer.Option(min=1, max=256)] = None,
    force: Annotated[
        bool, typer.Option(help="overwrite --doc with a run of fewer than the full pairs")
    ] = False,
) -> None:
    """Run the source report's three experiments with every method; write the table."""
    from app.tools.reproduce import run as reproduce

    if pairs != FULL_PAIRS and doc.exists() and not force:
        _fail(f"--doc {doc}: exists and --pairs {pairs} is not the full {FULL_PAIRS}; "
              "use --force to overwrite it, or --doc elsewhere")  # fmt: skip

    path = reproduce(out, doc, pairs=pairs, workers=workers)
    typer.echo(f"wrote {path}")


@bench_app.command("solvers")
def bench_solvers(
    out: Annotated[Path, typer.Option(help="directory for JSON and Markdown results")] = Path(
        "benchmarks/results"
    ),
    problems: Annotated[int, typer.Option(min=5, max=100000, help="problems per case")] = 200,
    repeat: Annotated[int, typer.Option(min=1, max=100, help="timed passes over the problems")] = 3,
    only: Annotated[str | None, typer.Option(help="comma-separated backends to run")] = None,
    seed: Annotated[int, typer.Option(help="problem generator seed")] = 1,
) -> None:
    """Every backend on the same generated problems (2D/3D; 1, 5, 10, 30 neighbours;
    feasible and infeasible): median/p99 us per solve, agreement, ratio to the fastest."""
    from app.tools.bench_solvers import run

    names = [s.strip() for s in only.split(",")] if only else None
    try:
        run(out=out, problems=problems, repeat=repeat, only=names, seed=seed)
    except ValueError as exc:
        _fail(str(exc))


@bench_app.command("swarm")
def bench_swarm(
    out: Annotated[Path, typer.Option(help="directory for JSON and Markdown results")] = Path(
        "benchmarks/results"
    ),
    scenario: Annotated[
        list[str] | None,
        typer.Option(help="circle-250, circle-1000 or sphere-812 (repeatable; default all)"),
    ] = None,
    max_steps: Annotated[
        int | None, typer.Option(min=1, max=1_000_000, help="cap each run (default: whole runs)")
    ] = None,
    both_cores: Annotated[bool, typer.Option(help="also measure on two cores")] = True,
    extras: Annotated[
        bool, typer.Option(help="also scaling to 16,000 agents, fallbacks, the local solve")
    ] = True,
) -> None:
    """Whole runs of RVO2's Circle-250, Circle-1000 and Sphere-812 against RVO2 (pyrvo).

    Whole runs take about 20 minutes on a shared 2-core machine; --max-steps caps them."""
    from app.tools.bench_swarm import SCENARIOS
    from app.tools.bench_swarm import run as bench

    names = tuple(scenario) if scenario else tuple(SCENARIOS)
    for s in names:
        if s not in SCENARIOS:
            _fail(f"--scenario: unknown {s!r} (known: {', '.join(SCENARIOS)})")
    try:
        import pyrvo  # noqa: F401
    except ImportError:
        _fail("pyrvo is not installed: pip install --no-deps pyrvo==0.4.3 (RVO2 2.0.3)")
    try:
        bench(out=out, scenarios=names, max_steps=max_steps, both_cores=both_cores, extras=extras)
    except (RuntimeError, FileNotFoundError, subprocess.TimeoutExpired) as exc:
        _fail(str(exc))


@bench_app.command("safety")
def bench_safety(
    out: Annotated[Path, typer.Option(help="directory for JSON and Markdown results")] = Path(
        "benchmarks/results"
    ),
    only: Annotated[
        str | None, typer.Option(help="comma-separated cases (others kept from safety.json)")
    ] = None,
    workers: Annotated[int, typer.Option(min=1, max=64, help="processes for multi-run cases")] = 1,
    pairs: Annotated[int, typer.Option(min=1, max=100000, help="random pairs to fly")] = 10000,
) -> None:
    """The default avoidance settings against the safety targets: circles, spheres,
    crossing flows, the SAR sweep and random pairs; collisions, separation, arrival."""
    from app.tools.bench_safety import run as bench

    names = [s.strip() for s in only.split(",") if s.strip()] if only else None
    try:
        bench(out=out, only=names, workers=workers, pairs=pairs, echo=typer.echo)
    except ValueError as exc:
        _fail(str(exc))


@bench_app.command("http")
def bench_http(
    out: Annotated[Path, typer.Option(help="directory for JSON and Markdown results")] = Path(
        "benchmarks/results"
    ),
    seconds: Annotated[float, typer.Option(min=0.5, max=600, help="throughput phase length")] = 5.0,
    threads: Annotated[int, typer.Option(min=1, max=64, help="client threads")] = 8,
    requests: Annotated[
        int, typer.Option(min=10, max=1_000_000, help="sequential /avoid requests")
    ] = 3000,
    workers: Annotated[
        int, typer.Option(min=1, max=64, help="uvicorn workers of the multi-worker throughput run")
    ] = 2,
    client_processes: Annotated[
        int, typer.Option(min=1, max=64, help="processes the client threads are spread over")
    ] = 2,
) -> None:
    """The service under load on loopback: /avoid latency and throughput (one worker and
    ``--workers``), /avoid/batch, /avoid/columns, /healthz against a bare route."""
    from app.tools.bench_http import run as bench

    bench(out=out, seconds=seconds, threads=threads, requests=requests, workers=workers,
          client_processes=client_processes)  # fmt: skip


@app.command()
def animate(
    run_dir: Annotated[Path, typer.Argument(help="output directory of swarmvo run --trajectories")],
    out: Annotated[Path, typer.Option(help="FILE.gif, or FILE.mp4 where ffmpeg is installed")],
    run_id: Annotated[
        str | None, typer.Option("--run", help="run id (default: the first recorded)")
    ] = None,
    fps: Annotated[int, typer.Option(help="frames per second of the file")] = 20,
    frames: Annotated[
        int, typer.Option(help="at most this many frames, spread over the run")
    ] = 300,
) -> None:
    """Write a recorded run as an animation (the console's playback, as a file)."""
    from app.scenarios.trajectories import TrajectoryError
    from app.tools.animate import AnimateError
    from app.tools.animate import animate as write_animation

    try:
        done = write_animation(run_dir, out, run_id=run_id, fps=fps, frames=frames)
    except (AnimateError, TrajectoryError) as exc:
        _fail(str(exc))
        return
    typer.echo(f"wrote {done['out']} ({done['frames']} frames, {done['seconds']:.1f} s, "
               f"run {done['run_id']})")  # fmt: skip


@app.command()
def monitor(
    listen: Annotated[
        str, typer.Option(help="HOST:PORT where the gateways send their beacons")
    ] = "127.0.0.1:14650",
    origin: Annotated[
        str | None, typer.Option(help="LAT,LON,ALT: geodetic beacons shown in local ENU [m]")
    ] = None,
    host: Annotated[
        str | None, typer.Option(help="console bind address (default 127.0.0.1)")
    ] = None,
    port: Annotated[int | None, typer.Option(help="console port (default 8000)")] = None,
) -> None:
    """Run the service with the live-swarm monitor on: open /ui/#/live."""
    import socket

    import uvicorn

    from app.service.main import create_app
    from app.service.settings import Settings
    from drivers.link.beacon import parse_address
    from drivers.link.frames import GeoOrigin

    try:
        addr = parse_address(listen, "--listen")
        if origin is not None:
            GeoOrigin.parse(origin)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(addr)  # fail here, in one line, rather than in the app's start-up
            except OSError as exc:
                raise ValueError(f"--listen: cannot listen on {listen}: {exc.strerror}") from None
        overrides: dict[str, Any] = {"monitor": listen, "monitor_origin": origin}
        if host is not None:
            overrides["host"] = host
        if port is not None:
            overrides["port"] = port
        settings = Settings(**overrides)
    except ValueError as exc:
        _fail(str(exc))
        return
    typer.echo(f"swarmvo: console at http://{settings.host}:{settings.port}/ui/#/live, "
               f"beacons on {listen}", err=True)  # fmt: skip
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info")


def main() -> None:
    import os

    try:
        app()
    except Exception as exc:  # a defect: one line for the user, the trace on request
        if os.environ.get("SWARMVO_DEBUG") == "1":
            raise
        typer.echo(f"swarmvo: internal error: {type(exc).__name__}: {exc} "
                   "(run with SWARMVO_DEBUG=1 for the traceback)", err=True)  # fmt: skip
        raise SystemExit(1) from None


if __name__ == "__main__":
    main()
