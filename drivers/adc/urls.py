"""URL handlers for bus specs (``scheme://name``), as pyserial's ``serial_for_url`` has them:
a twin registers its scheme, a driver opens ``scheme://name`` like a device path."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Generic, TypeVar

from drivers.errors import DeviceNotFound

T = TypeVar("T")


class UrlHandlers(Generic[T]):
    """Thread-safe table of scheme -> ``factory(name)``."""

    def __init__(self, what: str) -> None:
        self.what = what            # "I2C bus", "SPI device": for messages
        self._handlers: dict[str, Callable[[str], T]] = {}
        self._lock = threading.Lock()

    def register(self, scheme: str, factory: Callable[[str], T]) -> None:
        """Serve ``scheme://name`` specs with ``factory(name)`` (replaces an earlier one)."""
        with self._lock:
            self._handlers[scheme] = factory

    def unregister(self, scheme: str) -> None:
        with self._lock:
            self._handlers.pop(scheme, None)

    def open(self, spec: str) -> T:
        """``factory(name)`` for ``scheme://name``; DeviceNotFound for an unknown scheme."""
        scheme, _, name = spec.partition("://")
        with self._lock:
            handler = self._handlers.get(scheme)
            known = sorted(self._handlers)
        if handler is None:
            schemes = ", ".join(f"{s}://" for s in known) or "none registered"
            raise DeviceNotFound(f"no {self.what} handler for {spec!r} (known: {schemes})")
        return handler(name)
