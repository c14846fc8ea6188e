"""Names under which in-process fake buses are served (``sim-i2c://name``, ...).

A fake bus's owner publishes it under a name; a driver opening ``scheme://name`` gets a
client handle from the owner. One :class:`Published` table per scheme.
"""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

from drivers.errors import DeviceNotFound

T = TypeVar("T")


class Published(Generic[T]):
    """Thread-safe name -> owner table of one URL scheme."""

    def __init__(self, scheme: str, what: str) -> None:
        self.scheme = scheme
        self.what = what            # "I2C bus", "SPI device": for messages
        self._owners: dict[str, T] = {}
        self._lock = threading.Lock()

    def add(self, name: str, owner: T) -> str:
        """Serve ``owner`` as ``scheme://name``; returns the URL."""
        with self._lock:
            if name in self._owners:
                raise ValueError(f"{self.scheme}://{name} is already published")
            self._owners[name] = owner
        return f"{self.scheme}://{name}"

    def remove(self, names: set[str]) -> None:
        with self._lock:
            for name in names:
                self._owners.pop(name, None)

    def owner(self, name: str) -> T:
        with self._lock:
            owner = self._owners.get(name)
            names = sorted(self._owners)
        if owner is None:
            raise DeviceNotFound(f"no simulated {self.what} {self.scheme}://{name} "
                                 f"(published: {', '.join(names) or 'none'})")
        return owner

    def names(self) -> tuple[str, ...]:
        with self._lock:
            return tuple(sorted(self._owners))


class PublishedOwner:
    """Mixin of a fake bus's owning handle: serves it under names of its scheme's table.

    The class sets ``_published`` (its :class:`Published` table); an instance sets
    ``_owner`` (this handle owns the bus) and ``_published_as`` (an empty set).
    """

    _published: Published
    _owner: bool
    _published_as: set[str]

    def publish(self, name: str) -> str:
        """Serve this bus as ``scheme://name`` until it is closed; returns the URL."""
        if not self._owner:
            raise RuntimeError(f"only the owner of a {self._published.what} can publish it")
        url = self._published.add(name, self)
        self._published_as.add(name)
        return url

    def unpublish(self) -> None:
        """Stop serving every name this bus was published under."""
        names, self._published_as = self._published_as, set()
        self._published.remove(names)
