"""Where the monitor's lines come from: the I/O boundary, passed in.

A source is an iterable of items: a line (``bytes``, without its newline; an
:class:`EdgeLine` when the end of the input cut it), a
:class:`Link` (the link came up, went down, came back), or :data:`IDLE` (nothing
arrived for a poll period: the monitor uses it to check the wall clock). Sources
never parse: that is the monitor's job, with the batch reader's rules.

* :class:`SerialSource` - a serial port (pyserial); reopens the port with
  exponential backoff when it disappears and comes back.
* :class:`FollowSource` - a capture file still being written (``tail -F``):
  survives truncation, rotation (a new file at the path), removal and reappearance.
* :class:`StdinSource` - standard input (or any readable file descriptor).
* :class:`IterSource` - a list of lines (tests, replays).
"""

from __future__ import annotations

import os
import select
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Union

from limbwatch.errors import InputError
from limbwatch.stream.clock import Clock, MonotonicClock

#: A line longer than this without a newline is cut and passed on (it is garbage, the monitor will say so).
MAX_LINE_BYTES = 4096


@dataclass(frozen=True)
class Link:
    """The state of the link changed: ``connected`` (first time), ``disconnected``, ``reconnected``;
    ``waiting`` (informational: a followed file does not exist yet)."""

    state: str
    detail: str = ""


class _Idle:
    __slots__ = ()

    def __repr__(self) -> str:
        return "IDLE"


#: Nothing arrived for a poll period.
IDLE = _Idle()


class EdgeLine(bytes):
    """A line cut by the end of the input (no newline before end of file): judged as at the capture's edge."""

Item = Union[bytes, Link, _Idle]


class _LineSplitter:
    """Bytes in, complete lines out; keeps the partial tail for the next chunk."""

    def __init__(self) -> None:
        self.buf = b""

    def feed(self, chunk: bytes) -> list[bytes]:
        data = self.buf + chunk
        parts = data.split(b"\n")
        self.buf = parts.pop()
        out = []
        for p in parts:
            while len(p) > MAX_LINE_BYTES:
                out.append(p[:MAX_LINE_BYTES])
                p = p[MAX_LINE_BYTES:]
            out.append(p)
        while len(self.buf) > MAX_LINE_BYTES:
            out.append(self.buf[:MAX_LINE_BYTES])
            self.buf = self.buf[MAX_LINE_BYTES:]
        return out

    def drop_partial(self) -> bytes:
        """Forget the unfinished line (the link broke mid-line) and return it."""
        b, self.buf = self.buf, b""
        return b


class _Source:
    def __init__(self) -> None:
        self._closed = False
        #: Counters a caller may print: partial lines dropped at a broken link, reconnects, ...
        self.stats: dict[str, int] = {}

    def close(self) -> None:
        """Stop iterating at the next item."""
        self._closed = True

    def _count(self, key: str, n: int = 1) -> None:
        self.stats[key] = self.stats.get(key, 0) + n

    def __iter__(self) -> Iterator[Item]:  # pragma: no cover - abstract
        raise NotImplementedError


class IterSource(_Source):
    """Items from an iterable: ``str`` or ``bytes`` lines (a trailing newline is stripped), or :class:`Link`."""

    def __init__(self, items: Iterable[str | bytes | Link | _Idle]):
        super().__init__()
        self._items = items

    def __iter__(self) -> Iterator[Item]:
        for it in self._items:
            if self._closed:
                return
            if isinstance(it, str):
                it = it.encode("latin-1", "replace")
            if isinstance(it, bytes) and not isinstance(it, EdgeLine):
                it = it.rstrip(b"\n")
            yield it


class StdinSource(_Source):
    """Lines from a file descriptor (standard input by default) until end of file."""

    def __init__(self, fd: int | None = None, *, poll_s: float = 0.1, chunk_bytes: int = 1 << 16):
        super().__init__()
        self._fd = fd
        self.poll_s = float(poll_s)
        self.chunk_bytes = int(chunk_bytes)

    def __iter__(self) -> Iterator[Item]:
        fd = self._fd if self._fd is not None else sys.stdin.buffer.fileno()
        split = _LineSplitter()
        yield Link("connected", "stdin" if self._fd is None else f"fd {fd}")
        while not self._closed:
            try:
                ready, _, _ = select.select([fd], [], [], self.poll_s)
            except (OSError, ValueError):  # not selectable (a plain file on some systems): just read
                ready = [fd]
            if not ready:
                yield IDLE
                continue
            chunk = os.read(fd, self.chunk_bytes)
            if not chunk:
                tail = split.drop_partial()
                if tail:
                    yield EdgeLine(tail)  # the last line of a finished input, without its newline
                return
            yield from split.feed(chunk)


class FollowSource(_Source):
    """A capture still being written, followed like ``tail -F``.

    Reads from the start of the file (``from_start=False``: from its end at the first
    open), then follows appended bytes. A file that shrinks was truncated: reading
    restarts at its beginning (``reconnected``, ``truncated``). A new file at the path
    (rotation) is read from its start once the old one is read to its end
    (``reconnected``, ``rotated``). A removed file is ``disconnected`` until it
    reappears. ``stop_after_idle_s``: end after that long (wall clock) without new bytes; a last line
    without its newline then ends the input (an :class:`EdgeLine`, as at the end of standard input).
    """

    def __init__(self, path: str | Path, *, clock: Clock | None = None, poll_s: float = 0.05,
                 from_start: bool = True, stop_after_idle_s: float | None = None, chunk_bytes: int = 1 << 16):
        super().__init__()
        self.path = Path(path)
        self.clock = clock if clock is not None else MonotonicClock()
        self.poll_s = float(poll_s)
        self.from_start = bool(from_start)
        self.stop_after_idle_s = stop_after_idle_s
        self.chunk_bytes = int(chunk_bytes)
        if self.path.is_dir():
            raise InputError("is a folder, not a capture file", path=self.path)

    def _idle_over(self, since: float) -> bool:
        return self.stop_after_idle_s is not None and self.clock.now() - since >= self.stop_after_idle_s

    def __iter__(self) -> Iterator[Item]:
        fh = None
        ident = None
        opened_once = False
        gone = False
        split = _LineSplitter()
        last_data = self.clock.now()
        try:
            while not self._closed:
                if fh is None:
                    try:
                        fh = open(self.path, "rb")  # noqa: SIM115 - held across iterations
                    except FileNotFoundError:
                        if opened_once and not gone:
                            gone = True
                            yield Link("disconnected", f"{self.path}: removed")
                        elif not opened_once and not gone:
                            gone = True
                            yield Link("waiting", f"{self.path}: no such file yet")
                        yield IDLE
                        if self._idle_over(last_data):
                            return
                        self.clock.sleep(self.poll_s)
                        continue
                    except OSError as exc:
                        raise InputError(f"cannot read: {exc.strerror or exc}", path=self.path) from None
                    st = os.fstat(fh.fileno())
                    ident = (st.st_dev, st.st_ino)
                    if not opened_once:
                        gone = False
                        if not self.from_start:
                            fh.seek(0, os.SEEK_END)
                        yield Link("connected", str(self.path))
                    else:
                        self._count("reconnects")
                        yield Link("reconnected", f"{self.path}: {'reappeared' if gone else 'rotated'}")
                    opened_once = True
                    gone = False
                chunk = fh.read(self.chunk_bytes)
                if chunk:
                    last_data = self.clock.now()
                    yield from split.feed(chunk)
                    continue
                # At the end of what is there: has the file been truncated, replaced or removed?
                try:
                    st = os.stat(self.path)
                except FileNotFoundError:
                    st = None
                if st is None or (st.st_dev, st.st_ino) != ident:
                    if split.drop_partial():
                        self._count("partial_lines_dropped")
                    fh.close()
                    fh = None
                    if st is None:
                        gone = True
                        yield Link("disconnected", f"{self.path}: removed")
                    continue
                if st.st_size < fh.tell():
                    if split.drop_partial():
                        self._count("partial_lines_dropped")
                    fh.seek(0)
                    self._count("reconnects")
                    yield Link("reconnected", f"{self.path}: truncated")
                    continue
                yield IDLE
                if self._idle_over(last_data):
                    tail = split.drop_partial()
                    if tail:
                        yield EdgeLine(tail)  # the last line of a finished capture, without its newline
                    return
                self.clock.sleep(self.poll_s)
        finally:
            if fh is not None:
                fh.close()


class SerialSource(_Source):
    """Lines from a serial port (pyserial; a device path or a pyserial URL such as ``loop://``).

    When the port cannot be opened or disappears, the source waits and retries with
    exponential backoff (``backoff_initial_s`` doubling up to ``backoff_max_s``) on the
    clock passed in, and yields ``disconnected`` once per outage and ``reconnected``
    when the port is back (``waiting`` if it is not there at the start). The bytes of a line cut by the outage are dropped.
    ``max_attempts``: give up (raise :class:`InputError`) after that many failed opens
    in a row (``None``: never).
    """

    def __init__(self, port: str, baud: int = 115200, *, clock: Clock | None = None, read_timeout_s: float = 0.05,
                 backoff_initial_s: float = 0.05, backoff_max_s: float = 2.0, max_attempts: int | None = None):
        super().__init__()
        self.port = str(port)
        self.baud = int(baud)
        self.clock = clock if clock is not None else MonotonicClock()
        self.read_timeout_s = float(read_timeout_s)
        self.backoff_initial_s = float(backoff_initial_s)
        self.backoff_max_s = float(backoff_max_s)
        self.max_attempts = max_attempts
        if self.baud <= 0:
            raise InputError(f"baud rate must be positive, got {baud}", path=self.port)

    def _open(self):
        import serial

        return serial.serial_for_url(self.port, baudrate=self.baud, timeout=self.read_timeout_s)

    def __iter__(self) -> Iterator[Item]:
        try:
            import serial  # noqa: F401
        except ImportError:
            raise InputError("reading a serial port needs pyserial: pip install 'limbwatch[serial]'",
                             path=self.port) from None
        connected_once = False
        down_reported = False
        failures = 0
        split = _LineSplitter()
        while not self._closed:
            try:
                port = self._open()
            except (OSError, ValueError) as exc:  # serial.SerialException is an OSError
                failures += 1
                if self.max_attempts is not None and failures >= self.max_attempts:
                    raise InputError(f"cannot open serial port after {failures} attempt(s): {exc}",
                                     path=self.port) from None
                if not down_reported:
                    down_reported = True
                    yield Link("disconnected" if connected_once else "waiting", f"{self.port}: {exc}")
                yield IDLE
                self.clock.sleep(min(self.backoff_max_s, self.backoff_initial_s * 2 ** (failures - 1)))
                continue
            failures = 0
            if connected_once:
                self._count("reconnects")
            yield Link("reconnected" if connected_once else "connected", self.port)
            connected_once = True
            down_reported = False
            try:
                while not self._closed:
                    chunk = port.read(max(1, port.in_waiting))
                    if not chunk:
                        yield IDLE
                        continue
                    yield from split.feed(chunk)
            except (OSError, ValueError) as exc:  # the device went away (EIO, "returned no data", ...)
                if split.drop_partial():
                    self._count("partial_lines_dropped")
                down_reported = True
                yield Link("disconnected", f"{self.port}: {exc}")
            finally:
                try:
                    port.close()
                except (OSError, ValueError):
                    pass
