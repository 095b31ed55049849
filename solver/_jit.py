"""numba's ``njit`` when numba is importable, else a no-op decorator.

The kernels in :mod:`solver._kernels` and :mod:`solver._geom_kernels` are written in the
subset of Python that numba compiles, so the same code runs (slowly) as plain Python
where numba is missing. ``NUMBA_AVAILABLE`` says which one is in use; ``prange`` is numba's parallel range
(plain ``range`` without numba) for kernels compiled with ``parallel=True``. ``ticks()``
reads a clock inside a kernel: the CPU's time-stamp counter on x86-64 (its rate is
calibrated by the caller against ``time.perf_counter``), nanoseconds without numba, and
0 where ``TICK_COUNTER`` says there is none to read.

Compiled code is cached on disk. numba's cache does not notice when a function that a
cached kernel calls lives in another file and changes, so the cache directory is keyed
by a hash of all kernel sources (and the compile flags below): editing any kernel gives
a fresh cache. It lives under ``$SWARMVO_CACHE_DIR`` (default ``~/.cache/swarmvo``),
not in the installed package, which may be read-only.
"""

from __future__ import annotations

import hashlib
import os
import platform
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

_FLAGS = {"cache": True, "nogil": True, "error_model": "numpy"}
_KERNEL_FILES = (
    "_jit.py",
    "_kernels.py",
    "_geom_kernels.py",
    "_obstacle_kernels.py",
    "neighbors.py",
    "sim/_kernels.py",
    "steering.py",
)


def _cache_dir() -> str:
    here = Path(__file__).parent
    h = hashlib.sha256()
    for name in _KERNEL_FILES:
        h.update((here / name).read_bytes())
    base = os.environ.get("SWARMVO_CACHE_DIR") or os.path.join(
        os.path.expanduser("~"), ".cache", "swarmvo"
    )
    return os.path.join(base, "numba-" + h.hexdigest()[:16])


try:  # pragma: no cover - exercised implicitly
    if os.environ.get("SWARMVO_DISABLE_NUMBA") == "1":
        raise ImportError("disabled by SWARMVO_DISABLE_NUMBA=1")
    chosen = "NUMBA_CACHE_DIR" in os.environ  # the user's own directory, kept
    if not chosen:
        os.environ["NUMBA_CACHE_DIR"] = _cache_dir()
    import numba

    if not chosen:
        # numba imported before this module (a script's own ``import numba``) has read its
        # configuration already: without this, it would cache next to the sources,
        # under a key that does not see the other kernel files change.
        numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]  # type: ignore[attr-defined]

    NUMBA_AVAILABLE = True
    NUMBA_REASON = f"numba {numba.__version__}"
    prange = numba.prange

    def njit(*args: Any, **kwargs: Any) -> Any:
        for key, value in _FLAGS.items():
            kwargs.setdefault(key, value)
        if kwargs.get("parallel") and not args:
            # numba's disk cache keys a kernel by its function's name and line, not by its
            # flags: a parallel twin of a serial kernel must be a function of its own, or
            # whichever of the two compiles first is loaded for both.
            compile_parallel = numba.njit(**kwargs)
            return lambda fn: compile_parallel(_renamed(fn, "_parallel"))
        return numba.njit(*args, **kwargs)

    if platform.machine().lower() in ("x86_64", "amd64"):
        from llvmlite import ir
        from numba.core import cgutils
        from numba.core import types as nbtypes
        from numba.extending import intrinsic

        @intrinsic
        def _read_ticks(typingctx: Any) -> Any:
            def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
                fnty = ir.FunctionType(ir.IntType(64), [])
                fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
                return builder.call(fn, [])

            return nbtypes.int64(), codegen

        @njit
        def ticks() -> int:
            return _read_ticks()  # type: ignore[call-arg, no-any-return]

        TICK_COUNTER = True
    else:  # pragma: no cover - depends on the machine
        # llvm.readcyclecounter traps in user space on some architectures (AArch64).
        @njit
        def ticks() -> int:
            return 0

        TICK_COUNTER = False

    def _renamed(fn: Callable[..., Any], suffix: str) -> Callable[..., Any]:
        twin = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + suffix,
                                  fn.__defaults__, fn.__closure__)  # fmt: skip
        twin.__qualname__ = fn.__qualname__ + suffix
        twin.__module__ = fn.__module__
        twin.__doc__ = fn.__doc__
        return twin

except ImportError as exc:  # pragma: no cover - depends on the machine
    NUMBA_AVAILABLE = False
    NUMBA_REASON = f"numba not importable ({exc}); kernels run as plain Python"
    prange = range  # type: ignore[misc]
    TICK_COUNTER = True

    def ticks() -> int:
        return time.perf_counter_ns()

    def njit(*args: Any, **kwargs: Any) -> Any:
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]

        def wrap(fn: Callable[..., Any]) -> Callable[..., Any]:
            return fn

        return wrap
