"""Plugins named by import path in a scenario: task packages, worlds, oracles, drawings.

Every process finds a task's parts through the scenario, never by a name written in
its own code; a failed import is a :class:`ConfigError` naming the scenario field.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any

from protocol.errors import ConfigError

__all__ = ["TASKS_PACKAGE", "load_object", "task_module"]

#: Where a task named without a dot lives: ``kind = "ballsort"`` is this package's folder.
TASKS_PACKAGE = "world_sim.tasks"


def load_object(path: str, field: str) -> Any:
    """Import ``package.module:name``; a ConfigError names ``field`` if it cannot."""
    module_name, _, attr = path.partition(":")
    if not module_name or not attr:
        raise ConfigError(field, f"must be 'package.module:name', got {path!r}")
    module = _import(module_name, field)
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ConfigError(field, f"module {module_name!r} has no {attr!r}") from None


def task_module(kind: str, part: str, field: str, *, optional: bool = False) -> Any:
    """Module ``part`` of the task package ``kind``: a folder of world_sim/tasks
    (``ballsort``), else any importable package (``mytask``, ``mylab.tasks.mytask``).

    With ``optional``, a task package without that module gives None; a module that
    exists but fails to import is still an error.
    """
    package = kind
    if "." not in kind and importlib.util.find_spec(f"{TASKS_PACKAGE}.{kind}") is not None:
        package = f"{TASKS_PACKAGE}.{kind}"
    _import(package, field)
    name = f"{package}.{part}"
    if optional and importlib.util.find_spec(name) is None:
        return None
    return _import(name, field)


def _import(module_name: str, field: str) -> Any:
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(field, f"cannot import {module_name!r}: {exc}") from None
