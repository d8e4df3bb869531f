"""Frozen dataclass configs to JSON-able dicts and back, the one (de)serialiser of every config
a model bundle saves (detector configs, threshold rules, the Diagnoser's settings).

``config_to_dict`` turns tuples into lists (JSON has no tuples); ``config_from_dict`` turns
them back where the field's type is a tuple (or an optional tuple), refuses unknown keys and a
value not of its field's declared type (a ``null`` where a number is declared, a string for a
flag, a non-finite number), and reports a bad value as a :class:`~limbwatch.errors.ModelError`
naming ``where``.
"""

from __future__ import annotations

import dataclasses
import math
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


def _conforms(v: Any, hint: Any) -> bool:
    """Whether the JSON value ``v`` (tuples already restored) is of the declared type ``hint``: ``bool`` only a
    bool, ``int`` an int that is no bool, ``float`` a finite int or float that is no bool, ``str`` a str, a tuple
    of its item type, an optional one also None. A type it does not know of is not judged here."""
    origin = typing.get_origin(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_conforms(v, a) for a in typing.get_args(hint))
    if hint is type(None) or hint is None:
        return v is None
    if hint is bool:
        return isinstance(v, bool)
    if hint is int:
        return isinstance(v, int) and not isinstance(v, bool)
    if hint is float:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if hint is str:
        return isinstance(v, str)
    if origin is tuple or hint is tuple:
        if not isinstance(v, tuple):
            return False
        args = typing.get_args(hint)
        if not args:
            return True
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_conforms(x, args[0]) for x in v)
        return len(v) == len(args) and all(_conforms(x, a) for x, a in zip(v, args))
    return True


def _type_name(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint)


def config_from_dict(cls: type, d: Mapping[str, Any], *, where: str = "config") -> Any:
    """``cls(**d)`` with lists turned back into tuples where ``cls`` declares a tuple; a value not of its
    field's declared type (:func:`_conforms`) is a :class:`ModelError` naming the setting."""
    if not isinstance(d, Mapping):
        raise ModelError(f"{where}: expected an object, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ModelError(f"{where}: unknown settings {unknown} for {cls.__name__}")
    hints = typing.get_type_hints(cls)
    kw = {k: (_lists_to_tuples(v) if isinstance(v, list) and _is_tuple_type(hints.get(k)) else v)
          for k, v in d.items()}
    for k, v in kw.items():
        if k in hints and not _conforms(v, hints[k]):
            raise ModelError(f"{where}: {k} = {_tuples_to_lists(v)!r}: expected {_type_name(hints[k])} "
                             f"for {cls.__name__}")
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{where}: {exc}") from None
