"""An adversarial pass over the service's fast paths (HeavyGate, BodyLimit, Shortcuts):
the same request answers the same whichever path it takes (declared length or chunked,
small or large), as the route answers it."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from app.service.main import create_app
from app.service.settings import Settings

AGENT = {"position": [0.0, 0.0], "velocity": [1.0, 0.0], "preferred_velocity": [1.0, 0.0],
         "radius": 0.5, "max_speed": 2.0}  # fmt: skip
AVOID = {"agent": AGENT, "neighbors": [{"position": [3.0, 0.0], "velocity": [-1.0, 0.0],
                                        "radius": 0.5}]}  # fmt: skip


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    cfg = Settings(data_dir=tmp_path_factory.mktemp("adv"), solver_processes=1)
    with TestClient(create_app(cfg)) as c:
        yield c


def _chunked(raw: bytes):
    """A body without a content-length (httpx sends a generator chunked)."""
    yield raw[:10]
    yield raw[10:]


@pytest.mark.parametrize("ctype", ["text/plain", "application/x-www-form-urlencoded"])
def test_a_chunked_body_of_another_type_is_refused_as_a_sized_one_is(client, ctype):
    raw = json.dumps(AVOID).encode()
    sized = client.post("/avoid", content=raw, headers={"content-type": ctype})
    chunked = client.post("/avoid", content=_chunked(raw), headers={"content-type": ctype})
    assert sized.status_code == 422, sized.text
    assert (chunked.status_code, chunked.json()) == (sized.status_code, sized.json())
