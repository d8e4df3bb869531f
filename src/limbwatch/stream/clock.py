"""Wall clocks for the stream: the real one, and a manual one for tests (no sleeping)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Seconds on a monotonic wall clock, and a way to wait."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class MonotonicClock:
    """``time.monotonic`` and ``time.sleep``."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class ManualClock:
    """A clock that only moves when told: ``sleep`` advances it at once.

    ``on_sleep(clock, seconds)``, if given, runs on each ``sleep``: a test uses it to
    change the world (rotate a file, plug a port back in) while a source waits.
    """

    def __init__(self, start_s: float = 0.0, on_sleep: Callable[[ManualClock, float], None] | None = None):
        self._t = float(start_s)
        self.on_sleep = on_sleep
        self.slept_s = 0.0

    def now(self) -> float:
        return self._t

    def advance(self, seconds: float) -> None:
        self._t += float(seconds)

    def sleep(self, seconds: float) -> None:
        s = max(0.0, float(seconds))
        self._t += s
        self.slept_s += s
        if self.on_sleep is not None:
            self.on_sleep(self, s)
