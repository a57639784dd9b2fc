"""Checking a recipe's config sections against the dataclasses that hold them, so that a
mistyped value (``agent.lr=abc``, ``absorbing=off``) is refused in one line naming its key,
before anything runs."""
from __future__ import annotations

import collections.abc
import types
import typing
from typing import Any, Mapping


def _describe(hint) -> str:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_describe(h) for h in typing.get_args(hint))
    if hint is type(None):
        return "null"
    if typing.get_origin(hint) in (collections.abc.Sequence, list, tuple):
        return "a list"
    return {bool: "true or false", int: "an integer", float: "a number",
            str: "a string"}.get(hint, str(hint))


def _fits(value: Any, hint) -> bool:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin in (collections.abc.Sequence, list, tuple):  # list, tuple, ListConfig, array;
        return (not isinstance(value, (str, bytes, collections.abc.Mapping))  # its entries:
                and hasattr(value, "__len__") and hasattr(value, "__iter__"))  # the dataclass
    return True  # other annotations: the dataclass' own checks


def check_keys(values: Mapping | None, known, section: str) -> None:
    """A section that no dataclass holds: refuse keys it has no use for (``+env.foo=1``)."""
    unknown = set(values or {}) - set(known)
    if unknown:
        raise ValueError(f"unknown {section} options {sorted(unknown)}; known: {sorted(known)}")


def config_from_dict(cls, values: Mapping, section: str):
    """``cls(**values)`` once every key is a field of ``cls`` and every value fits its
    annotation (an integral float such as 1e6 is taken as an integer); a ValueError naming
    ``section.key`` otherwise."""
    hints = typing.get_type_hints(cls)
    check_keys(values, cls.__dataclass_fields__, section)
    values = dict(values)
    for key, value in values.items():
        hint = hints[key]
        if (isinstance(value, float) and value.is_integer() and not _fits(value, hint)
                and _fits(int(value), hint)):
            values[key] = value = int(value)
        if not _fits(value, hint):
            raise ValueError(f"{section}.{key} must be {_describe(hint)}, got {value!r}")
    try:
        return cls(**values)
    except ValueError as err:  # the dataclass' own checks name the bare field: add its section
        message = str(err)
        if message.split(" ", 1)[0] in cls.__dataclass_fields__:
            raise ValueError(f"{section}.{message}") from None
        raise


def flag(section: Mapping, key: str, default: bool, where: str = "") -> bool:
    """A true/false option of a config section (``default`` when absent); anything else
    (``off``, ``no``, 1, null) is refused rather than read by its truthiness."""
    value = section.get(key, default)
    if not isinstance(value, bool):
        raise ValueError(f"{where}{key} must be true or false, got {value!r}")
    return value


def integer(section: Mapping, key: str, least: int, where: str = "") -> int:
    """An integer option of at least ``least`` (an integral float such as 1e2 is taken, as
    :func:`config_from_dict` takes it)."""
    value = section[key]
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ValueError(f"{where}{key} must be an integer >= {least}, got {section[key]!r}")
    return value
