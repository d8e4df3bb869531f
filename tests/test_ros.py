"""Issue 12: robot profiles, ROS bags / MCAP / joint CSV in, DiagnosticArray MCAP out.

Bags are written with rosbags' own writers (rosbag2 with MCAP and sqlite3 storage, ROS 1),
MCAP files with the mcap library; nothing is mocked.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from limbwatch.bags import JOINT_STATE, read_bag, write_joint_bag
from limbwatch.cli import main
from limbwatch.dataset import discover_logs, load_dataset, write_manifest
from limbwatch.detect.bundle import read_bundle_json
from limbwatch.diagnostics import SCHEMA_NAME, TOPIC, read_diagnostics
from limbwatch.errors import InputError
from limbwatch.limbs import ARRAY_ORDER, Condition, Limb
from limbwatch.logs import parse_log_bytes, read_log
from limbwatch.profiles import ProfileError, load_profile, shipped_profiles
from limbwatch.readers import read_any, read_joint_csv, write_joint_csv
from limbwatch.trial import LimbRecords, Trial

SAMPLE = Path(__file__).resolve().parent.parent / "src" / "limbwatch" / "data" / "sample_trial.txt"
VALUE_KEYS = {"score", "threshold", "confidence", "verdict", "fault", "recovery_gait"}


def _same_records(a: Trial, b: Trial) -> None:
    assert a.limbs == b.limbs
    assert [c.name for c in a.channels] == [c.name for c in b.channels]
    for lb in a.limbs:
        np.testing.assert_array_equal(a.records[lb].time_ms, b.records[lb].time_ms)
        np.testing.assert_array_equal(a.records[lb].values, b.records[lb].values)


@pytest.fixture(scope="module")
def sample() -> Trial:
    return read_log(SAMPLE)


# ------------------------------------------------------------------------------------------- profiles
def test_shipped_profiles_load_and_describe_their_channels():
    assert {"minitaur", "unitree-go1", "ghost-vision60"} <= set(shipped_profiles())
    m = load_profile("minitaur")
    assert [c.name for c in m.channels] == ["position_m", "velocity_mps", "current_alpha_A", "current_beta_A"]
    assert (m.motion.channel, m.motion.rms_threshold, m.rate_hz) == ("velocity_mps", 0.1, 60.0)
    u = load_profile("unitree-go1")
    assert len(u.channels) == 9 and u.channels[0].name == "hip_q" and u.channels[0].unit == "rad"
    assert {m.name: m.limb for m in u.limbs} == {"FR": Limb.RF, "FL": Limb.LF, "RR": Limb.RB, "RL": Limb.LB}
    assert len(u.joint_names()) == 12 and u.csv_columns(Limb.RF)[:2] == ("FR_hip_q", "FR_hip_dq")
    assert len(load_profile("ghost-vision60").joint_names()) == 12


def _profile_text(**edits) -> str:
    base = {
        "head": 'name = "bot"\nrate_hz = 100\n[motion]\nchannel = "knee_dq"\nrms_threshold = 1.0\n'
                '[joints.knee]\nchannels = [{ name = "dq", source = "velocity", unit = "rad/s" }]\n',
        "LF": '[limbs.A]\nlimb = "LF"\njoints = { knee = "a_knee" }\n',
        "RF": '[limbs.B]\nlimb = "RF"\njoints = { knee = "b_knee" }\n',
    }
    base.update(edits)
    return "".join(base.values())


@pytest.mark.parametrize("edit, key, words", [
    ({"RF": '[limbs.B]\nlimb = "RF"\njoints = { elbow = "b_elbow" }\n'}, "limbs.B.joints.elbow", "unknown joint"),
    ({"RF": '[limbs.B]\nlimb = "RF"\njoints = {}\n'}, "limbs.B.joints", "at least one joint"),
    ({"RF": '[limbs.B]\nlimb = "RF"\njoints = { knee = "a_knee" }\n'}, "limbs.B.joints.knee", "already in limb"),
    ({"RF": '[limbs.B]\nlimb = "RF"\nfoot = 1\njoints = { knee = "b_knee" }\n'}, "limbs.B.foot", "unknown key"),
    ({"RF": '[limbs.B]\nlimb = "XX"\njoints = { knee = "b_knee" }\n'}, "limbs.B.limb", "unknown limb"),
])
def test_a_bad_profile_is_refused_naming_the_file_and_the_key(tmp_path, edit, key, words):
    path = tmp_path / "bot.toml"
    path.write_text(_profile_text(**edit))
    with pytest.raises(ProfileError) as e:
        load_profile(str(path))
    assert str(path) in str(e.value) and key in str(e.value) and words in str(e.value)
    assert e.value.key == key


def test_a_bad_profile_is_named_in_the_cli(tmp_path, capsys):
    path = tmp_path / "bot.toml"
    path.write_text(_profile_text(RF='[limbs.B]\nlimb = "RF"\njoints = {}\n'))
    bag = write_joint_bag(read_log(SAMPLE), tmp_path / "bag")
    assert main(["--profile", str(path), "inspect", "--json", str(bag)]) == 2  # every file failed: bad input
    row = json.loads(capsys.readouterr().out)[0]
    assert "limbs.B.joints" in row["error"] and str(path) in row["error"]


# ------------------------------------------------------------------------------------------- bags
@pytest.mark.parametrize("storage, name", [("mcap", "bag_mcap"), ("sqlite3", "bag_sqlite"), ("ros1", "b.bag")])
def test_a_bag_holds_the_text_logs_records_exactly(tmp_path, sample, storage, name):
    out = write_joint_bag(sample, tmp_path / name, storage=storage)
    if storage != "ros1":
        assert (out / "metadata.yaml").is_file()
    trial = read_any(out)
    _same_records(sample, trial)
    assert trial.report.lines_read > 0 and trial.report.skipped == 0
    g0, g1 = sample.grid(), trial.grid()
    assert (g1.missing, g1.gap_runs(), g1.duplicates) == (g0.missing, g0.gap_runs(), g0.duplicates)
    assert g0.missing > 0  # the sample has dropped records: the gaps are counted the same way


def _joint_state_schema() -> tuple[str, str]:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    return JOINT_STATE, ts.generate_msgdef(JOINT_STATE, ros_version=2)[0]


def _write_mcap(path: Path, messages, *, topic="/joint_states", chunk_size=1 << 20) -> bytes:
    """A ROS 2 MCAP file written with mcap_ros2's writer; ``messages``: (t_ms, names, pos, vel, eff)."""
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size)
    schema = w.register_msgdef(*_joint_state_schema())
    for t, names, pos, vel, eff in messages:
        ns = int(round(t * 1e6))
        w.write_message(topic, schema, {"header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9},
                                                   "frame_id": ""},
                                        "name": list(names), "position": list(pos), "velocity": list(vel),
                                        "effort": list(eff)}, log_time=ns, publish_time=ns)
    w.finish()
    data = buf.getvalue()
    if path is not None:
        path.write_bytes(data)
    return data


def test_a_plain_mcap_file_from_the_mcap_library_reads_like_the_bag(tmp_path, sample):
    from limbwatch.bags import joint_state_messages

    prof = load_profile("minitaur")
    _write_mcap(tmp_path / "cap.mcap", joint_state_messages(sample, prof))
    _same_records(sample, read_any(tmp_path / "cap.mcap"))


def _two_limb_messages(n=40, *, drop=()):
    """Messages of the minitaur profile, every limb, 60 Hz; ``drop``: (k, joint) left out of message k."""
    prof = load_profile("minitaur")
    out = []
    for k in range(n):
        names, pos, vel, eff = [], [], [], []
        for m in prof.limbs:
            for role, j in m.joints:
                if (k, j) in drop:
                    continue
                names.append(j)
                pos.append(0.15 + 0.001 * k if role == "extension" else float("nan"))
                vel.append(0.01 if role == "extension" else float("nan"))
                eff.append(1.0 + m.limb.code if role != "extension" else float("nan"))
        out.append((1000.0 + k * 1000.0 / 60, names, pos, vel, eff))
    return out


def test_skips_and_gaps_in_a_bag_are_counted_not_raised(tmp_path):
    msgs = _two_limb_messages(drop={(5, "LF_motor_beta"), (9, "RB_extension"), (9, "RB_motor_alpha"),
                                    (9, "RB_motor_beta")})
    msgs[12][2][0] = float("nan")  # LF's extension at message 13 is not finite
    _write_mcap(tmp_path / "s.mcap", msgs)
    t = read_any(tmp_path / "s.mcap")
    r = t.report
    assert r.skipped_by_reason["missing_joint"] == 1 and r.examples["missing_joint"] == [6]
    assert r.skipped_by_reason["non_finite"] == 1 and r.examples["non_finite"] == [13]
    assert len(t.records[Limb.LF]) == 38 and len(t.records[Limb.RB]) == 39  # RB absent from message 10: a gap
    g = t.grid()
    assert g.missing == 3 and sorted((lb.name, s, n) for lb, s, n in g.gap_runs()) == \
        [("LF", 5, 1), ("LF", 12, 1), ("RB", 9, 1)]


def test_bad_bags_are_clear_input_errors(tmp_path, sample):
    # a joint of the profile no message names
    msgs = [(t, n[:-1], p[:-1], v[:-1], e[:-1]) for t, n, p, v, e in _two_limb_messages()]
    _write_mcap(tmp_path / "m.mcap", msgs)
    with pytest.raises(InputError, match=r"joint 'RB_motor_beta' .* is in no JointState message") as e:
        read_bag(tmp_path / "m.mcap", profile="minitaur")
    assert str(tmp_path / "m.mcap") in str(e.value)
    # a topic of another type, and a bag without any JointState topic
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(tmp_path / "imu", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/imu", "std_msgs/msg/Float64", typestore=ts)
        w.write(c, 1, ts.serialize_cdr(ts.types["std_msgs/msg/Float64"](data=1.0), "std_msgs/msg/Float64"))
    with pytest.raises(InputError, match=r"no sensor_msgs/msg/JointState topic .*/imu"):
        read_any(tmp_path / "imu")
    with pytest.raises(InputError, match=r"topic '/imu' carries std_msgs/msg/Float64"):
        read_any(tmp_path / "imu", topic="/imu")
    with pytest.raises(InputError, match=r"no topic '/js'"):
        read_any(tmp_path / "imu", topic="/js")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_a_truncated_bag_is_an_input_error_or_a_counted_skip(tmp_path, sample, storage, capsys):
    out = write_joint_bag(sample, tmp_path / ("b.bag" if storage == "ros1" else "b"), storage=storage)
    data_file = out if storage == "ros1" else next(p for p in out.iterdir() if p.suffix in (".mcap", ".db3"))
    raw = data_file.read_bytes()
    data_file.write_bytes(raw[: len(raw) // 2])
    try:
        t = read_any(out)
    except InputError as exc:
        assert str(out) in str(exc)
    else:  # what came before the cut is kept, and the cut is counted
        assert t.report.skipped_by_reason.get("truncated", 0) == 1
        assert 0 < t.n_records < sample.n_records
    assert main(["inspect", "--json", str(out)]) in (0, 2)  # an error row (bad input) or a summary, never a traceback
    row = json.loads(capsys.readouterr().out)[0]
    assert ("error" in row) or row["records"] > 0


# ------------------------------------------------------------------------------------------- CSV
def test_joint_csv_round_trip_and_a_missing_column(tmp_path, sample):
    write_joint_csv(sample, tmp_path / "j.csv", profile="minitaur")
    head = (tmp_path / "j.csv").read_text().splitlines()[0].split(",")
    assert head[:3] == ["time_ms", "LF_position_m", "LF_velocity_mps"]
    t = read_any(tmp_path / "j.csv")
    _same_records(sample, t)
    assert t.grid().missing == sample.grid().missing
    bad = tmp_path / "bad.csv"
    bad.write_text("time_ms,FL_hip_q\n1,0.1\n")
    with pytest.raises(InputError, match=r"bad.csv:1: no column 'FL_hip_dq' \(profile 'unitree-go1', limb FL\)"):
        read_joint_csv(bad, profile="unitree-go1")


# ------------------------------------------------------------------------------------------- datasets
def test_a_dataset_of_bags_is_found_and_loaded(tmp_path, sample):
    write_joint_bag(sample, tmp_path / "N" / "t0")
    write_joint_bag(sample, tmp_path / "LF" / "t1.bag", storage="ros1")
    write_joint_csv(sample, tmp_path / "RB" / "t2.csv")
    found = discover_logs(tmp_path)
    assert [p.relative_to(tmp_path).as_posix() for p in found] == ["LF/t1.bag", "N/t0", "RB/t2.csv"]
    ds = load_dataset(tmp_path)
    assert [i.condition for i in ds.infos] == [Condition.LF, Condition.N, Condition.RB]
    for t in ds.load_all():
        _same_records(sample, t)


def test_simulate_writes_the_text_logs_records_as_a_bag(tmp_path):
    """What `simulate --format rosbag2` writes for a trial: the records its text log holds, exactly."""
    from limbwatch.sim.dataset import _write_trial

    data = SAMPLE.read_bytes()  # a simulated capture, with its serial artefacts
    _write_trial(tmp_path / "N" / "trial_000", data, "rosbag2")
    _same_records(parse_log_bytes(data), read_any(tmp_path / "N" / "trial_000"))


# ------------------------------------------------------------------------------------------- the pipeline
@pytest.fixture(scope="module")
def quick_pair(quick_dataset, default_model, tmp_path_factory):
    """The quick dataset as text logs and as rosbag2 bags (what --format rosbag2 writes), and the shared default
    model (conftest: trained on the text logs, split seed 0)."""
    root = tmp_path_factory.mktemp("quickbags")
    bags = root / "bags"
    rows = []
    for info in load_dataset(quick_dataset).infos:
        rel = info.path.relative_to(quick_dataset).with_suffix("")
        write_joint_bag(parse_log_bytes(info.path.read_bytes()), bags / rel)
        rows.append({"file": rel.as_posix(), "condition": info.condition.value,
                     "fault_time_ms": info.fault_time_ms})
    write_manifest(bags / "manifest.csv", rows)
    return quick_dataset, bags, default_model


def test_bags_give_the_text_logs_verdicts_and_diagnostics_mcap(quick_pair, tmp_path, capsys):
    text, bags, model = quick_pair
    # the model's test part (one intact trial, one whole-trial loss per limb: no fit or setting saw them) and a
    # mid-run fault of the training part (bag and text log must agree on it too; it is not scored)
    held_out = [str(Path(p["file"]).with_suffix("").as_posix()) for p in
                read_bundle_json(model)["data"]["parts"]["test"]]
    assert len(held_out) == 5
    picks = (*held_out, "RB/trial_020")
    tfiles = [str(text / f"{p}.txt") for p in picks]  # each condition, and a mid-run fault
    bfiles = [str(bags / p) for p in picks]
    assert [Path(f).stem for f in tfiles] == [Path(f).name for f in bfiles]
    capsys.readouterr()
    assert main(["diagnose", str(model), *tfiles, "--json"]) == 0
    t_out = json.loads(capsys.readouterr().out)
    out = tmp_path / "D.mcap"
    assert main(["diagnose", str(model), *bfiles, "--json", "--diagnostics-mcap", str(out)]) == 0
    b_out = json.loads(capsys.readouterr().out)
    # the same verdicts; "trained on" is told by a file's bytes, and a bag's are not its text log's
    other = ("file", "seen_in_training")
    for a, b in zip(t_out, b_out, strict=True):
        assert {k: v for k, v in a.items() if k not in other} == {k: v for k, v in b.items() if k not in other}
    assert [r["right"] for r in b_out] == [True] * len(picks)
    truth = {Path(i.path).name: i.condition.value for i in load_dataset(bags).infos}
    # every verdict right on the held-out trials (the mid-run one was trained on: not a measure)
    assert all(r["verdict"] == truth[Path(r["file"]).name] for r in b_out[:len(held_out)]), b_out
    assert any(r["verdict"] != "N" for r in b_out) and any(r["verdict"] == "N" for r in b_out)
    # the DiagnosticArray file: read back with mcap and its ROS 2 decoder
    msgs = read_diagnostics(out)
    assert not list(tmp_path.glob(".D.mcap.*"))  # written through a temporary file, renamed
    assert {m[0] for m in msgs} == {TOPIC} and {m[1] for m in msgs} == {SCHEMA_NAME}
    by_file: dict[str, list] = {}
    for _topic, _schema, log_ns, msg in msgs:
        assert len(msg.status) == 5 and msg.status[0].name == "limbwatch: robot"
        for st in msg.status:
            assert {v.key for v in st.values} == VALUE_KEYS and st.level in (0, 1, 2, 3)
        stamp_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert stamp_ns == log_ns
        by_file.setdefault(msg.status[0].hardware_id, []).append((stamp_ns, msg))
    assert set(by_file) == set(bfiles)
    levels = {"N": 0, "unknown": 1}
    for r in b_out:
        seq = sorted(by_file[r["file"]], key=lambda x: x[0])
        last = seq[-1][1]
        vals = {v.key: v.value for v in last.status[0].values}
        assert vals["verdict"] == r["verdict"] and vals["recovery_gait"] == r["recovery_gait"]
        assert vals["fault"] == (r["fault"] or "")
        assert last.status[0].level == levels.get(r["verdict"], 2)
        lost = [s for s in last.status[1:] if s.level == 2]
        assert [s.name.split()[1] for s in lost] == ([r["verdict"]] if r["verdict"] not in levels else [])
        # stamped with the log's time: the controller clock of the trial
        trial = read_any(r["file"])
        assert seq[0][0] / 1e6 == pytest.approx(trial.t0_ms) and seq[-1][0] / 1e6 <= trial.t0_ms + \
            1000 * trial.duration_s + 1


def test_monitor_replays_a_bag_as_it_follows_the_text_log(quick_pair, tmp_path, capsys):
    text, bags, model = quick_pair
    name = "LF/trial_006"
    assert main(["monitor", str(model), "--bag", str(bags / name), "--jsonl", str(tmp_path / "b.jsonl"),
                 "--diagnostics-mcap", str(tmp_path / "M.mcap")]) == 0
    assert main(["monitor", str(model), "--follow", str(text / f"{name}.txt"), "--exit-idle", "0.3",
                 "--jsonl", str(tmp_path / "t.jsonl")]) == 0
    def verdicts(p):
        return [json.loads(x) for x in p.read_text().splitlines() if '"verdict"' in x]
    vb, vt = verdicts(tmp_path / "b.jsonl"), verdicts(tmp_path / "t.jsonl")
    assert vb == vt and vb[-1]["verdict"] == "LF"
    msgs = read_diagnostics(tmp_path / "M.mcap")
    assert msgs and {m[1] for m in msgs} == {SCHEMA_NAME}
    assert {v.key: v.value for v in msgs[-1][3].status[0].values}["verdict"] == "LF"


def test_monitor_follows_an_mcap_file_while_it_is_written(sample, tmp_path):
    """McapFollowSource on a file that grows mid-record: the records come out once complete, in order."""
    from limbwatch.bags import joint_state_messages
    from limbwatch.logs import Record
    from limbwatch.stream.clock import ManualClock
    from limbwatch.stream.joints import McapFollowSource
    from limbwatch.stream.sources import IDLE, Link

    trial = sample
    data = _write_mcap(None, joint_state_messages(trial, load_profile("minitaur")), chunk_size=4096)
    path = tmp_path / "live.mcap"
    cut = len(data) // 2 + 3  # inside a record
    path.write_bytes(data[:cut])
    clock = ManualClock()
    src = McapFollowSource(path, profile="minitaur", clock=clock, poll_s=0.05, stop_after_idle_s=5.0)
    got, links, appended = [], [], False
    for item in src:
        if isinstance(item, Record):
            got.append(item)
        elif isinstance(item, Link):
            links.append(item.state)
        elif item is IDLE and not appended:
            n_half = len(got)
            with open(path, "ab") as fh:
                fh.write(data[cut:])
            appended = True
    assert links == ["connected"] and 0 < n_half < trial.n_records
    assert len(got) == trial.n_records  # the writer's footer ends the source
    for lb in ARRAY_ORDER:
        mine = [r for r in got if r.limb is lb]
        np.testing.assert_array_equal([r.time_ms for r in mine], trial.records[lb].time_ms)
        np.testing.assert_array_equal(np.array([r.values for r in mine]), trial.records[lb].values)


# ------------------------------------------------------------------------------------------- 12 joints
def _unitree_trial(cond: Condition, seed: int, fault_s: float | None = None) -> Trial:
    """The synthetic pronking gait, carried by a 12-joint leg: hip (abduction), thigh and calf, q/dq/tau."""
    from limbwatch.detect._synthetic import synthetic_trial

    base = synthetic_trial(cond, seed=seed, duration_s=12.0, rate_hz=100.0, fault_time_s=fault_s)
    rng = np.random.default_rng(seed + 7)
    prof = load_profile("unitree-go1")
    records = {}
    for lb, rec in base.records.items():
        pos, vel, ia, ib = (rec.values[:, c] for c in range(4))
        n = len(rec)
        cols = [0.02 * rng.standard_normal(n), 0.05 * rng.standard_normal(n), 0.5 + 0.1 * ia,
                0.8 + 4.0 * (pos - 0.17), 4.0 * vel, 0.3 * ia,
                -1.6 - 6.0 * (pos - 0.17), -6.0 * vel, 0.4 * ib]
        records[lb] = type(rec)(rec.time_ms.copy(), np.column_stack(cols))
    return Trial(records=records, channels=prof.channels, motion=prof.motion)


@pytest.fixture(scope="module")
def unitree_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("go1")
    rows = []
    k = 0
    for cond, count in ((Condition.N, 6), (Condition.LF, 3), (Condition.RF, 3), (Condition.LB, 3), (Condition.RB, 3)):
        for i in range(count):
            name = f"{cond.value}/go1_{i:02d}"
            write_joint_bag(_unitree_trial(cond, seed=1000 + k), root / name, profile="unitree-go1")
            rows.append({"file": name, "condition": cond.value})
            k += 1
    write_manifest(root / "manifest.csv", rows)
    return root


def test_a_12_joint_robot_trains_and_diagnoses_with_the_default_model(unitree_bags, tmp_path, capsys):
    from limbwatch.detect.bundle import load_bundle

    assert main(["train", str(unitree_bags), "--out", str(tmp_path / "m")]) == 0
    det = load_bundle(tmp_path / "m").detector
    assert len(det.channels_) == 9 and det.channels_[0] == "hip_q"
    test = [r["file"] for r in json.loads((tmp_path / "m" / "bundle.json").read_text())["data"]["parts"]["test"]]
    files = [str(unitree_bags / f) for f in test]
    capsys.readouterr()
    out = tmp_path / "go1.mcap"
    assert main(["diagnose", str(tmp_path / "m"), *files, "--json", "--diagnostics-mcap", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    # the same bar as the Minitaur synthetic data (test_diagnose): every held-out trial named right
    assert [r["verdict"] for r in res] == [Path(f).parent.name for f in files]
    names = {s.name for *_, m in read_diagnostics(out) for s in m.status}
    assert "limbwatch: FR leg (right-front)" in names  # the robot's own limb names
    # replayed as a stream, the monitor ends on the batch verdict
    lost = next(f for f in files if Path(f).parent.name != "N")
    assert main(["monitor", str(tmp_path / "m"), "--bag", lost, "--jsonl", str(tmp_path / "e.jsonl")]) == 0
    ev = [json.loads(x) for x in (tmp_path / "e.jsonl").read_text().splitlines() if '"verdict"' in x]
    assert ev[-1]["verdict"] == Path(lost).parent.name


@pytest.fixture(scope="module")
def unitree_features(unitree_bags):
    from limbwatch.detect.features import dataset_features
    from limbwatch.splits import split_trials

    ds = load_dataset(unitree_bags)
    sp = split_trials(ds.labeled(), seed=0)
    return tuple(dataset_features(ds, p) for p in (sp.train, sp.val, sp.test))


@pytest.mark.parametrize("model", ["iforest", "pca", "winstats", "dense16", "conv1d", "paper"])
def test_every_model_scores_nine_channels_per_limb(unitree_features, model):
    """Batch and streaming scores of every detector on the 12-joint robot (nothing assumes four channels)."""
    from limbwatch.detect import registry
    from limbwatch.diagnose import Diagnoser

    tr, va, te = unitree_features
    cls = registry.get_detector_class(model)
    det = cls(cls.quick_config(seed=0)).fit([f for f in tr if f.condition is Condition.N][:3], va)
    assert len(det.channels_) == 9
    f = te[0]
    s = np.asarray(det.score_trial(f))
    assert s.shape == (f.grid.n_ticks, 4) and np.isfinite(s[f.motion]).any()
    diag = Diagnoser(det).fit()  # uncalibrated defaults
    a = diag.diagnose_trial(f)
    diag.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
    for k, tk in zip(range(500), f.grid.ticks()):  # streaming = batch, tick by tick (rest, then the gait)
        got = diag.update_one(tk)
        assert got.verdict is a.trace.verdict_at(k), k


def test_a_profile_toml_beside_the_logs_is_used(tmp_path):
    """A user's own robot: two legs' worth of names of their own, found as profile.toml in the dataset folder."""
    (tmp_path / "profile.toml").write_text(_profile_text())
    prof = load_profile(str(tmp_path / "profile.toml"))
    n = 120
    t = 1000.0 + 10.0 * np.arange(n)
    vals = np.sin(np.arange(n) / 5.0)[:, None, None] * np.ones((1, 2, 1))
    trial = Trial.from_arrays(t, vals, limbs=(Limb.LF, Limb.RF), channels=prof.channels, motion=prof.motion)
    write_joint_bag(trial, tmp_path / "N" / "run1", profile=prof)
    got = read_any(tmp_path / "N" / "run1")
    assert [c.name for c in got.channels] == ["knee_dq"] and got.motion == prof.motion
    assert got.limb_names == {Limb.LF: "A", Limb.RF: "B"}
    _same_records(trial, got)
    with pytest.raises(InputError, match="match no shipped profile"):  # without it: no profile fits
        (tmp_path / "profile.toml").unlink()
        read_any(tmp_path / "N" / "run1")


def test_a_simulated_bag_carries_the_motor_angles_on_the_text_logs_ticks(tmp_path):
    """`simulate --format rosbag2`: the motor joints' position and velocity are the motors' angles and
    velocities as the simulator measured them, on the ticks the text log kept, consistent with the logged
    extension through the five-bar kinematics."""
    from dataclasses import replace

    from rosbags.highlevel import AnyReader

    from limbwatch.sim import kinematics as kin
    from limbwatch.sim.dataset import _write_trial, preset_specs, simulate_one
    from limbwatch.sim.robot import SIDE_SIGN

    spec = replace(preset_specs("tiny")[1], gait_s=1.5, stand_before_s=1.0, stand_after_s=1.0)  # LF lost
    _, data, _, motors = simulate_one(spec, with_motors=True)
    bag = tmp_path / "LF" / "trial_001"
    _write_trial(bag, data, "rosbag2", motors)
    text = parse_log_bytes(data)
    _same_records(text, read_any(bag))  # the profile's channels: still the text log's records exactly

    rows: dict[Limb, list] = {limb: [] for limb in ARRAY_ORDER}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            t = msg.header.stamp.sec * 1000.0 + msg.header.stamp.nanosec / 1e6
            at = {n: i for i, n in enumerate(msg.name)}
            for limb in ARRAY_ORDER:
                if f"{limb.name}_extension" not in at:
                    continue
                a, b, e = (at[f"{limb.name}_{j}"] for j in ("motor_alpha", "motor_beta", "extension"))
                rows[limb].append((t, msg.position[a], msg.position[b], msg.velocity[a], msg.velocity[b],
                                   msg.position[e], msg.velocity[e]))
    for j, limb in enumerate(ARRAY_ORDER):
        got = np.array(rows[limb])
        rec = text.records[limb]
        # one message per record the text log kept (a dropped or garbled line is absent from both)
        np.testing.assert_array_equal(np.rint(got[:, 0]), rec.time_ms)
        q_a, q_b, dq_a, dq_b, ext, dext = got[:, 1:].T
        assert np.isfinite(got).all()
        theta, psi = kin.leg_from_motor_angles(q_a, q_b, SIDE_SIGN[j])
        # the five-bar's range: the spread inside (0, pi) (extension 0.085-0.315 m), the toe below the hip
        assert (psi > 0.05).all() and (psi < np.pi - 0.05).all(), (limb, psi.min(), psi.max())
        assert (np.abs(theta) < np.pi / 2).all(), (limb, np.abs(theta).max())
        # the logged extension is the motors' spread through the kinematics: up to the text log's 4 decimals
        # (5e-5 m) in the pronk, and the repeated standing ticks' encoder noise (0.12 m/rad x 4e-4 rad, and
        # their 14-bit quantisation): well within 0.3 mm; a motor angle off by one encoder step of 3.8e-4 rad
        # is ~0.05 mm.
        err = np.abs(kin.extension_from_spread(psi) - ext)
        assert err.max() < 3e-4, (limb, err.max())
        # the velocities: the extension rate is dr/dpsi * dpsi, with its noise (0.004 m/s) and the motors'
        # (0.05 rad/s each, 0.12 m/rad x 0.05/sqrt(2) = 0.004 m/s): the residual's RMS within 3x their sum
        dr = kin.extension_derivative(psi) * (-0.5 * (dq_a + dq_b))
        assert np.sqrt(np.mean((dr - dext) ** 2)) < 3 * 0.008, limb
        assert np.abs(dq_a).max() > 1.0  # the legs moved: the velocities are measured, not zeros


def test_diagnostics_carry_the_fault_kind_and_its_recovery_gait():
    """A weak motor's status says so and asks for the spare gait; a set of kinds that cannot be told apart is
    written as such and takes the tripod; no limb named: no kind."""
    from limbwatch.diagnostics import ERROR, OK, Snapshot, statuses
    from limbwatch.limbs import FaultKind
    from limbwatch.verdict import Verdict

    thr = {lb: 1.0 for lb in Limb}
    weak = statuses(Snapshot(time_ms=0.0, verdict=Verdict.LF, confidence=0.9, thresholds=thr,
                             fault=(FaultKind.WEAK,)))
    vals = {v["key"]: v["value"] for v in weak[0]["values"]}
    assert vals["fault"] == "weak" and vals["recovery_gait"] == "spare_LF"
    assert weak[0]["level"] == ERROR and weak[0]["message"].startswith("LF weak")
    lf = next(st for st in weak[1:] if st["level"] == ERROR)
    assert "LF" in lf["name"] and lf["message"] == "weak"
    both = statuses(Snapshot(time_ms=0.0, verdict=Verdict.RB, confidence=0.9, thresholds=thr,
                             fault=(FaultKind.LOST, FaultKind.LOWER)))
    vals = {v["key"]: v["value"] for v in both[0]["values"]}
    assert vals["fault"] == "lost|lower" and vals["recovery_gait"] == "tripod_no_RB"
    ok = statuses(Snapshot(time_ms=0.0, verdict=Verdict.N, confidence=0.9, thresholds=thr))
    assert ok[0]["level"] == OK and {v["key"]: v["value"] for v in ok[0]["values"]}["fault"] == ""


# ------------------------------------------------------------------------------------------- the A1's bag
def _a1_trial(seed: int = 3) -> Trial:
    """A synthetic A1 log (the `a1` profile's channels: q, dq, tau and current per motor) whose torque and
    current differ everywhere, so that a reader giving one for the other is seen."""
    prof = load_profile("a1")
    rng = np.random.default_rng(seed)
    n = 400
    t = np.round(np.arange(n) * 2.0, 3)  # 500 Hz
    records = {}
    for lb in ARRAY_ORDER:
        cols = []
        for _role in prof.roles:
            q = 0.3 * np.sin(2 * np.pi * 2.0 * t / 1000 + lb.code) + 0.01 * rng.standard_normal(n)
            tau = 5.0 * np.cos(2 * np.pi * 2.0 * t / 1000 + lb.code) + 0.1 * rng.standard_normal(n)
            cols += [q, np.gradient(q, t / 1000), tau, 1.0 + 3.0 * np.abs(tau)]
        records[lb] = LimbRecords(t.copy(), np.column_stack(cols))
    return Trial(records=records, channels=prof.channels, motion=prof.motion)


def test_an_a1_bag_carries_the_torque_as_effort_and_no_current(tmp_path):
    """A JointState message has one effort per joint: the A1's bag holds tau (N m) there, and its winding
    current (source "none" in a1.toml) is in the joint CSV only, never read back as torque or written as effort."""
    from limbwatch.profiles import ProfileError

    trial = _a1_trial()
    prof = load_profile("a1")
    assert [s.channel.name for s in prof.sources if s.field == "none"] == ["hip_current_A", "thigh_current_A",
                                                                            "calf_current_A"]
    bag = write_joint_bag(trial, tmp_path / "a1bag", profile="a1")
    msgs = list(read_bag_messages(bag))
    assert msgs and all(len(m.effort) == 12 for m in msgs)
    for profile in ("a1", None):  # named, and found from the joint names
        got = read_any(bag, profile=profile)
        names = [c.name for c in got.channels]
        assert names == ["hip_q_rad", "hip_dq_radps", "hip_tau_Nm", "thigh_q_rad", "thigh_dq_radps", "thigh_tau_Nm",
                         "calf_q_rad", "calf_dq_radps", "calf_tau_Nm"], names
        src_names = [c.name for c in trial.channels]
        for lb in ARRAY_ORDER:
            want = trial.records[lb].values[:, [src_names.index(nm) for nm in names]]
            np.testing.assert_array_equal(got.records[lb].values, want)  # tau is tau, not the current
    # the joint CSV keeps all four channels per motor
    write_joint_csv(trial, tmp_path / "a1.csv", profile="a1")
    back = read_joint_csv(tmp_path / "a1.csv", profile="a1")
    assert [c.name for c in back.channels] == [c.name for c in trial.channels]
    for lb in ARRAY_ORDER:
        np.testing.assert_allclose(back.records[lb].values, trial.records[lb].values, rtol=0, atol=1e-6)
    # a profile that maps two channels of a joint to one JointState field is refused, naming the key
    path = tmp_path / "two.toml"
    path.write_text(_profile_text(head='name = "bot"\nrate_hz = 100\n[motion]\nchannel = "knee_dq"\n'
                                       'rms_threshold = 1.0\n[joints.knee]\nchannels = [{ name = "dq", source = '
                                       '"velocity", unit = "rad/s" }, { name = "tau", source = "effort", unit = "N m" }'
                                       ', { name = "i", source = "effort", unit = "A" }]\n'))
    with pytest.raises(ProfileError, match=r"two\.toml.*joints\.knee\.channels\[2\]\.source: 'effort' is already"):
        load_profile(str(path))


def read_bag_messages(bag: Path):
    """The JointState messages of a rosbag2 folder, decoded by rosbags (independent of limbwatch's reader)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        for conn, _t, raw in r.messages(connections=[c for c in r.connections if c.msgtype.endswith("JointState")]):
            yield r.deserialize(raw, conn.msgtype)


def test_a_joint_csv_in_seconds_reads_as_milliseconds(tmp_path, sample):
    """``time_s`` is scaled to the trial's ms (a mutant reading seconds as ms survived the readers' tests, issue 32)."""
    write_joint_csv(sample, tmp_path / "ms.csv", profile="minitaur")
    lines = (tmp_path / "ms.csv").read_text().splitlines()
    head = lines[0].split(",")
    assert head[0] == "time_ms"
    rows = [ln.split(",") for ln in lines[1:]]
    sec = ["time_s," + ",".join(head[1:])] + [",".join([repr(float(r[0]) / 1000.0), *r[1:]]) for r in rows]
    (tmp_path / "s.csv").write_text("\n".join(sec) + "\n")
    a, b = read_any(tmp_path / "ms.csv"), read_any(tmp_path / "s.csv")
    for lb in a.limbs:
        np.testing.assert_allclose(b.records[lb].time_ms, a.records[lb].time_ms, rtol=0, atol=1e-6)
