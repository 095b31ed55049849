"""Prometheus metrics of the service (its own registry: one per app).

With several workers (``swarmvo serve --workers N``) each worker counts into the files of
prometheus_client's multiprocess mode (``PROMETHEUS_MULTIPROC_DIR``, a fresh directory
per run that ``serve`` creates and removes), and ``/metrics`` from any worker sums them.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.multiprocess import MultiProcessCollector

LATENCY_BUCKETS = (
    0.0001,
    0.00025,
    0.0005,
    0.001,
    0.002,
    0.005,
    0.01,
    0.025,
    0.05,
    0.1,
    0.5,
    1.0,
    5.0,
)
SOLVE_BUCKETS = (5e-6, 1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 5e-3, 1e-2, 0.1, 1.0)


#: Set (by ``swarmvo serve --workers N``) before the workers import prometheus_client.
MULTIPROC_ENV = "PROMETHEUS_MULTIPROC_DIR"


class Metrics:
    def __init__(self, job_counts: Callable[[], dict[str, int]] | None = None) -> None:
        self.registry = CollectorRegistry()
        self.shared = os.environ.get(MULTIPROC_ENV)
        self.requests = Counter("swarmvo_requests_total", "HTTP requests", ["route", "method", "code"],
                                registry=self.registry)  # fmt: skip
        self.latency = Histogram("swarmvo_request_seconds", "HTTP request latency", ["route"],
                                 buckets=LATENCY_BUCKETS, registry=self.registry)  # fmt: skip
        self.answers = Counter("swarmvo_answers_total", "velocity answers by status", ["status"],
                               registry=self.registry)  # fmt: skip
        self.solve = Histogram("swarmvo_solve_seconds", "selection time of one /avoid answer",
                               buckets=SOLVE_BUCKETS, registry=self.registry)  # fmt: skip
        if job_counts is not None:
            self.registry.register(_JobCollector(job_counts))

        self._job_counts = job_counts
        # Each label set's child, looked up once (prometheus_client's labels() validates
        # and locks on every call: a few µs per request that a dict lookup saves).
        self._children: dict[tuple[str, ...], Any] = {}

    def child(self, metric: str, *labels: str) -> Any:
        """``getattr(self, metric).labels(*labels)``, cached per label set."""
        key = (metric, *labels)
        found = self._children.get(key)
        if found is None:
            found = self._children[key] = getattr(self, metric).labels(*labels)
        return found

    def render(self) -> bytes:
        if not self.shared:
            return generate_latest(self.registry)
        # Every worker's values (this worker's are in the same files).
        merged = CollectorRegistry()
        MultiProcessCollector(merged, self.shared)
        if self._job_counts is not None:
            merged.register(_JobCollector(self._job_counts))
        return generate_latest(merged)


class _JobCollector:
    def __init__(self, counts: Callable[[], dict[str, int]]) -> None:
        self.counts = counts

    def collect(self) -> Any:
        g = GaugeMetricFamily("swarmvo_jobs", "scenario jobs by state", labels=["state"])
        for state, n in self.counts().items():
            g.add_metric([state], n)
        yield g


class RequestMetrics:
    """ASGI middleware: count and time every request by its route template."""

    def __init__(self, app: Any, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        code = [500]

        async def send_wrapper(message: Any) -> None:
            if message["type"] == "http.response.start":
                code[0] = message["status"]
                # Server-side time up to the response start (W3C Server-Timing) [ms].
                dur = (time.perf_counter() - t0) * 1e3
                headers = list(message.get("headers", ()))
                headers.append((b"server-timing", f"app;dur={dur:.3f}".encode()))
                message = {**message, "headers": headers}
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            path = getattr(route, "path", None) or "unmatched"
            self.metrics.child("requests", path, scope.get("method", ""), str(code[0])).inc()
            self.metrics.child("latency", path).observe(time.perf_counter() - t0)
