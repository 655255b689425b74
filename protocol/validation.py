"""One type-directed validator for everything that arrives from outside: wire message
bodies (the codec's general path) and scenario files.

``check(tp, value, where, limits)`` validates ``value`` against a declared type and returns
it normalised (lists to tuples, maps to read-only maps, dataclasses built). Every failure
is :class:`Invalid` with the path of the bad value and the reason; the codec reports it as
a ProtocolError, the scenario loader as a ConfigError naming the field: one format,
``path: reason``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from protocol.errors import ConfigError

__all__ = ["JSON", "Invalid", "Limits", "check", "join"]

#: Marker type for free-form maps of plain values (ground truth, world snapshots).
JSON = dict[str, Any]


class Invalid(Exception):
    """``where``: the path of the bad value; ``reason``: what is wrong with it."""

    def __init__(self, where: str, reason: str) -> None:
        super().__init__(f"{where}: {reason}")
        self.where = where
        self.reason = reason


@dataclass(frozen=True)
class Limits:
    """Size limits of untrusted input (the wire); None where there is no limit."""

    max_str: int | None = None
    max_items: int | None = None
    max_depth: int | None = None
    max_json_str: int | None = None


NO_LIMITS = Limits()


def join(path: str, name: str) -> str:
    """``robots[1]`` + ``id`` -> ``robots[1].id``; an index is appended without a dot."""
    return f"{path}.{name}" if path and not name.startswith("[") else f"{path}{name}"


def check(tp: Any, value: Any, where: str, limits: Limits = NO_LIMITS) -> Any:
    """Validate ``value`` against ``tp`` and return it normalised; raise Invalid."""
    if isinstance(tp, types.UnionType):  # X | None: a missing optional value is absent
        (tp,) = [t for t in typing.get_args(tp) if t is not type(None)]
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, where, limits)
    if tp is JSON or tp == dict[str, Any] or tp is Mapping or tp == Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise Invalid(where, f"expected map, got {_name(value)}")
        return _plain(value, where, limits, 0)
    origin = typing.get_origin(tp)
    if origin is tuple:
        item_tp = typing.get_args(tp)[0]
        if not isinstance(value, list | tuple):
            raise Invalid(where, f"expected list, got {_name(value)}")
        _count(value, where, limits, "list longer than")
        return tuple(check(item_tp, v, f"{where}[{i}]", limits) for i, v in enumerate(value))
    if origin in (dict, Mapping):
        key_tp, val_tp = typing.get_args(tp)
        if not isinstance(value, Mapping):
            raise Invalid(where, f"expected map, got {_name(value)}")
        _count(value, where, limits, "map larger than")
        return types.MappingProxyType(
            {
                check(key_tp, k, f"{where} key", limits): check(
                    val_tp, v, join(where, str(k)), limits
                )
                for k, v in value.items()
            }
        )
    return _scalar(tp, value, where, limits)


def _scalar(tp: Any, value: Any, where: str, limits: Limits) -> Any:
    if tp is bool:
        if not isinstance(value, bool):
            raise Invalid(where, f"expected bool, got {_name(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise Invalid(where, f"expected int, got {_name(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise Invalid(where, f"expected float, got {_name(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise Invalid(where, f"float {value!r} is not finite")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise Invalid(where, f"expected str, got {_name(value)}")
        if limits.max_str is not None and len(value) > limits.max_str:
            raise Invalid(where, f"string longer than {limits.max_str}")
        return value
    raise TypeError(f"unsupported field type {tp!r} at {where}")


def _plain(value: Any, where: str, limits: Limits, depth: int) -> Any:
    """A free-form value: plain maps with string keys, lists, finite numbers, strings."""
    if limits.max_depth is not None and depth > limits.max_depth:
        raise Invalid(where, f"nested deeper than {limits.max_depth}")
    if isinstance(value, bool) or value is None or isinstance(value, int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise Invalid(where, f"float {value!r} is not finite")
        return value
    if isinstance(value, str):
        if limits.max_json_str is not None and len(value) > limits.max_json_str:
            raise Invalid(where, f"string longer than {limits.max_json_str}")
        return value
    if isinstance(value, list | tuple):
        _count(value, where, limits, "list longer than")
        return [_plain(v, f"{where}[{i}]", limits, depth + 1) for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        _count(value, where, limits, "map larger than")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise Invalid(where, f"map key {k!r} is not a string")
            out[k] = _plain(v, join(where, k), limits, depth + 1)
        return out
    raise Invalid(where, f"{_name(value)} is not a plain value")


def _build(cls: type, data: Any, where: str, limits: Limits) -> Any:
    """A dataclass from a map: unknown and missing fields are errors, each field is
    checked by its declared type, and a ConfigError of the class's own checks is
    reported at the path of its field."""
    if not isinstance(data, Mapping):
        raise Invalid(where or cls.__name__, f"expected a table, got {_name(data)}")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in known:
            raise Invalid(join(where, str(key)), f"unknown field (known: {', '.join(known)})")
    kwargs = {n: check(hints[n], data[n], join(where, n), limits) for n in known if n in data}
    for name, f in known.items():
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if required and name not in kwargs:
            raise Invalid(join(where, name), "required field is missing")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise Invalid(join(where, exc.field), exc.reason) from None


def _count(value: Any, where: str, limits: Limits, what: str) -> None:
    if limits.max_items is not None and len(value) > limits.max_items:
        raise Invalid(where, f"{what} {limits.max_items}")


def _name(value: Any) -> str:
    return type(value).__name__
