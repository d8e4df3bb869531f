"""Issue 29: the columnar JointState reader gives rosbags' records, skips and reasons; hostile bags are counted
skips or one-line errors naming the bag.

Bags are written with rosbags' writers (rosbag2 MCAP and sqlite3, ROS 1) and mcap_ros2's (plain MCAP files
with small lz4 or zstd chunks); the reference is ``read_bag(engine="rosbags")`` (AnyReader, deserialize).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from limbwatch import bagcols
from limbwatch.bags import JOINT_STATE, read_bag
from limbwatch.cli import main
from limbwatch.errors import InputError
from limbwatch.profiles import load_profile

JOINTS = load_profile("minitaur").joint_names()


def _ts(ros1: bool):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def _msg(ts, t_ms, names, pos, vel, eff, seq=None):
    ns = int(round(t_ms * 1e6))
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    hdr = (T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id="base") if seq is not None
           else T["std_msgs/msg/Header"](stamp=stamp, frame_id="base"))
    return T[JOINT_STATE](header=hdr, name=list(names), position=np.asarray(pos, float),
                          velocity=np.asarray(vel, float), effort=np.asarray(eff, float))


def write_bag(path: Path, storage: str, msgs, raw: dict | None = None) -> Path:
    """``msgs``: (t_ms, receive_ns, names, pos, vel, eff); ``raw``: message index -> bytes written instead."""
    raw = raw or {}
    if storage.startswith("plain_mcap_"):
        from mcap.writer import CompressionType
        from mcap_ros2.writer import Writer

        ts = _ts(False)
        buf = io.BytesIO()
        w = Writer(buf, chunk_size=300, compression={"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD,
                                                     "none": CompressionType.NONE}[storage.rsplit("_", 1)[1]])
        schema = w.register_msgdef(JOINT_STATE, ts.generate_msgdef(JOINT_STATE, ros_version=2)[0])
        for t, rns, names, pos, vel, eff in msgs:
            ns = int(round(t * 1e6))
            w.write_message("/joint_states", schema, {
                "header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "base"},
                "name": list(names), "position": list(pos), "velocity": list(vel), "effort": list(eff)},
                log_time=rns, publish_time=rns)
        w.finish()
        path = path.with_suffix(".mcap")
        path.write_bytes(buf.getvalue())
        return path
    if storage == "ros1":
        from rosbags.rosbag1 import Writer as W1

        ts = _ts(True)
        path = path.with_suffix(".bag")
        with W1(path) as w:
            c = w.add_connection("/joint_states", JOINT_STATE, typestore=ts)
            for k, (t, rns, *m) in enumerate(msgs):
                w.write(c, rns, raw.get(k, ts.serialize_ros1(_msg(ts, t, *m, seq=k), JOINT_STATE)))
        return path
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as W2

    ts = _ts(False)
    with W2(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3) as w:
        c = w.add_connection("/joint_states", JOINT_STATE, typestore=ts)
        for k, (t, rns, *m) in enumerate(msgs):
            w.write(c, rns, raw.get(k, ts.serialize_cdr(_msg(ts, t, *m), JOINT_STATE)))
    return path


def _data_file(bag: Path) -> Path:
    return bag if bag.is_file() else next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))


def _result(path, **kw):
    try:
        t = read_bag(path, **kw)
    except InputError as exc:
        return ("error", str(exc))
    recs = {lb: (r.time_ms.tolist(), r.values.tolist(), r.lines.tolist()) for lb, r in t.records.items()}
    return ("trial", recs, t.report.to_dict())


def _same(a, b):
    assert a[0] == b[0], (a, b)
    if a[0] == "trial":
        assert a[1].keys() == b[1].keys()
        for lb in a[1]:
            np.testing.assert_array_equal(np.array(a[1][lb][0]), np.array(b[1][lb][0]))
            np.testing.assert_array_equal(np.array(a[1][lb][1]), np.array(b[1][lb][1]))  # NaN-free: records
            assert a[1][lb][2] == b[1][lb][2]
        assert a[2] == b[2]


value = st.one_of(st.floats(-10, 10, allow_nan=False), st.just(float("nan")), st.just(float("inf")))


@st.composite
def messages(draw):
    n = draw(st.integers(1, 9))
    out = []
    t = 1000.0
    order = list(JOINTS)
    for k in range(n):
        if draw(st.booleans()):  # the joint name order changes
            order = draw(st.permutations(JOINTS))
        names = [j for j in order if not draw(st.integers(0, 15)) == 0]  # now and then a joint left out
        t += draw(st.sampled_from([1000 / 60, 1000 / 60, -5.0, 0.0]))  # sometimes back in time, or a repeat
        rns = int(5e9 + k * 1e7)
        stamp = 0.0 if draw(st.integers(0, 8)) == 0 else t  # a driver that does not stamp: the receive time
        fields = []
        for _ in range(3):
            m = len(names) - (draw(st.integers(0, 2)) if draw(st.integers(0, 6)) == 0 else 0)  # partial
            fields.append([draw(value) if draw(st.integers(0, 10)) == 0 else 0.1 * k + i for i in range(max(m, 0))])
        out.append((stamp, rns, names, *fields))
    return out


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(msgs=messages(), storage=st.sampled_from(["mcap", "sqlite3", "ros1", "plain_mcap_lz4", "plain_mcap_zstd"]),
       block=st.sampled_from([2, 16384]), cut=st.one_of(st.none(), st.floats(0.2, 0.98)))
def test_the_columnar_reader_gives_rosbags_records_skips_and_reasons(tmp_path_factory, msgs, storage, block, cut,
                                                                     monkeypatch_block):
    """Generated bags (joints left out, fields cut short, NaN and inf, time going back, zero stamps, the name
    order changing, a bag cut short): the same records, skips, reasons and examples as rosbags message by
    message, or the same refusal; a cut bag rosbags refuses gives a prefix of the whole bag's records."""
    monkeypatch_block(block)
    tmp = tmp_path_factory.mktemp("prop")
    bag = write_bag(tmp / "b", storage, msgs)
    whole = _result(bag, profile="minitaur", engine="rosbags")
    _same(_result(bag, profile="minitaur", engine="columns"), whole)
    if cut is None:
        return
    f = _data_file(bag)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * cut)])
    ref = _result(bag, profile="minitaur", engine="rosbags")
    got = _result(bag, profile="minitaur", engine="columns")
    if ref[0] == "trial" or got[0] == "error":  # rosbags reads what is left, or both refuse: the same
        _same(got, ref) if ref[0] == "trial" else None
        assert got[0] == ref[0]
        return
    # rosbags refuses the cut file; the columnar reader keeps what came before the cut, and counts the cut
    assert got[2]["skipped_by_reason"]["truncated"] == 1
    assert whole[0] == "trial"
    for lb, (t, _v, lines) in got[1].items():
        wt, _wv, wl = whole[1][lb]
        assert lines == wl[: len(lines)] and t == wt[: len(t)]


@pytest.fixture
def monkeypatch_block():
    old = bagcols.BLOCK_MESSAGES

    def set_(n):
        bagcols.BLOCK_MESSAGES = n

    yield set_
    bagcols.BLOCK_MESSAGES = old


def _steady(n=300):
    return [(1000.0 + k * 1000 / 60, int(5e9 + k * 1e7), list(JOINTS), [0.1 * k] * 12, [0.2] * 12, [1.0 + k % 7] * 12)
            for k in range(n)]


# ------------------------------------------------------------------------------------------- hostile bags
def _inspect_row(path, capsys):
    code = main(["inspect", "--json", "--no-cache", str(path)])
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    row = json.loads(out.out)[0]
    return code, row


def test_a_truncated_chunk_keeps_the_chunks_before_it_and_counts_the_cut(tmp_path, capsys):
    bag = write_bag(tmp_path / "b", "plain_mcap_zstd", _steady())
    data = bag.read_bytes()
    bag.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="cannot read the bag"):  # rosbags refuses a file without its footer
        read_bag(bag, profile="minitaur", engine="rosbags")
    t = read_bag(bag, profile="minitaur")
    assert t.report.skipped_by_reason["truncated"] == 1
    assert 0 < t.n_records < 300 * 4
    code, row = _inspect_row(bag, capsys)
    assert code == 0 and row["skipped_by_reason"]["truncated"] == 1


def test_a_chunk_failing_its_crc_is_a_counted_cut_not_garbage(tmp_path, capsys):
    bag = write_bag(tmp_path / "b", "plain_mcap_none", _steady())  # uncompressed chunks with their CRCs
    f = _data_file(bag)
    data = bytearray(f.read_bytes())
    at = data.find(b"\x00\x00\x00\x00\x00\x00\xf0\x3f", len(data) // 2)  # a float 1.0 in the second half
    data[at + 7] = 0x7F  # 1.0 -> inf: the chunk's bytes no longer match its CRC
    f.write_bytes(bytes(data))
    t = read_bag(bag, profile="minitaur")
    assert t.report.skipped_by_reason["truncated"] == 1
    assert t.report.skipped_by_reason["non_finite"] == 0  # the changed value is not read
    assert 0 < t.n_records < 300 * 4
    code, row = _inspect_row(bag, capsys)
    assert code == 0 and row["skipped_by_reason"]["truncated"] == 1


def test_zero_length_messages_are_counted_malformed(tmp_path, capsys):
    for storage in ("mcap", "ros1"):
        bag = write_bag(tmp_path / f"z{storage}", storage, _steady(60), raw={5: b"", 17: b""})
        ref = read_bag(bag, profile="minitaur", engine="rosbags").report.to_dict()
        t = read_bag(bag, profile="minitaur")
        assert t.report.to_dict() == ref
        assert t.report.skipped_by_reason["malformed_message"] == 2 and t.report.examples["malformed_message"] == [6, 18]


def test_a_wrong_schema_is_one_line_naming_the_bag(tmp_path, capsys):
    """A topic typed JointState whose schema (and bytes) are something else: read through rosbags (the fallback),
    whose refusal is an error naming the bag, never a traceback."""
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    schema = w.register_msgdef(JOINT_STATE, "float64 data")
    for k in range(20):
        w.write_message("/joint_states", schema, {"data": float(k)}, log_time=k * 10**7, publish_time=k * 10**7)
    w.finish()
    bag = tmp_path / "wrong.mcap"
    bag.write_bytes(buf.getvalue())
    with pytest.raises(bagcols.Fallback):
        read_bag(bag, engine="columns")
    with pytest.raises(InputError) as e:
        read_bag(bag)
    assert str(bag) in str(e.value) and "\n" not in str(e.value)
    code, row = _inspect_row(bag, capsys)
    assert code == 2 and str(bag) in row["error"]


# ------------------------------------------------------------------------------------------- the cache
def test_a_bag_is_cached_by_content_profile_and_topic(tmp_path):
    from limbwatch.cache import TrialCache
    from limbwatch.readers import read_any

    bag = write_bag(tmp_path / "b", "mcap", _steady(90))
    tc = TrialCache(tmp_path / "cache")
    first = read_any(bag, cache=tc)
    again = read_any(bag, cache=TrialCache(tmp_path / "cache"))  # a new process: from the Parquet entry
    assert (tc.misses, tc.hits) == (1, 0)
    for lb in first.limbs:
        np.testing.assert_array_equal(first.records[lb].values, again.records[lb].values)
        np.testing.assert_array_equal(first.records[lb].lines, again.records[lb].lines)
    assert again.report.to_dict() == first.report.to_dict() and again.motion == first.motion
    assert again.limb_names == first.limb_names and again.channels == first.channels
    tc2 = TrialCache(tmp_path / "cache")
    tc2.read_bag(bag, profile="minitaur")  # another profile argument: another entry
    assert tc2.misses == 1
    import shutil

    shutil.rmtree(bag)
    write_bag(tmp_path / "b", "mcap", _steady(91))  # the bag changed: a miss, and its new records
    tc3 = TrialCache(tmp_path / "cache")
    assert tc3.read_bag(bag).report.lines_read == 91 and tc3.misses == 1


# ------------------------------------------------------------------------------------------- streaming
def test_monitor_bag_streams_the_records_it_would_replay_before_the_bag_is_read(tmp_path):
    from limbwatch.logs import Record
    from limbwatch.stream.joints import BagReplaySource, BagStreamSource

    bag = write_bag(tmp_path / "b", "plain_mcap_zstd", _steady(200))  # chunks of a few messages
    src = BagStreamSource(bag, profile="minitaur")
    it = iter(src)
    first = next(x for x in it if isinstance(x, Record))
    assert src.reader.n_read < 200  # the first record is out while most of the bag is unread
    streamed = [first] + [x for x in it if isinstance(x, Record)]
    replayed = [x for x in BagReplaySource(bag, profile="minitaur") if isinstance(x, Record)]
    assert streamed == replayed
    assert src.channels == load_profile("minitaur").channels and src.rate_hz == pytest.approx(60.0, abs=0.01)
