"""File writes: atomic replacement (a partial output never replaces a good one) and
all-or-nothing line appends (a log of events never ends in half a line)."""

from __future__ import annotations

import os
import tempfile
import threading
from pathlib import Path

from limbwatch.errors import InputError, OutputError

_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    """The process's umask, read without changing it.

    Linux reports it in ``/proc/self/status`` (``Umask:`` line, since 4.7). Elsewhere the
    only way is to set a umask and put the old one back; that is done under a lock and
    with the restrictive 077 in between, so that a file another thread creates in that
    instant is at worst private, never world-writable.
    """
    try:
        with open("/proc/self/status", "rb") as fh:
            for line in fh:
                if line.startswith(b"Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp makes the file owner-only (0600); give it the mode a plain open() would.
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode(encoding))


class LineAppender:
    """Append whole lines to a file, each one on disk (fsync) before :meth:`append` returns.

    A line is all or nothing: when a write fails part-way (``ENOSPC`` on a full disk, ``EIO``)
    the file is cut back to where the line began, and :class:`~limbwatch.errors.OutputError`
    says which line failed and how many are in the file before it. A path that cannot be
    opened raises :class:`~limbwatch.errors.InputError` (bad usage). Existing content is kept.
    """

    def __init__(self, path: str | Path, *, what: str = "line"):
        self.path = Path(path)
        self.what = what
        self.written = 0
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError as exc:
            raise InputError(f"cannot write: {exc.strerror or exc}", path=self.path) from None

    def append(self, line: str) -> None:
        data = (line.rstrip("\n") + "\n").encode("utf-8")
        try:
            start = os.lseek(self._fd, 0, os.SEEK_END)
        except OSError:
            start = None
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(self._fd, view):]
            os.fsync(self._fd)
        except OSError as exc:
            if start is not None:
                try:
                    os.ftruncate(self._fd, start)  # no half line at the end
                except OSError:
                    pass
            raise OutputError(f"cannot write {self.what} {self.written + 1}: {exc.strerror or exc}; "
                              f"the {self.written} {self.what}(s) before it are in the file, whole",
                              path=self.path) from None
        self.written += 1

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> LineAppender:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
