"""Shared helpers of the benchmarks: timing as a median of repeats with its spread, machine facts."""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class Timing:
    median_s: float
    min_s: float
    max_s: float
    repeats: int

    @property
    def spread(self) -> str:
        """Range over the repeats, relative to the median."""
        if self.median_s <= 0:
            return "n/a"
        return f"{(self.max_s - self.min_s) / self.median_s * 100:.0f}%"


def timeit(fn: Callable[[], object], repeats: int = 5, warmup: int = 1) -> Timing:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return Timing(statistics.median(ts), min(ts), max(ts), repeats)


@dataclass
class Row:
    """One figure of a benchmark: name, value, unit, and how it was measured."""

    section: str
    name: str
    value: float | str
    unit: str = ""
    spread: str = ""
    note: str = ""


@dataclass
class Section:
    title: str
    rows: list[Row] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    #: Side-by-side tables: (caption, header, rows of cells), rendered as Markdown tables.
    tables: list[tuple[str, list[str], list[list[str]]]] = field(default_factory=list)

    def table(self, caption: str, header: list[str], rows: list[list]) -> None:
        cells = [[fmt(c) if isinstance(c, (int, float)) else ("-" if c is None else str(c)) for c in r]
                 for r in rows]
        self.tables.append((caption, list(header), cells))
        print(f"  {caption}")
        print("  " + " | ".join(header))
        for r in cells:
            print("  " + " | ".join(r), flush=True)

    def add(self, name: str, value: float | str, unit: str = "", spread: str = "", note: str = "") -> Row:
        r = Row(self.title, name, value, unit, spread, note)
        self.rows.append(r)
        print(f"  {name}: {fmt(value)} {unit} {('(spread ' + spread + ')') if spread else ''} {note}".rstrip(),
              flush=True)
        return r


def fmt(v: float | str) -> str:
    if isinstance(v, str):
        return v
    if v == 0:
        return "0"
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    if abs(v) >= 10:
        return f"{v:.1f}"
    return f"{v:.3g}"


def pin_one_core() -> None:
    """Run on one core (figures 'per core'), and keep Arrow, BLAS and torch to one thread."""
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass
    import pyarrow as pa

    pa.set_cpu_count(1)
    pa.set_io_thread_count(1)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # kept for the rest of the process (BLAS/OpenMP pools)
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is an optional extra
        return
    torch.set_num_threads(1)


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }
