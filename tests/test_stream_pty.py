"""``limbwatch monitor`` as a user runs it: a real process on a real pseudo-terminal.

The test is the robot: it writes a fault trial's lines into the master side of a pty
at 60 Hz x10, garbles a line, silences a limb, unplugs the port (the pty goes away,
as a USB adapter does) and plugs a new one in behind the same name (a symlink, as
``/dev/serial/by-id/...``), then reads the monitor's events from its output and the
JSONL file.
"""

from __future__ import annotations

import json
import os
import pty
import selectors
import signal
import subprocess
import sys
import time
import tty
from pathlib import Path

import pytest

from limbwatch.detect._synthetic import synthetic_trial, write_synthetic_dataset
from limbwatch.limbs import Condition, Limb
from limbwatch.logs import format_log_lines

SPEED_UP = 10.0  # the robot's 60 Hz, ten times faster
FAULT_S = 8.0
T0_MS = 1000.0


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real model: ``limbwatch train`` on a small synthetic dataset (the study's autoencoders)."""
    from limbwatch.cli import main

    root = tmp_path_factory.mktemp("pty_model")
    data = write_synthetic_dataset(root / "data", seed=1, duration_s=12.0, trials_per_condition={
        Condition.N: 6, Condition.LF: 3, Condition.RF: 3, Condition.LB: 3, Condition.RB: 3})
    assert main(["train", str(data), "--out", str(root / "model"), "--model", "paper", "--epochs", "5"]) == 0
    return root / "model"


class Proc:
    """A subprocess whose stdout/stderr lines are read as they come, with a deadline (no sleeping)."""

    def __init__(self, argv: list[str]):
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        self.sel = selectors.DefaultSelector()
        self.buf = {}
        for name, f in (("out", self.p.stdout), ("err", self.p.stderr)):
            os.set_blocking(f.fileno(), False)
            self.sel.register(f, selectors.EVENT_READ, name)
            self.buf[name] = b""
        self.lines: dict[str, list[str]] = {"out": [], "err": []}

    def pump(self, timeout: float) -> None:
        for key, _ in self.sel.select(timeout):
            chunk = os.read(key.fileobj.fileno(), 65536)
            if not chunk:
                self.sel.unregister(key.fileobj)
                continue
            data = self.buf[key.data] + chunk
            *full, self.buf[key.data] = data.split(b"\n")
            self.lines[key.data] += [ln.decode(errors="replace") for ln in full]

    def wait_for(self, text: str, stream: str = "out", timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while True:
            hit = [ln for ln in self.lines[stream] if text in ln]
            if hit:
                return hit[0]
            left = deadline - time.monotonic()
            if left <= 0 or self.p.poll() is not None and not self.sel.get_map():
                raise AssertionError(f"no {text!r} on std{stream} within {timeout} s; "
                                     f"stdout {self.lines['out']}, stderr {self.lines['err']}")
            self.pump(min(left, 0.5))


def new_pty(link: Path) -> tuple[int, int]:
    master, slave = pty.openpty()
    tty.setraw(slave)
    tmp = link.with_name(link.name + ".new")
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(os.ttyname(slave))
    tmp.replace(link)  # the name points at the new device at once
    return master, slave


def unplug(link: Path, fds: tuple[int, int]) -> None:
    for fd in fds:
        os.close(fd)
    tmp = link.with_name(link.name + ".new")
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(link.with_name("no-such-device"))
    tmp.replace(link)


def ticks_of_lines(lines: list[str]) -> list[list[str]]:
    """Group record lines (time order, four per tick) by tick time."""
    out: list[list[str]] = []
    last = None
    for ln in lines:
        t = ln.split(",")[1]
        if t != last:
            out.append([])
            last = t
        out[-1].append(ln)
    return out


def write_paced(master: int, ticks: list[list[str]], proc: Proc) -> None:
    """One tick every 1/60 s / SPEED_UP, reading the monitor's output while waiting."""
    period = 1.0 / 60.0 / SPEED_UP
    t_next = time.monotonic()
    for tick in ticks:
        os.write(master, ("\n".join(tick) + "\n").encode())
        t_next += period
        proc.pump(max(0.0, t_next - time.monotonic()))


def test_monitor_on_a_real_pty_reports_the_loss_and_survives_the_stream_faults(model: Path, tmp_path: Path):
    lost = Limb.LF
    trial = synthetic_trial(Condition.LF, seed=4242, duration_s=16.0, fault_time_s=FAULT_S, t0_ms=T0_MS)
    ticks = ticks_of_lines(format_log_lines(trial, header=False))
    ticks[100][1] = ticks[100][1][:9] + "\x15\x1b[?" + ticks[100][1][9:]  # a garbled LB record
    first, second = ticks[:570], ticks[600:780]  # 0.5 s lost while the port is away
    for tk in second[60:90]:  # RB says nothing for half a second after the reconnect
        tk[:] = [ln for ln in tk if not ln.startswith(f"{Limb.RB.code},")]
    link = tmp_path / "ttyROBOT"
    fds = new_pty(link)
    jsonl = tmp_path / "events.jsonl"
    jsonl.write_text("")  # appended to, never truncated
    proc = Proc([sys.executable, "-m", "limbwatch.cli", "monitor", str(model), "--port", str(link),
                 "--baud", "115200", "--jsonl", str(jsonl)])
    try:
        proc.wait_for("connected", "err")
        write_paced(fds[0], first, proc)
        proc.wait_for(f"verdict {lost.name}")
        unplug(link, fds)
        proc.wait_for("sensor fault: disconnected")
        fds = new_pty(link)
        proc.wait_for("sensor fault: reconnected")
        write_paced(fds[0], second, proc)
        proc.wait_for("limb_resumed")
    finally:
        proc.p.send_signal(signal.SIGTERM)
        try:
            proc.p.wait(timeout=10)
        finally:
            proc.p.kill()
            for fd in fds:
                os.close(fd)
        proc.pump(0.5)
    assert proc.p.returncode == 130, proc.lines["err"]  # stopped as by Ctrl-C, after saying what it saw
    events = [json.loads(ln) for ln in jsonl.read_text().splitlines()]
    verdicts = [e for e in events if e["event"] == "verdict"]
    fault_ms = T0_MS + 1000 * FAULT_S
    assert verdicts[0]["verdict"] == "N" and verdicts[0]["recovery_gait"] == "pronk"
    assert all(e["verdict"] == "N" for e in verdicts if e["time_ms"] < fault_ms)  # no false alarm
    after = [e for e in verdicts if e["time_ms"] >= fault_ms]
    assert after and after[0]["verdict"] == lost.name and after[0]["recovery_gait"] == "tripod_no_LF"
    assert after[0]["time_ms"] - fault_ms <= 1000.0
    assert 0 <= after[0]["confidence"] <= 1
    sensor = [(e["sensor_fault"], e["limb"]) for e in events if e["event"] == "sensor_fault"]
    assert ("garbled_input", "LB") in sensor
    assert sensor.index(("disconnected", None)) < sensor.index(("reconnected", None))
    assert ("silent_limb", "RB") in sensor and ("limb_resumed", "RB") in sensor
    assert not [v for v in verdicts if v["verdict"] == "RB"]  # the silent limb is not called lost
    # the printed lines and the JSONL agree
    assert len([ln for ln in proc.lines["out"] if "verdict" in ln]) == len(verdicts)


def test_monitor_reads_stdin_and_appends_to_the_jsonl(model: Path, tmp_path: Path):
    trial = synthetic_trial(Condition.RB, seed=99, duration_s=16.0, fault_time_s=FAULT_S, t0_ms=T0_MS)
    capture = tmp_path / "capture.txt"
    capture.write_text("Minitaur boot v1.2\n" + "\n".join(format_log_lines(trial)) + "\n3,17000,0.1")  # cut short
    jsonl = tmp_path / "events.jsonl"
    jsonl.write_text('{"earlier": true}\n')
    with capture.open("rb") as fh:
        done = subprocess.run([sys.executable, "-m", "limbwatch.cli", "monitor", str(model), "-", "--jsonl", str(jsonl)],
                              stdin=fh, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = jsonl.read_text().splitlines()
    assert lines[0] == '{"earlier": true}'  # appended, never truncated
    events = [json.loads(ln) for ln in lines[1:]]
    assert [e["verdict"] for e in events if e["event"] == "verdict"][:2] == ["N", "RB"]
    assert not [e for e in events if e["event"] == "sensor_fault"]  # a banner, a cut last line: not faults
    assert "not records: header 1, text 1, truncated 1" in done.stderr


def test_monitor_follows_a_capture_being_written(model: Path, tmp_path: Path):
    trial = synthetic_trial(Condition.LB, seed=7, duration_s=16.0, fault_time_s=FAULT_S, t0_ms=T0_MS)
    lines = format_log_lines(trial)
    capture = tmp_path / "capture.txt"
    capture.write_text("\n".join(lines[:2000]) + "\n" + lines[2000][:10])  # the terminal is mid-line
    proc = Proc([sys.executable, "-m", "limbwatch.cli", "monitor", str(model), "--follow", str(capture),
                 "--exit-idle", "2"])
    try:
        proc.wait_for("verdict N")
        with capture.open("a") as fh:  # the serial terminal writes on
            fh.write(lines[2000][10:] + "\n" + "\n".join(lines[2001:]) + "\n")
        proc.wait_for("verdict LB")
        assert proc.p.wait(timeout=30) == 0  # stops after 2 s without new bytes
    finally:
        proc.p.kill()
    proc.pump(0.5)
    faults = [ln.split("sensor fault: ")[1] for ln in proc.lines["out"] if "sensor fault" in ln]
    # the writer stopped: nothing came for 1 s (once at the end; once more if this test was slow to append)
    assert {f.split(":")[0] for f in faults} == {"stalled"} and len(faults) <= 2
    assert "sensor fault" in proc.lines["out"][-1]
