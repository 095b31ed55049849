"""Which backends exist, which are available here (and why not), and what ``auto`` picks."""

from __future__ import annotations

from functools import cache, lru_cache
from typing import Any

from ..constraints import speed_polytope
from .base import POLY_FACETS, Backend
from .clarabel_ import ClarabelSocBackend
from .cvxpy_ import CvxpyBackend
from .daqp_ import DaqpBackend
from .exact import ExactBackend
from .qpsolvers_ import QPSOLVERS_BACKENDS, QpsolversBackend

#: Modes that are not a QP backend: ``auto`` resolves to one; ``grid`` skips the QP and
#: searches the candidate grid first (the source report's approach, exact VO test).
SPECIAL = ("auto", "grid")


@cache
def _poly_text() -> str:
    loss2 = 100 * (1 - speed_polytope(2, POLY_FACETS[2])[1])
    loss3 = 100 * (1 - speed_polytope(3, POLY_FACETS[3])[1])
    return (
        f"inscribed polytope, {POLY_FACETS[2]}-gon 2D / {POLY_FACETS[3]} facets 3D "
        f"(speed loss up to {loss2:.2f}% / {loss3:.2f}%)"
    )


@lru_cache(maxsize=1)
def backends() -> dict[str, Backend]:
    items: list[Backend] = [ExactBackend(), DaqpBackend(), ClarabelSocBackend(), CvxpyBackend()]
    items += [QpsolversBackend(name) for name in QPSOLVERS_BACKENDS]
    return {b.name: b for b in sorted(items, key=lambda b: b.rank)}


@cache
def availability(name: str) -> tuple[bool, str]:
    try:
        return backends()[name].availability()
    except Exception as exc:  # a broken optional install must not break the listing
        return False, f"{type(exc).__name__}: {exc}"


def names() -> tuple[str, ...]:
    return SPECIAL + tuple(backends())


def check_name(name: str) -> str:
    if name not in names():
        raise ValueError(f"options.solver: unknown solver {name!r}; one of {', '.join(names())}")
    return name


def resolve(name: str) -> Backend | None:
    """The backend for ``name`` (None for ``grid``); ValueError if unknown or unavailable."""
    check_name(name)
    if name == "grid":
        return None
    if name == "auto":
        return auto()
    ok, why = availability(name)
    if not ok:
        raise ValueError(f"options.solver: {name!r} is not available here: {why}")
    return backends()[name]


def auto() -> Backend:
    """The fastest available backend; every backend supports every constraint kind
    (pure-QP ones through polytopes), and the exact one is always available."""
    for b in backends().values():
        if availability(b.name)[0]:
            return b
    return backends()["exact"]  # pragma: no cover - exact is always available


def describe() -> list[dict[str, Any]]:
    """One row per solver for ``swarmvo solvers`` and ``GET /solvers``."""
    rows: list[dict[str, Any]] = []
    for b in backends().values():
        ok, why = availability(b.name)
        rows.append(
            {
                "name": b.name,
                "available": ok,
                "reason": why,
                "speed_limit": "exact ball (SOCP)" if b.exact_ball else _poly_text(),
                "supports": [
                    "halfspaces",
                    "speed",
                    "acceleration",
                    "vertical",
                    "altitude",
                    "weights",
                ],
                "tolerance": b.tolerance,
                "description": b.description,
            }
        )
    rows.append(
        {
            "name": "grid",
            "available": True,
            "reason": "built in",
            "speed_limit": "exact ball (candidates inside it)",
            "supports": ["halfspaces", "speed", "acceleration", "vertical", "altitude", "weights"],
            "tolerance": None,
            "description": "grid search first (exact truncated-VO test), then the exact QP",
        }
    )
    rows.append(
        {
            "name": "auto",
            "available": True,
            "reason": f"resolves to {auto().name}",
            "speed_limit": "as resolved",
            "supports": ["halfspaces", "speed", "acceleration", "vertical", "altitude", "weights"],
            "tolerance": None,
            "description": "the fastest available backend",
        }
    )
    return rows
