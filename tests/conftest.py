import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"


def load_cases(dim: int) -> list[dict]:
    return json.loads((DATA / f"orca-rvo2-cases-{dim}d.json").read_text())["cases"]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
