"""The ROS 2 graph as the daemon sees it: every rmw_zenoh liveliness token of its domain,
kept current, so ``percept status`` can list who subscribes to each topic.

A liveliness subscriber on ``@ros2_lv/<domain>/**`` with history (the tokens alive when it
is declared arrive first, then each new one and each one that goes); tokens are parsed with
:func:`bus.ros2.parse_token`, and keys that are not rmw_zenoh tokens are counted and
ignored (the graph is input from the network: untrusted). At most ``MAX_ENTITIES`` are kept,
so a flood of tokens cannot grow the daemon without bound.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Any

import zenoh

from bus import ros2
from bus.ros2 import Token

__all__ = ["MAX_ENTITIES", "Ros2Graph"]

MAX_ENTITIES = 10_000


class Ros2Graph:
    """The entities of domain ``domain_id`` whose tokens are alive."""

    def __init__(self, session: zenoh.Session, domain_id: int) -> None:
        self.domain_id = domain_id
        self._entities: dict[str, Token] = {}
        self._lock = threading.Lock()
        self.ignored = 0          # keys that were no rmw_zenoh token, or over the limit
        self._subscriber = session.liveliness().declare_subscriber(
            f"{ros2.ADMIN_SPACE}/{domain_id}/**", self._on, history=True)

    def _on(self, sample: Any) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._entities.pop(key, None)
                return
            token = ros2.parse_token(key)
            if token is None or len(self._entities) >= MAX_ENTITIES:
                self.ignored += 1
                return
            self._entities[key] = token

    def entities(self) -> list[Token]:
        with self._lock:
            return list(self._entities.values())

    def subscribers(self) -> dict[str, list[str]]:
        """Per topic, the nodes (``<namespace>/<node>``) holding a subscription to it."""
        topics: dict[str, list[str]] = {}
        for token in self.entities():
            if token.kind == ros2.SUBSCRIPTION:
                node = f"{token.namespace.rstrip('/')}/{token.node}"
                topics.setdefault(token.topic, []).append(node)
        return {topic: sorted(nodes) for topic, nodes in sorted(topics.items())}

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._subscriber.undeclare()
