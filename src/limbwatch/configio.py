"""Frozen dataclass configs to JSON-able dicts and back, the one (de)serialiser of every config
a model bundle saves (detector configs, threshold rules, the Diagnoser's settings).

``config_to_dict`` turns tuples into lists (JSON has no tuples); ``config_from_dict`` turns
them back where the field's type is a tuple (or an optional tuple), refuses unknown keys and
reports a bad value as a :class:`~limbwatch.errors.ModelError` naming ``where``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any

from limbwatch.errors import ModelError


def _tuples_to_lists(v: Any) -> Any:
    if isinstance(v, (tuple, list)):
        return [_tuples_to_lists(x) for x in v]
    if isinstance(v, dict):
        return {k: _tuples_to_lists(x) for k, x in v.items()}
    return v


def config_to_dict(config: Any) -> dict:
    """A frozen dataclass as a dict of JSON values (tuples become lists, nested ones too)."""
    return {k: _tuples_to_lists(v) for k, v in dataclasses.asdict(config).items()}


def _is_tuple_type(hint: Any) -> bool:
    if typing.get_origin(hint) is tuple or hint is tuple:
        return True
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return any(_is_tuple_type(a) for a in typing.get_args(hint))
    return False


def _lists_to_tuples(v: Any) -> Any:
    return tuple(_lists_to_tuples(x) for x in v) if isinstance(v, list) else v


def config_from_dict(cls: type, d: Mapping[str, Any], *, where: str = "config") -> Any:
    """``cls(**d)`` with lists turned back into tuples where ``cls`` declares a tuple."""
    if not isinstance(d, Mapping):
        raise ModelError(f"{where}: expected an object, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ModelError(f"{where}: unknown settings {unknown} for {cls.__name__}")
    hints = typing.get_type_hints(cls)
    kw = {k: (_lists_to_tuples(v) if isinstance(v, list) and _is_tuple_type(hints.get(k)) else v)
          for k, v in d.items()}
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{where}: {exc}") from None
