"""Named scenarios: every ``dmpc run NAME`` is ``scenarios.run(NAME)``.

Scenario modules in this package register themselves on import; all of them
are imported here, so :func:`names` lists every scenario.
"""

from __future__ import annotations

import importlib
import pkgutil

from .registry import Scenario, get, names, register, run

for _module in pkgutil.iter_modules(__path__):
    if _module.name != "registry" and not _module.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_module.name}")

__all__ = ["Scenario", "get", "names", "register", "run"]
