"""Commands beyond the daemon's own (run, sim, echo, status, worker), one module each.

Every module here with a ``register(sub, tools)`` function is a ``percept`` command:
``register`` adds its parser to ``sub`` (the CLI's subparsers) with ``tools.command(sub,
name, summary, description)``, gives it ``--config`` and ``--listen`` with
``tools.add_connect(parser)`` where it talks to a daemon (``tools.add_listen(parser,
tool=False)`` where it stands in for one), and sets ``func``: a function of the
parsed arguments returning the exit status (0 success, 1 runtime failure, 2 bad command line
or config), which loads the config with ``tools.load(args.config, args.listen)`` and may
install ``tools.install_signals(stop_event)`` for SIGINT/SIGTERM. Modules are found by
:func:`register_all` (sorted by name), so adding a command touches no other file.
"""

from __future__ import annotations

import importlib
import pkgutil
from types import SimpleNamespace
from typing import Any

__all__ = ["register_all"]


def register_all(sub: Any, tools: SimpleNamespace) -> list[str]:
    """Register every command module of this package; returns their names."""
    names = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub, tools)
            names.append(info.name)
    return names
