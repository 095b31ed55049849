"""Service settings from the environment (``SWARMVO_*``), read when the app is created."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Environment variables: ``SWARMVO_HOST``, ``SWARMVO_PORT``, ``SWARMVO_TOKEN``,
    ``SWARMVO_MAX_BODY_BYTES``, ``SWARMVO_MAX_NEIGHBORS``."""

    model_config = SettingsConfigDict(env_prefix="SWARMVO_", extra="ignore")

    host: str = Field("127.0.0.1", description="bind address; loopback unless exposed on purpose")
    port: int = Field(8000, ge=1, le=65535)
    token: str | None = Field(None, description="bearer token required on all but /healthz")
    max_body_bytes: int = Field(1_000_000, ge=1024, description="larger bodies get 413")
    max_neighbors: int = Field(1000, ge=1, description="neighbours + obstacles per /avoid")
