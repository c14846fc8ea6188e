"""Loops compiled with numba on first use, shared by the camera twin's kernels.

:func:`lazy_kernel` wraps a plain Python function and its numba signature in a getter that
compiles it (or loads it from numba's cache: ``__pycache__`` beside the module, or
``NUMBA_CACHE_DIR``) the first time it is asked for, once per process, and returns None where
numba is missing or cannot compile for the platform, so the caller falls back to numpy.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

log = logging.getLogger("percept.sims.video")

__all__ = ["lazy_kernel"]


def lazy_kernel(function: Callable[..., Any], signature: str | Callable[[Any], Any], what: str,
                fastmath: bool = False, helpers: Sequence[Callable[..., Any]] = ()
                ) -> Callable[[], Callable[..., Any] | None]:
    """A getter of ``function`` compiled for ``signature`` (nogil, no bounds checks, numpy's
    error model; ``fastmath`` only where the result need not match numpy's bit for bit);
    ``what`` names it in the warning logged if it cannot be compiled. ``signature``: numba's
    signature string, or a function of the ``numba`` module returning the signature (for
    types a string cannot name, such as read-only arrays). ``helpers``: plain functions
    ``function`` calls by name, compiled alongside (with the same options) and bound in its
    module's namespace under their own names, so kernels can share an inner routine."""
    lock = threading.Lock()
    compiled: list[Callable[..., Any] | None] = []

    def compile_it() -> Callable[..., Any] | None:
        try:
            import numba
        except ImportError:  # pragma: no cover - numba is a dependency
            return None
        sig = signature if isinstance(signature, str) else signature(numba)
        options = {"nogil": True, "boundscheck": False, "error_model": "numpy",
                   "fastmath": fastmath}
        for helper in helpers:          # jitted, in the namespace the kernel resolves from
            function.__globals__[helper.__name__] = numba.njit(**options)(helper)
        try:
            try:
                return numba.njit(sig, cache=True, **options)(function)
            except RuntimeError:      # no cache location: compile in this process only
                return numba.njit(sig, **options)(function)
        except Exception:  # pragma: no cover - a platform numba cannot compile for
            log.warning("numba could not compile %s; using numpy", what, exc_info=True)
            return None

    def kernel() -> Callable[..., Any] | None:
        if compiled:
            return compiled[0]
        with lock:
            if not compiled:
                compiled.append(compile_it())
        return compiled[0]

    kernel.__doc__ = (f"The compiled {function.__name__} ({what}), compiled or loaded from "
                      "the cache on the first call; None where numba cannot compile it.")
    return kernel
