"""``swarmvo bench http``: the service under load on loopback.

Starts ``swarmvo serve`` in its own process (one uvicorn worker), then drives it with
stdlib ``http.client`` keep-alive connections (a light client: its own cost stays out of
the server-side figures, which come from the ``Server-Timing`` header):

* ``/avoid`` with 10 neighbours, one connection, sequential: latency p50/p99;
* ``/avoid`` with 10 neighbours, ``--threads`` connections for ``--seconds``: throughput,
  against that service and against ``swarmvo serve --workers N`` (``--workers``, default
  2); the client threads (keep-alive sockets sending prepared request bytes and reading
  each answer by its content-length: a client lighter than ``http.client``) are spread
  over ``--client-processes`` processes so that the client's own GIL does not cap the
  figure;
* ``/avoid/batch`` with 1000 agents: latency;
* ``/avoid/columns`` with 10,000 agents, JSON and msgpack (raw float64 columns): the
  server-side time beyond the selection itself, per agent;
* ``/healthz`` against a bare FastAPI + uvicorn route (``GET /bare`` of an app with no
  middleware, dependency or router, same uvicorn defaults) in a second process.

Writes ``http.json`` and ``http.md`` under the output directory.
"""

from __future__ import annotations

import http.client
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.tools.bench_solvers import machine


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


def avoid_body(rng: np.random.Generator, neighbors: int = 10) -> bytes:
    nbs: list[dict[str, Any]] = []
    while len(nbs) < neighbors:
        p = rng.uniform(-12, 12, 2)
        if np.linalg.norm(p) > 2.0:
            nbs.append(
                {"position": p.tolist(), "velocity": rng.uniform(-1, 1, 2).tolist(), "radius": 0.5}
            )
    return json.dumps({
        "agent": {"position": [0, 0], "velocity": [1, 0], "preferred_velocity": [1, 0.2],
                  "radius": 0.5, "max_speed": 2},
        "neighbors": nbs,
    }).encode()  # fmt: skip


def batch_body(rng: np.random.Generator, n: int = 1000) -> bytes:
    side = int(np.ceil(np.sqrt(n)))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n] * 5.0
    pos = g + rng.uniform(-1, 1, g.shape)
    pref = rng.normal(size=(n, 2))
    pref /= np.linalg.norm(pref, axis=1, keepdims=True)
    agents = [{"id": i, "position": pos[i].tolist(), "velocity": pref[i].tolist(),
               "preferred_velocity": pref[i].tolist(), "radius": 1.0, "max_speed": 2.0}
              for i in range(n)]  # fmt: skip
    return json.dumps({"agents": agents, "options": {"time_horizon": 5.0}}).encode()


BARE_APP = (
    "import sys, uvicorn\n"
    "from fastapi import FastAPI\n"
    "app = FastAPI()\n"
    "@app.get('/bare')\n"
    "async def bare():\n"
    "    return {'status': 'ok', 'version': '0'}\n"
    "uvicorn.run(app, host='127.0.0.1', port=int(sys.argv[1]), log_level='warning')\n"
)


def _request(
    conn: http.client.HTTPConnection,
    path: str,
    body: bytes | None,
    content_type: str = "application/json",
) -> tuple[float, float, int]:
    t0 = time.perf_counter()
    if body is None:
        conn.request("GET", path)
    else:
        conn.request("POST", path, body=body, headers={"Content-Type": content_type})
    r = conn.getresponse()
    r.read()
    rtt = (time.perf_counter() - t0) * 1e3
    st = r.getheader("server-timing", "app;dur=nan")
    server = float(st.split("dur=")[1])
    return rtt, server, r.status


def _post(
    conn: http.client.HTTPConnection, path: str, body: bytes, ctype: str
) -> tuple[float, float, bytes]:
    """POST; (round trip [ms], Server-Timing [ms], body)."""
    t0 = time.perf_counter()
    conn.request("POST", path, body=body, headers={"Content-Type": ctype})
    r = conn.getresponse()
    data = r.read()
    rtt = (time.perf_counter() - t0) * 1e3
    if r.status != 200:
        raise RuntimeError(f"{path}: HTTP {r.status}: {data[:200]!r}")
    return rtt, float(r.getheader("server-timing", "app;dur=nan").split("dur=")[1]), data


def columns_bodies(rng: np.random.Generator, n: int = 10_000) -> tuple[bytes, bytes]:
    """The same swarm (5 m lattice) as JSON columns and as msgpack raw float64 columns."""
    import msgpack

    side = int(np.ceil(np.sqrt(n)))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n] * 5.0
    P = g + rng.uniform(-1, 1, g.shape)
    VP = rng.normal(size=(n, 2))
    VP /= np.linalg.norm(VP, axis=1, keepdims=True)
    opts = {"time_horizon": 5.0}
    js = json.dumps({"positions": P.tolist(), "velocities": VP.tolist(),
                     "preferred_velocities": VP.tolist(), "radii": 1.0, "max_speeds": 2.0,
                     "options": opts}).encode()  # fmt: skip
    le = "<f8"
    mp = msgpack.packb({"dimension": 2, "positions": P.astype(le).tobytes(),
                        "velocities": VP.astype(le).tobytes(),
                        "preferred_velocities": VP.astype(le).tobytes(), "radii": 1.0,
                        "max_speeds": 2.0, "options": opts})  # fmt: skip
    return js, mp


def _wait_up(port: int, path: str, proc: subprocess.Popen[bytes]) -> None:
    t0 = time.time()
    while True:
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
            c.request("GET", path)
            if c.getresponse().status == 200:
                return
        except OSError:
            pass
        if time.time() - t0 > 60 or proc.poll() is not None:
            raise RuntimeError(f"the server for {path} did not start")
        time.sleep(0.1)


def _get_latency(port: int, path: str, requests: int) -> dict[str, float]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    for _ in range(200):
        _request(conn, path, None)
    rtt = []
    for _ in range(requests):
        a, _, code = _request(conn, path, None)
        if code != 200:
            raise RuntimeError(f"{path}: HTTP {code}")
        rtt.append(a)
    return _pct(rtt)


def _columns(port: int, rng: np.random.Generator, repeat: int = 15) -> dict[str, Any]:
    """/avoid/columns with 10,000 agents: round trip, server time, and the server time
    beyond the selection (neighbours, rows, solve: reported in the answer) per agent."""
    js, mp = columns_bodies(rng)
    out: dict[str, Any] = {}
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    for kind, body, ctype in (
        ("json", js, "application/json"),
        ("msgpack", mp, "application/msgpack"),
    ):
        rtt, server, over, sel = [], [], [], []
        for k in range(repeat + 2):
            a, s, data = _post(conn, "/avoid/columns", body, ctype)
            if kind == "json":
                ans = json.loads(data)
            else:
                import msgpack

                ans = msgpack.unpackb(data)
            used = (ans["neighbor_us"] + ans["build_us"] + ans["solve_us"]) / 1e3
            if k >= 2:  # the first two warm up
                rtt.append(a)
                server.append(s)
                sel.append(used)
                over.append((s - used) * 1e3 / 10_000)
        out[kind] = {"agents": 10_000, "requests": repeat, "body_bytes": len(body),
                     "client_ms": _pct(rtt), "server_ms": _pct(server),
                     "selection_ms_p50": float(np.median(sel)),
                     "overhead_us_per_agent_p50": float(np.median(over))}  # fmt: skip
    return out


CLIENT = (
    "import json, socket, sys, threading, time\n"
    "port, threads, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])\n"
    "start = float(sys.argv[4])  # wall clock, the same for every client process\n"
    "bodies = [b.encode() for b in json.loads(sys.stdin.read())]\n"
    "reqs = [b'POST /avoid HTTP/1.1\\r\\nHost: 127.0.0.1\\r\\nContent-Type: application/json\\r\\n'\n"
    "        b'Content-Length: ' + str(len(b)).encode() + b'\\r\\n\\r\\n' + b for b in bodies]\n"
    "counts = [0] * threads\n"
    "stop = start + seconds\n"
    "def work(k):\n"
    "    s = socket.create_connection(('127.0.0.1', port))\n"
    "    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)\n"
    "    i, buf = k, b''\n"
    "    while time.time() < start:\n"
    "        time.sleep(0.001)\n"
    "    while time.time() < stop:\n"
    "        s.sendall(reqs[i % len(reqs)])\n"
    "        while b'\\r\\n\\r\\n' not in buf:\n"
    "            buf += s.recv(65536)\n"
    "        head, _, buf = buf.partition(b'\\r\\n\\r\\n')\n"
    "        if not head.startswith(b'HTTP/1.1 200'): raise SystemExit(head[:80])\n"
    "        n = int(head.lower().split(b'content-length:')[1].split(b'\\r\\n')[0])\n"
    "        while len(buf) < n:\n"
    "            buf += s.recv(65536)\n"
    "        buf = buf[n:]\n"
    "        counts[k] += 1; i += 1\n"
    "ts = [threading.Thread(target=work, args=(k,)) for k in range(threads)]\n"
    "[t.start() for t in ts]; [t.join() for t in ts]\n"
    "print(json.dumps({'requests': sum(counts), 'late': time.time() - stop}))\n"
)


def _throughput(
    port: int, bodies: list[bytes], seconds: float, threads: int, processes: int
) -> dict[str, Any]:
    """/avoid requests per second from ``threads`` keep-alive connections spread over
    ``processes`` client processes, all counting over the same ``seconds`` of wall clock."""
    per = [threads // processes + (1 if k < threads % processes else 0) for k in range(processes)]
    payload = json.dumps([b.decode() for b in bodies])
    start = time.time() + 3.0  # every client process started and fed by then
    procs = [subprocess.Popen([sys.executable, "-c", CLIENT, str(port), str(n), str(seconds),
                               repr(start)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True)
             for n in per if n > 0]  # fmt: skip
    for p in procs:  # all fed before any is waited for: they run at once
        assert p.stdin is not None
        p.stdin.write(payload)
        p.stdin.close()
    total = 0
    for p in procs:
        assert p.stdout is not None
        out = p.stdout.read()
        if p.wait(seconds + 60) != 0 or time.time() < start:
            raise RuntimeError(f"a client process failed (exit {p.returncode})")
        total += json.loads(out)["requests"]
    return {"threads": threads, "client_processes": len(procs), "seconds": seconds,
            "requests": total, "requests_per_s": total / seconds}  # fmt: skip


def _pct(a: list[float]) -> dict[str, float]:
    x = np.asarray(a)
    return {
        "p50": float(np.percentile(x, 50)),
        "p99": float(np.percentile(x, 99)),
        "mean": float(x.mean()),
    }


def run(
    out: Path,
    seconds: float = 5.0,
    threads: int = 8,
    requests: int = 3000,
    workers: int = 2,
    client_processes: int = 2,
) -> dict[str, Any]:
    from rich.console import Console
    from rich.table import Table

    port = _free_port()
    bare_port = _free_port()
    # Room for the 10,000-agent JSON columns (about 1.3 MB).
    env = dict(os.environ, SWARMVO_DATA_DIR=tempfile.mkdtemp(prefix="swarmvo-bench-"),
               SWARMVO_MAX_BODY_BYTES="16000000", SWARMVO_MAX_AGENTS="20000")  # fmt: skip
    env.pop("SWARMVO_TOKEN", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    bare = subprocess.Popen([sys.executable, "-c", BARE_APP, str(bare_port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    load_before = os.getloadavg()
    try:
        _wait_up(port, "/healthz", proc)
        _wait_up(bare_port, "/bare", bare)
        baseline: dict[str, Any] = {
            "healthz_ms": _get_latency(port, "/healthz", requests),
            "bare_ms": _get_latency(bare_port, "/bare", requests),
        }
        baseline["ratio_p50"] = baseline["healthz_ms"]["p50"] / baseline["bare_ms"]["p50"]
        bare.terminate()
        rng = np.random.default_rng(7)
        bodies = [avoid_body(rng) for _ in range(64)]
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        for b in bodies:  # warm-up
            _request(conn, "/avoid", b)
        rtt, server = [], []
        for i in range(requests):
            a, s, code = _request(conn, "/avoid", bodies[i % len(bodies)])
            assert code == 200
            rtt.append(a)
            server.append(s)
        sequential: dict[str, Any] = {
            "requests": requests,
            "client_ms": _pct(rtt),
            "server_ms": _pct(server),
        }

        throughput = _throughput(port, bodies, seconds, threads, client_processes)
        elapsed = throughput["seconds"]

        big = batch_body(rng)
        # A fresh connection: the server closes idle keep-alive ones after 5 s.
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        for _ in range(3):
            _request(conn, "/avoid/batch", big)
        brtt, bserver = [], []
        for _ in range(30):
            a, s, code = _request(conn, "/avoid/batch", big)
            assert code == 200
            brtt.append(a)
            bserver.append(s)
        batch: dict[str, Any] = {
            "agents": 1000,
            "requests": 30,
            "client_ms": _pct(brtt),
            "server_ms": _pct(bserver),
        }
        columns = _columns(port, rng)
        proc.terminate()
        proc.wait(10)
        # The same service with several workers: throughput, then one connection's latency.
        multi = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--workers",
             str(workers)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            _wait_up(port, "/healthz", multi)
            time.sleep(2.0)  # every worker up (the first answers /healthz before the last)
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
            for b in bodies:
                _request(conn, "/avoid", b)
            workers_tp = _throughput(port, bodies, seconds, threads, client_processes)
            # A fresh connection: the server closes idle keep-alive ones after 5 s.
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
            for b in bodies:
                _request(conn, "/avoid", b)
            mrtt = [_request(conn, "/avoid", bodies[i % len(bodies)])[0]
                    for i in range(min(requests, 1000))]  # fmt: skip
            workers_tp["workers"] = workers
            workers_tp["sequential_client_ms"] = _pct(mrtt)
        finally:
            multi.terminate()
            multi.wait(20)
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait(10)
        if bare.poll() is None:
            bare.terminate()
        bare.wait(10)
    result: dict[str, Any] = {
        "command": f"swarmvo bench http --seconds {seconds} --threads {threads} --requests "
        f"{requests} --workers {workers} --client-processes {client_processes}",
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "avoid_sequential": sequential,
        "avoid_throughput": throughput,
        "avoid_throughput_workers": workers_tp,
        "avoid_batch_1000": batch,
        "avoid_columns_10000": columns,
        "healthz_vs_bare": baseline,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
    }
    table = Table(title=f"swarmvo bench http (loopback; one uvicorn worker, then {workers})")
    for col in ("measure", "p50 ms", "p99 ms", "other"):
        table.add_column(col)
    table.add_row(
        "/avoid, 10 neighbours, server-side",
        f"{sequential['server_ms']['p50']:.3f}",
        f"{sequential['server_ms']['p99']:.3f}",
        f"{requests} sequential",
    )
    table.add_row(
        "/avoid, 10 neighbours, round trip",
        f"{sequential['client_ms']['p50']:.3f}",
        f"{sequential['client_ms']['p99']:.3f}",
        "stdlib client, keep-alive",
    )
    table.add_row(
        "/avoid throughput",
        "",
        "",
        f"{throughput['requests_per_s']:.0f} req/s with {threads} threads",
    )
    table.add_row(
        f"/avoid throughput, --workers {workers}",
        f"{workers_tp['sequential_client_ms']['p50']:.3f}",
        f"{workers_tp['sequential_client_ms']['p99']:.3f}",
        f"{workers_tp['requests_per_s']:.0f} req/s with {threads} threads",
    )
    table.add_row(
        "/avoid/batch, 1000 agents, server-side",
        f"{batch['server_ms']['p50']:.2f}",
        f"{batch['server_ms']['p99']:.2f}",
        "",
    )
    table.add_row("/avoid/batch, 1000 agents, round trip", f"{batch['client_ms']['p50']:.2f}",
                  f"{batch['client_ms']['p99']:.2f}", "")  # fmt: skip
    for kind in ("json", "msgpack"):
        c = columns[kind]
        table.add_row(f"/avoid/columns, 10,000 agents, {kind}, server-side",
                      f"{c['server_ms']['p50']:.2f}", f"{c['server_ms']['p99']:.2f}",
                      f"overhead {c['overhead_us_per_agent_p50']:.2f} µs/agent beyond the selection")  # fmt: skip
    table.add_row("/healthz round trip", f"{baseline['healthz_ms']['p50']:.3f}",
                  f"{baseline['healthz_ms']['p99']:.3f}",
                  f"{baseline['ratio_p50']:.2f}× a bare FastAPI route")  # fmt: skip
    table.add_row("bare FastAPI route round trip", f"{baseline['bare_ms']['p50']:.3f}",
                  f"{baseline['bare_ms']['p99']:.3f}", "")  # fmt: skip
    Console().print(table)
    out.mkdir(parents=True, exist_ok=True)
    (out / "http.json").write_text(json.dumps(result, indent=2) + "\n")
    m = result["machine"]
    md = [
        "# HTTP benchmark", "",
        f"`{result['command']}` on {m['cpu']} ({m['cores']} cores), {result['date']}. One uvicorn worker "
        "(uvloop, httptools) in its own process, then the same service with "
        f"`swarmvo serve --workers {workers}` for the `--workers` rows. Latency: a stdlib "
        "`http.client` keep-alive connection, one request at a time. Throughput: keep-alive "
        f"sockets sending prepared request bytes, in threads spread over {client_processes} "
        "client processes. Server-side: the `Server-Timing` header (request in to response "
        "start).", "",
        "| measure | p50 ms | p99 ms | |", "|---|---:|---:|---|",
        f"| `/avoid`, 10 neighbours, server-side | {sequential['server_ms']['p50']:.3f} | {sequential['server_ms']['p99']:.3f} | {requests} sequential requests |",
        f"| `/avoid`, 10 neighbours, round trip | {sequential['client_ms']['p50']:.3f} | {sequential['client_ms']['p99']:.3f} | |",
        f"| `/avoid` throughput, 1 worker | | | {throughput['requests_per_s']:.0f} requests/s, {threads} client threads, {elapsed:.1f} s |",
        f"| `/avoid` throughput, `--workers {workers}` | | | {workers_tp['requests_per_s']:.0f} requests/s, {threads} client threads, {elapsed:.1f} s |",
        f"| `/avoid`, 10 neighbours, round trip, `--workers {workers}` | {workers_tp['sequential_client_ms']['p50']:.3f} | {workers_tp['sequential_client_ms']['p99']:.3f} | one connection, after the throughput phase |",
        f"| `/avoid/batch`, 1000 agents, server-side | {batch['server_ms']['p50']:.2f} | {batch['server_ms']['p99']:.2f} | 30 requests |",
        f"| `/avoid/batch`, 1000 agents, round trip | {batch['client_ms']['p50']:.2f} | {batch['client_ms']['p99']:.2f} | |",
        *(f"| `/avoid/columns`, 10,000 agents, {k}, server-side | {columns[k]['server_ms']['p50']:.2f} | "
          f"{columns[k]['server_ms']['p99']:.2f} | {columns[k]['overhead_us_per_agent_p50']:.2f} µs per agent "
          f"beyond the selection ({columns[k]['selection_ms_p50']:.2f} ms); round trip p50 "
          f"{columns[k]['client_ms']['p50']:.2f} ms, body {columns[k]['body_bytes'] / 1e6:.2f} MB |"
          for k in ("json", "msgpack")),
        f"| `/healthz` round trip | {baseline['healthz_ms']['p50']:.3f} | {baseline['healthz_ms']['p99']:.3f} | "
        f"{baseline['ratio_p50']:.2f}× the bare route at p50 |",
        f"| bare FastAPI + uvicorn `GET` round trip | {baseline['bare_ms']['p50']:.3f} | {baseline['bare_ms']['p99']:.3f} | "
        "no middleware, dependency or router |",
        "",
        f"The machine was shared with other work while this ran (load average {load_before[0]:.1f} "
        f"before, {result['load_average_after'][0]:.1f} after, on {m['cores']} cores).",
        "",
    ]  # fmt: skip
    (out / "http.md").write_text("\n".join(md))
    return result
