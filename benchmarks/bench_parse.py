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
    return [sec, _joint_logs(small), _bag_readers(small), _long_bag(small)]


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


# ------------------------------------------------------------------------------------ issue 29: bags at scale
GO1_HZ = 100.0


def _go1_messages(seconds: float, seed: int):
    """A 12-joint robot's JointState messages (the unitree-go1 profile's joints), ``seconds`` at 100 Hz."""
    from limbwatch.profiles import load_profile

    names = list(load_profile("unitree-go1").joint_names())
    rng = np.random.default_rng(seed)
    n = int(seconds * GO1_HZ)
    ph = 2 * np.pi * 2.0 * np.arange(n)[:, None] / GO1_HZ + np.arange(12)[None, :]
    pos = 0.5 * np.sin(ph) + rng.normal(0, 1e-3, (n, 12))
    vel = 6.0 * np.cos(ph) + rng.normal(0, 1e-2, (n, 12))
    eff = 5.0 * np.maximum(0, np.sin(ph)) + rng.normal(0, 0.1, (n, 12))
    for k in range(n):
        yield 1000.0 + k * 1000.0 / GO1_HZ, names, pos[k], vel[k], eff[k]


def _write_go1_bag(path: Path, storage: str, seconds: float, seed: int) -> Path:
    from limbwatch.bags import JOINT_STATE, _joint_state, _stamp
    from rosbags.typesys import Stores, get_typestore

    if storage == "ros1":
        from rosbags.rosbag1 import Writer as W1

        ts = get_typestore(Stores.ROS1_NOETIC)
        path = path.with_suffix(".bag")
        with W1(path) as w:
            c = w.add_connection("/joint_states", JOINT_STATE, typestore=ts)
            for k, (t, names, p, v, e) in enumerate(_go1_messages(seconds, seed)):
                sec, nsec, ns = _stamp(t)
                w.write(c, ns, ts.serialize_ros1(_joint_state(ts, names, p, v, e, sec, nsec, "base", seq=k),
                                                 JOINT_STATE))
        return path
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as W2

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with W2(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3) as w:
        c = w.add_connection("/joint_states", JOINT_STATE, typestore=ts)
        for t, names, p, v, e in _go1_messages(seconds, seed):
            sec, nsec, ns = _stamp(t)
            w.write(c, ns, ts.serialize_cdr(_joint_state(ts, names, p, v, e, sec, nsec, "base"), JOINT_STATE))
    return path


def rosbags_numpy(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The peer: the loop a user writes with rosbags (AnyReader, deserialize, rows into NumPy)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/JointState"]
        t, pos, vel, eff = [], [], [], []
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            t.append(m.header.stamp.sec * 1e3 + m.header.stamp.nanosec / 1e6)
            pos.append(m.position)
            vel.append(m.velocity)
            eff.append(m.effort)
    return np.asarray(t), np.vstack(pos), np.vstack(vel), np.vstack(eff)


def _bag_readers(small: bool) -> Section:
    """Issue 29: the columnar reader against the loop a user writes with rosbags, on the same bags, and the
    cached re-read against the first read."""
    from limbwatch.bags import read_bag
    from limbwatch.cache import TrialCache

    n_bags, seconds = (4, 20.0) if small else (16, 20.0)
    sec = Section("Bag readers at scale (issue 29; one core; JointState messages per second)")
    sec.add("bags", f"{n_bags} bags per storage of a 12-joint robot (unitree-go1 profile), {seconds:.0f} s at "
            f"{GO1_HZ:.0f} Hz: {n_bags * int(seconds * GO1_HZ)} messages")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for storage, label in (("mcap", "rosbag2 MCAP"), ("sqlite3", "rosbag2 sqlite3"), ("ros1", "ROS 1")):
            bags = [_write_go1_bag(root / f"{storage}_{i:02d}", storage, seconds, i) for i in range(n_bags)]
            n_msgs = n_bags * int(seconds * GO1_HZ)
            t_peer = timeit(lambda bags=bags: [rosbags_numpy(b) for b in bags], repeats=3)
            t_ref = timeit(lambda bags=bags: [read_bag(b, engine="rosbags") for b in bags], repeats=1, warmup=0)
            t_col = timeit(lambda bags=bags: [read_bag(b, engine="columns") for b in bags], repeats=3)
            sec.add(f"{label}: rosbags + NumPy (the peer)", n_msgs / t_peer.median_s, "msg/s", t_peer.spread)
            sec.add(f"{label}: rosbags, message by message (the reference reader)", n_msgs / t_ref.median_s,
                    "msg/s", t_ref.spread)
            sec.add(f"{label}: columnar reader (limbwatch)", n_msgs / t_col.median_s, "msg/s", t_col.spread,
                    f"{t_peer.median_s / t_col.median_s:.1f}x the peer; goal >= 5x")
            if storage == "mcap":
                k = [0]

                def first_read(bags=bags):
                    k[0] += 1
                    tc = TrialCache(root / f"cache{k[0]}")
                    for b in bags:
                        tc.read_bag(b)

                tc = TrialCache(root / "cache_hot")
                for b in bags:
                    tc.read_bag(b)

                def cached(bags=bags):
                    c = TrialCache(root / "cache_hot")
                    for b in bags:
                        c.read_bag(b)

                t_first = timeit(first_read, repeats=3)
                t_hit = timeit(cached, repeats=5)
                sec.add(f"{label}: first read through the cache (read, hash, write)", n_msgs / t_first.median_s,
                        "msg/s", t_first.spread)
                sec.add(f"{label}: cached re-read", n_msgs / t_hit.median_s, "msg/s", t_hit.spread,
                        f"{t_first.median_s / t_hit.median_s:.0f}x the first read; goal >= 20x")
    return sec


_STREAM_SCRIPT = r"""
import sys, time
def rss(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) / 1024.0
from limbwatch.bagcols import ColumnReader
r = ColumnReader(sys.argv[1], profile="minitaur")
base = rss("VmRSS:")
t0 = time.perf_counter()
kept = 0
for blk in r.blocks():
    kept += sum(len(lb.time_ms) for lb in blk.limbs)
dt = time.perf_counter() - t0
print(r.n_read, kept, dt, base, rss("VmHWM:"))
"""


def _write_long_mcap(path: Path, seconds: float, rate_hz: float) -> int:
    """A plain MCAP of minitaur JointState messages (zstd chunks), built from a template message's bytes."""
    from mcap.writer import CompressionType, Writer
    from rosbags.typesys import Stores, get_typestore

    from limbwatch.bagcols import parse_layout
    from limbwatch.bags import JOINT_STATE, _joint_state
    from limbwatch.profiles import load_profile

    ts = get_typestore(Stores.ROS2_HUMBLE)
    names = list(load_profile("minitaur").joint_names())
    tmpl = bytes(ts.serialize_cdr(_joint_state(ts, names, np.zeros(12), np.zeros(12), np.zeros(12), 1, 0, "base"),
                                  JOINT_STATE))
    lay, _, _ = parse_layout(tmpl, False)
    n = int(seconds * rate_hz)
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start("ros2", "limbwatch-bench")
        sid = w.register_schema(JOINT_STATE, "ros2msg", ts.generate_msgdef(JOINT_STATE, ros_version=2)[0].encode())
        cid = w.register_channel("/joint_states", "cdr", sid)
        step = 50_000
        for a in range(0, n, step):
            k = np.arange(a, min(n, a + step))
            ns = (1_000_000_000 + k * (1e9 / rate_hz)).astype(np.int64)
            arr = np.tile(np.frombuffer(tmpl, np.uint8), (len(k), 1))
            arr[:, 4:8] = (ns // 10**9).astype("<i4").view(np.uint8).reshape(-1, 4)
            arr[:, 8:12] = (ns % 10**9).astype("<u4").view(np.uint8).reshape(-1, 4)
            ph = 2 * np.pi * 2.5 * k[:, None] / rate_hz + np.arange(12)[None, :]
            for f, vals in enumerate((0.2 + 0.05 * np.sin(ph), np.cos(ph), 10 * np.maximum(0, np.sin(ph)))):
                o = lay.data_offs[f]
                arr[:, o:o + 96] = vals.astype("<f8").view(np.uint8).reshape(len(k), 96)
            for i in range(len(k)):
                w.add_message(cid, log_time=int(ns[i]), data=arr[i].tobytes(), publish_time=int(ns[i]))
        w.finish()
    return n


def _long_bag(small: bool) -> Section:
    """Issue 29: a long bag streamed block by block, in bounded memory (RSS growth measured)."""
    import os
    import subprocess
    import sys

    seconds, rate = (300.0, 500.0) if small else (3600.0, 500.0)
    sec = Section("A long bag streamed (issue 29): memory and speed of the block reader")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long.mcap"
        n = _write_long_mcap(path, seconds, rate)
        sec.add("bag", f"{seconds / 60:.0f} min at {rate:.0f} Hz of a 12-joint robot (minitaur profile): {n} "
                f"messages, {path.stat().st_size / 1e6:.0f} MB MCAP (zstd chunks)")
        env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent / "src"))
        out = subprocess.run([sys.executable, "-c", _STREAM_SCRIPT, str(path)], capture_output=True, text=True,
                             env=env, check=True).stdout.split()
        n_read, kept, dt, base, peak = int(out[0]), int(out[1]), float(out[2]), float(out[3]), float(out[4])
        sec.add("messages read / records kept", f"{n_read} / {kept}")
        sec.add("streamed read", n_read / dt, "msg/s")
        sec.add("RSS growth over the read (peak - before)", peak - base, "MB", "", "goal <= 200 MB")
        sec.add("the trial held whole would be", kept * (4 + 2) * 8 / 1e6, "MB", "",
                "4 channels, time and message number per record")
    return sec


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true")
    run(ap.parse_args().small)
