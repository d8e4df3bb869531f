"""Log parsing MB/s on one core, and the cached read's speed-up (foundation issue)."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from limbwatch.cache import TrialCache
from limbwatch.dataset import load_dataset
from limbwatch.logs import format_log_lines, read_log
from limbwatch.trial import Trial

try:
    from benchmarks.common import Section, pin_one_core, timeit
except ImportError:  # run as a script
    from common import Section, pin_one_core, timeit


def _make_capture(path: Path, seconds: float, seed: int) -> None:
    """A gait log of ``seconds`` at 60 Hz with a few bad lines, like a serial capture."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 60)
    t = 1000.0 + np.arange(n) * (1000 / 60) + rng.normal(0, 1.0, n)
    phase = 2 * np.pi * 2.5 * np.arange(n) / 60
    v = np.empty((n, 4, 4))
    for j in range(4):
        v[:, j, 0] = 0.2 + 0.05 * np.sin(phase + j) + rng.normal(0, 1e-4, n)
        v[:, j, 1] = 0.8 * np.cos(phase + j) + rng.normal(0, 1e-2, n)
        v[:, j, 2] = 10 * np.maximum(0, np.sin(phase)) + rng.normal(0, 0.1, n)
        v[:, j, 3] = -10 * np.maximum(0, np.sin(phase)) + rng.normal(0, 0.1, n)
    lines = format_log_lines(Trial.from_arrays(np.round(t, 1), v), precision=4)
    for k in rng.choice(len(lines), size=5, replace=False):
        lines[k] = lines[k][: len(lines[k]) // 2] + "\x07#" + lines[k][len(lines[k]) // 2:]
    path.write_text("Minitaur serial console v1\n" + "\n".join(lines) + "\n")


def run(small: bool = False) -> list[Section]:
    pin_one_core()
    sec = Section("Log parsing (one core)")
    n_files, seconds = (6, 60.0) if small else (40, 90.0)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        files = []
        for i in range(n_files):
            p = root / f"trial_{i:03d}.txt"
            _make_capture(p, seconds, i)
            files.append(p)
        mb = sum(p.stat().st_size for p in files) / 1e6

        def parse_all():
            for p in files:
                read_log(p)

        cache = TrialCache(root / "cache")
        for p in files:  # warm the per-file entries
            cache.read(p)

        def cached_files():
            for p in files:
                cache.read(p)

        def cached_dataset():  # what training does: the whole dataset, one pack
            load_dataset(root, cache=root / "cache").load_all()

        cached_dataset()  # warm the pack
        tp = timeit(parse_all, repeats=3)
        tf = timeit(cached_files, repeats=3)
        td = timeit(cached_dataset, repeats=3)
        sec.add("dataset", f"{n_files} files, {mb:.1f} MB")
        sec.add("parse", mb / tp.median_s, "MB/s", tp.spread, "goal >= 50 MB/s")
        sec.add("cached read, file by file", mb / tf.median_s, "MB/s", tf.spread,
                f"{tp.median_s / tf.median_s:.1f}x parse")
        sec.add("cached read, dataset (pack)", mb / td.median_s, "MB/s", td.spread)
        sec.add("cached dataset read speed-up", tp.median_s / td.median_s, "x", "", "goal >= 10x")
    return [sec, _joint_logs(small)]


def _joint_logs(small: bool) -> Section:
    """JointState messages per second through each reader (issue 12): the same records as the text log."""
    from limbwatch.bags import joint_state_messages, write_joint_bag
    from limbwatch.profiles import load_profile
    from limbwatch.readers import read_any, write_joint_csv

    sec = Section("Joint log readers (one core; JointState messages per second)")
    seconds = 60.0 if small else 300.0
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _make_capture(root / "t.txt", seconds, 0)
        trial = read_log(root / "t.txt")
        n_msgs = sum(1 for _ in joint_state_messages(trial, load_profile("minitaur")))
        sec.add("log", f"{seconds:.0f} s at 60 Hz: {trial.n_records} records in {n_msgs} JointState messages")
        paths = {"rosbag2, MCAP storage": write_joint_bag(trial, root / "b_mcap", storage="mcap"),
                 "rosbag2, sqlite3 storage": write_joint_bag(trial, root / "b_sqlite", storage="sqlite3"),
                 "ROS 1 bag": write_joint_bag(trial, root / "b.bag", storage="ros1")}
        for name, p in paths.items():
            t = timeit(lambda p=p: read_any(p), repeats=3)
            sec.add(name, n_msgs / t.median_s, "msg/s", t.spread)
        write_joint_csv(trial, root / "j.csv")
        t = timeit(lambda: read_any(root / "j.csv"), repeats=3)
        sec.add("joint CSV (rows)", n_msgs / t.median_s, "rows/s", t.spread)
    return sec


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true")
    run(ap.parse_args().small)
