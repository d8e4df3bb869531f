"""Progress bars for long work (reading many logs, long fits): on for the command line on a terminal, off otherwise.

The library stays quiet unless :func:`enable` was called (the ``limbwatch`` command does, for its own run); even
then a bar is drawn only when standard error is a terminal, so pipes, CI logs and ``--json`` output hold none.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")
_state = {"on": False}


def enable(on: bool = True) -> None:
    """Allow bars (the CLI, for one command); they still appear only on a terminal."""
    _state["on"] = bool(on)


def active() -> bool:
    """Would a bar be drawn now (enabled, and standard error a terminal)?"""
    try:
        return _state["on"] and sys.stderr.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False


def bar(items: Iterable[T], *, total: int | None = None, desc: str = "", unit: str = "file",
        min_items: int = 2) -> Iterator[T]:
    """``items``, with a tqdm bar on standard error when :func:`active` and there are ``min_items`` or more."""
    if total is None:
        try:
            total = len(items)  # type: ignore[arg-type]
        except TypeError:
            total = None
    if not active() or (total is not None and total < min_items):
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, total=total, desc=desc, unit=unit, leave=False, file=sys.stderr, dynamic_ncols=True)


__all__ = ["active", "bar", "enable"]
