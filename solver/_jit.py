"""numba's ``njit`` when numba is importable, else a no-op decorator.

The kernels in :mod:`solver._kernels` are written in the subset of Python that numba
compiles, so the same code runs (slowly) as plain Python where numba is missing, e.g.
on a board without an LLVM wheel. ``NUMBA_AVAILABLE`` says which one is in use.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

try:  # pragma: no cover - exercised implicitly
    if os.environ.get("SWARMVO_DISABLE_NUMBA") == "1":
        raise ImportError("disabled by SWARMVO_DISABLE_NUMBA=1")
    import numba

    NUMBA_AVAILABLE = True
    NUMBA_REASON = f"numba {numba.__version__}"

    def njit(*args: Any, **kwargs: Any) -> Any:
        kwargs.setdefault("cache", True)
        kwargs.setdefault("nogil", True)
        return numba.njit(*args, **kwargs)

except ImportError as exc:  # pragma: no cover - depends on the machine
    NUMBA_AVAILABLE = False
    NUMBA_REASON = f"numba not importable ({exc}); kernels run as plain Python"

    def njit(*args: Any, **kwargs: Any) -> Any:
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]

        def wrap(fn: Callable[..., Any]) -> Callable[..., Any]:
            return fn

        return wrap
