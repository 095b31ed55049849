"""Service settings from the environment (``SWARMVO_*``), read when the app is created.

Every limit that bounds the work of one request or job is here, so that an operator can
raise or lower it; the README's "Limits and settings" table lists them.
"""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from solver.option_table import METHODS, default


class Settings(BaseSettings):
    """Every field is read from ``SWARMVO_<NAME>`` (e.g. ``SWARMVO_TOKEN``)."""

    model_config = SettingsConfigDict(env_prefix="SWARMVO_", extra="ignore")

    host: str = Field("127.0.0.1", description="bind address; loopback unless exposed on purpose")
    port: int = Field(8000, ge=1, le=65535)
    http_workers: int = Field(
        1,
        ge=1,
        le=64,
        description="uvicorn worker processes answering requests (serve --workers); "
        "several share the port, the metrics and the job store",
    )
    token: str | None = Field(None, description="bearer token required on all but /healthz")
    max_body_bytes: int = Field(1_000_000, ge=1024, description="larger bodies get 413")
    header_timeout_s: float = Field(
        10.0, gt=0, le=600, description="a request line + headers slower than this: closed"
    )
    body_timeout_s: float = Field(
        10.0, gt=0, le=600, description="a body slower than this gets 408 (slow clients)"
    )
    max_neighbors: int = Field(1000, ge=1, description="neighbours + obstacles per /avoid")
    max_agents: int = Field(10000, ge=1, description="agents per /avoid/batch")
    max_avoid_work: float = Field(
        2e7, gt=0, description="/avoid: fallback candidates x (neighbours + obstacles + 1)"
    )
    max_batch_work: float = Field(
        2e8,
        gt=0,
        description="/avoid/batch: agents x fallback candidates x (neighbours + obstacles + 1)",
    )
    max_job_runs: int = Field(100000, ge=1, description="runs per scenario job")
    max_job_agent_steps: float = Field(
        1e11, gt=0, description="agent-steps x (neighbours + obstacles + 1) over a job's runs"
    )
    time_budget_ms: float = Field(50.0, gt=0, description="external solvers: answer by then")
    builtin_budget_ms: float = Field(
        1000.0, gt=0, description="built-in solver: answer stop (hover) if not done by then"
    )
    solver_threads: int = Field(4, ge=1, le=64, description="threads for external solvers")
    solver_processes: int = Field(
        default_factory=lambda: max(1, (os.cpu_count() or 2) - 1),
        ge=1,
        le=64,
        description="processes for heavy built-in selections (default: cores - 1)",
    )
    inline_agents: int = Field(
        1000, ge=0, description="/avoid/batch of at most this many agents is answered inline"
    )
    inline_bytes: int = Field(
        65536, ge=0, description="selection bodies larger than this wait for a process slot"
    )
    inline_work: float = Field(
        2e5, ge=0, description="requests of at most this work are answered inline (fast path)"
    )
    default_method: str = Field(default("method"), description="when a request names none")
    default_solver: str = Field(default("solver"), description="when a request names none")
    data_dir: Path = Field(Path("data"), description="job store (SQLite) and job files")
    workers: int | None = Field(None, ge=1, description="worker processes per job (default: cores)")
    max_running_jobs: int = Field(2, ge=1, le=64, description="jobs running at once; others queue")
    dask: str | None = Field(
        None, description="Dask scheduler address for jobs, e.g. tcp://host:8786"
    )
    record_agent_steps: float = Field(
        2e7,
        ge=0,
        description="jobs up to this many agents x steps record trajectories "
        "for the console's playback (about 25 bytes per agent-step in 2D); 0: never",
    )
    otel: bool = Field(
        False,
        description="FastAPI's native OpenTelemetry tracing and metrics (global providers); "
        "off by default: checking for them costs every request about 10 us",
    )
    monitor: str | None = Field(
        None, description="HOST:PORT to listen on for gateway beacons (console live swarm)"
    )
    monitor_origin: str | None = Field(
        None, description="LAT,LON,ALT: converts geodetic beacons to local ENU [m]"
    )

    @field_validator("monitor")
    @classmethod
    def _monitor(cls, v: str | None) -> str | None:
        from drivers.link.beacon import parse_address

        if v is not None:
            parse_address(v, "monitor")
        return v

    @field_validator("monitor_origin")
    @classmethod
    def _origin(cls, v: str | None) -> str | None:
        from drivers.link.frames import GeoOrigin

        if v is not None:
            GeoOrigin.parse(v)
        return v

    @field_validator("default_method")
    @classmethod
    def _method(cls, v: str) -> str:
        if v not in METHODS:
            raise ValueError(f"must be one of {', '.join(METHODS)}")
        return v
