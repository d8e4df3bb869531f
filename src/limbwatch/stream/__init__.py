"""Online monitoring: a live 60 Hz stream in, verdict changes and stream faults out.

* :mod:`~limbwatch.stream.sources` - serial port, followed file, stdin, a list of lines.
* :mod:`~limbwatch.stream.assembler` - records to ticks (controller time, bounded waits).
* :mod:`~limbwatch.stream.monitor` - :class:`Monitor`: drives a
  :class:`~limbwatch.verdict.StreamScorer`, reports :class:`Event` s.
* :mod:`~limbwatch.stream.clock` - the wall clock, passed in (a manual one for tests).
"""

from limbwatch.stream.assembler import AssemblerConfig, Anomaly, TickAssembler
from limbwatch.stream.clock import Clock, ManualClock, MonotonicClock
from limbwatch.stream.monitor import Event, Monitor, MonitorConfig
from limbwatch.stream.sources import (
    IDLE,
    EdgeLine,
    FollowSource,
    IterSource,
    Link,
    SerialSource,
    StdinSource,
)

__all__ = [
    "IDLE", "AssemblerConfig", "Anomaly", "Clock", "EdgeLine", "Event", "FollowSource", "IterSource", "Link",
    "ManualClock", "Monitor", "MonitorConfig", "MonotonicClock", "SerialSource", "StdinSource", "TickAssembler",
]
