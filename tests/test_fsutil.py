"""Writes: atomic files, whole-line appends, a full disk and an unwritable path for ``monitor --jsonl``."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from limbwatch import fsutil
from limbwatch.errors import InputError, OutputError

ROOT = Path(__file__).resolve().parent.parent


def _py(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_umask_is_read_without_changing_it(monkeypatch):
    def no_umask(*_):
        raise AssertionError("os.umask called: it changes the process umask (not thread-safe)")

    mask = os.umask(0o022)
    os.umask(mask)
    monkeypatch.setattr(os, "umask", no_umask)
    assert fsutil._umask() == mask


def test_umask_and_the_mode_of_an_atomic_write_follow_the_process_umask(tmp_path):
    f = tmp_path / "out.txt"
    out = _py(f"import os; os.umask(0o027)\nfrom limbwatch import fsutil\nprint(oct(fsutil._umask()))\n"
              f"fsutil.atomic_write_text({str(f)!r}, 'x')\nprint(oct(os.stat({str(f)!r}).st_mode & 0o777))")
    assert out.split() == ["0o27", "0o640"]


def test_umask_fallback_when_proc_is_not_there(monkeypatch):
    real_open = open

    def no_proc(path, *a, **k):
        if str(path).startswith("/proc/"):
            raise FileNotFoundError(path)
        return real_open(path, *a, **k)

    monkeypatch.setattr("builtins.open", no_proc)
    mask = os.umask(0o022)
    os.umask(mask)
    assert fsutil._umask() == mask
    assert os.umask(mask) == mask  # and it was put back


def test_a_failed_append_leaves_no_half_line(tmp_path, monkeypatch):
    p = tmp_path / "events.jsonl"
    p.write_text('{"earlier": true}\n')
    app = fsutil.LineAppender(p, what="event")
    app.append('{"a": 1}')
    real_write = os.write

    def half_then_full(fd, data):  # the disk fills in the middle of a line
        if len(data) > 4:
            return real_write(fd, bytes(data[:4]))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "write", half_then_full)
    with pytest.raises(OutputError, match=r"events\.jsonl: cannot write event 2: No space left on device; "
                                          r"the 1 event\(s\) before it are in the file, whole"):
        app.append('{"b": 2, "long": "..."}')
    app.close()
    assert p.read_text() == '{"earlier": true}\n{"a": 1}\n'


def test_an_unopenable_path_is_bad_usage(tmp_path):
    with pytest.raises(InputError, match="cannot write: No such file or directory"):
        fsutil.LineAppender(tmp_path / "missing" / "e.jsonl")
    with pytest.raises(InputError, match="cannot write: Is a directory"):
        fsutil.LineAppender(tmp_path)


# ------------------------------------------------------------------------------ monitor --jsonl
def _capture(path: Path, n_blocks: int = 80) -> None:
    """Ticks with a garbled line every 1.2 s: a sensor-fault event each (~ 150 bytes of JSON)."""
    lines = []
    for k in range(n_blocks * 72):
        t = 1000 + k * 1000 / 60
        lines += [f"{c},{t:.1f},0.17,0.0,2.0,2.0" for c in range(4)]
        if k % 72 == 36:
            lines.append("0,1\x1a5,garbled")
    path.write_text("\n".join(lines) + "\n")


def _monitor(model: Path, capture: Path, jsonl: str) -> subprocess.CompletedProcess:
    with capture.open("rb") as fh:
        return subprocess.run([sys.executable, "-m", "limbwatch.cli", "monitor", str(model), "-", "--jsonl", jsonl],
                              stdin=fh, capture_output=True, text=True, timeout=120,
                              env={**os.environ, "PYTHONPATH": str(ROOT / "src")})


@pytest.fixture
def small_disk(tmp_path):
    """A 64 KiB tmpfs, nearly full (root can mount one). Where mounting is not allowed the test is skipped,
    said so, and under CI (which runs as root) that is a failure: the "events intact" half must run there."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True,
                              text=True)
        why = done.stderr.strip() if done.returncode else ""
    except FileNotFoundError as exc:  # no mount(8)
        why = str(exc)
    if why:
        assert not os.environ.get("CI"), f"CI is set and a tmpfs cannot be mounted: {why}"
        pytest.skip(f"cannot mount a small tmpfs here: {why}")
    try:
        (mnt / "filler").write_bytes(b"\0" * (64 - 4) * 1024)  # 4 KiB left: some events fit, then the disk is full
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _full_disk_run(model: Path, tmp_path: Path, target: str) -> int:
    """The monitor writing its events to ``target`` until ENOSPC: the one clear error, the exit code, and
    every event printed; returns how many events were written before the one that did not fit."""
    capture = tmp_path / "capture.txt"
    _capture(capture)
    done = _monitor(model, capture, target)
    assert done.returncode == 1, done.stderr
    err = [ln for ln in done.stderr.splitlines() if ln.startswith("limbwatch: error:")]
    assert len(err) == 1 and "Traceback" not in done.stderr
    assert f"{target}: cannot write event " in err[0] and "No space left on device" in err[0]
    n = int(err[0].split("cannot write event ")[1].split(":")[0]) - 1
    printed = [ln for ln in done.stdout.splitlines() if ln.strip()]
    assert len(printed) == n + 1  # the event that did not fit was printed, not written
    return n


def test_monitor_jsonl_on_dev_full_stops_clearly(tiny_model, tmp_path):
    """/dev/full: every write fails with ENOSPC (no earlier events to check)."""
    assert _full_disk_run(tiny_model, tmp_path, "/dev/full") == 0


def test_monitor_jsonl_on_a_full_disk_stops_clearly_with_the_events_so_far_intact(small_disk, tiny_model, tmp_path):
    """Real ENOSPC on a small tmpfs: some events fit, then the disk is full; the ones written are whole."""
    target = str(small_disk / "events.jsonl")
    n = _full_disk_run(tiny_model, tmp_path, target)
    raw = Path(target).read_bytes()
    assert raw.endswith(b"\n")
    written = [json.loads(ln) for ln in raw.decode().splitlines()]
    assert len(written) == n > 10
    assert all(e["event"] in ("verdict", "sensor_fault") for e in written)


def test_monitor_jsonl_on_an_unwritable_path_is_bad_usage(tiny_model, tmp_path):
    capture = tmp_path / "capture.txt"
    _capture(capture, n_blocks=2)
    for target, why in ((tmp_path / "no" / "e.jsonl", "No such file or directory"), (tmp_path, "Is a directory")):
        done = _monitor(tiny_model, capture, str(target))
        assert done.returncode == 2
        assert done.stderr.strip().splitlines()[-1] == f"limbwatch: error: {target}: cannot write: {why}"
