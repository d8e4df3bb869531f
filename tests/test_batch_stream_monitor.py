"""Batch = streaming = ``monitor`` on the same capture, for every registered model, with gaps and jitter.

One capture (a short synthetic trial written as a gait log, with per-record timestamp
jitter and dropped records) is judged three ways by the same calibrated Diagnoser:

1. **batch**: the file read back (``read_log``), ``Diagnoser.diagnose_trial`` (what
   ``limbwatch diagnose`` and ``evaluate`` do);
2. **streaming**: the same grid fed tick by tick to ``Diagnoser.update_one``;
3. **monitor**: the capture's lines fed to :class:`~limbwatch.stream.Monitor` (what
   ``limbwatch monitor`` does: its own tick assembly from the records).

Batch and streaming must give the same verdict on every tick (the same recursion on
the same grid). The monitor assembles ticks itself and reports verdict *changes*; it
must give the same sequence of verdicts, each change at the same tick. Where they
legitimately differ, and by how much:

* **Time stamps, by less than one tick period.** The reader puts every record on the
  nearest tick of a grid anchored at the first record (``Trial.grid``) and stamps a
  tick with the grid time; the monitor's assembler joins records within 0.4 of a
  period and stamps a tick with a record's time. Under jitter (here < 0.2 period) the
  two stamps of one tick differ by up to the jitter, never by a whole period.
* **The monitor's guard on a limb that has been silent.** A new claim that a limb is
  lost needs that limb's own records, present at the tick and in at least 80 % of the
  last 30 ticks (``MonitorConfig.guard_min_presence``, ``guard_window_ticks``); else the
  monitor says ``unknown`` (the data is too poor) where the batch trace names the limb.
  The expected monitor sequence is the batch trace with that rule applied, computed
  here from the grid's presence; only ticks within 30 of a dropped record of the named
  limb can differ.
* Not drawn: a tick at which every limb is silent (the monitor has no tick there at
  all, the grid has an empty one), and gaps of 250 ms or more (the monitor's
  silent-limb stream fault); both are covered in ``test_stream.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from limbwatch.detect import registry
from limbwatch.detect.features import trial_features
from limbwatch.diagnose import Diagnoser, DiagnoserConfig
from limbwatch.diagnose.diagnoser import _CODE, TRACE_VERDICTS
from limbwatch.limbs import Condition
from limbwatch.logs import format_log_lines, read_log
from limbwatch.stream import IterSource, ManualClock, Monitor, MonitorConfig
from limbwatch.trial import Trial
from limbwatch.verdict import Tick, Verdict

PERIOD_MS = 1000.0 / 60.0
FAULTS = (Condition.LF, Condition.RF, Condition.LB, Condition.RB)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """Every registered model (its ``quick_config``) with a Diagnoser calibrated on short synthetic trials
    (the linear classifier, two calibration folds: the property is about agreement, not accuracy)."""
    from limbwatch.dataset import load_dataset
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.detect.features import dataset_features

    root = write_synthetic_dataset(tmp_path_factory.mktemp("bsm") / "data", seed=11,
                                   trials_per_condition={Condition.N: 4, **{c: 2 for c in FAULTS}},
                                   midrun_per_fault=1, duration_s=8.0)
    ds = load_dataset(root)
    labeled = ds.labeled()
    feats = dataset_features(ds, labeled)
    train = [f for f, i in zip(feats, labeled, strict=True) if i.path.name.endswith(("000.txt", "001.txt"))]
    val = [f for f in feats if f not in train]
    out = {}
    for name in registry.available():
        cls = registry.get_detector_class(name)
        det = cls(cls.quick_config(seed=0)).fit(train, val)
        out[name] = Diagnoser(det, DiagnoserConfig(classifier="linear", calibration_folds=2)).fit(train, val=val)
        assert out[name].detection_ == "learned"
    return out


def _capture(condition: Condition, seed: int, jitter_ms: float, drops: list[tuple[int, int, int]]) -> Trial:
    """A fresh synthetic trial (never in the calibration: another seed) with jitter and dropped records."""
    from limbwatch.detect._synthetic import synthetic_trial

    fault_s = 4.0 if not condition.is_intact else None
    tr = synthetic_trial(condition, seed=10_000 + seed, duration_s=8.0, fault_time_s=fault_s)
    g = tr.grid()
    n = g.n_ticks
    rng = np.random.default_rng(seed)
    t = g.t0_ms + 1000.0 * g.time_s
    times = np.round(t[:, None] + rng.uniform(-jitter_ms, jitter_ms, (n, 4)), 1)
    times[0] = t[0]  # the grid's anchor: the first record of each limb on time
    present = g.present.copy()
    for limb, start, length in drops:
        present[max(start, 1):start + length, limb] = False
    return Trial.from_arrays(times, g.values, present=present)


def _monitor_view(codes: np.ndarray, time_ms: np.ndarray, present: np.ndarray, limbs,
                  cfg: MonitorConfig = MonitorConfig()) -> list[tuple[float, Verdict]]:
    """The verdict changes the monitor should report for a batch trace: the first verdict, then each
    change, with the guard on a newly named limb whose records are missing (module docstring)."""
    out, last = [], None
    w = cfg.guard_window_ticks
    for k, c in enumerate(codes):
        v = TRACE_VERDICTS[int(c)]
        if v.limb is not None and v is not last:
            j = list(limbs).index(v.limb)
            share = present[max(0, k - w + 1):k + 1, j].mean()
            if share < cfg.guard_min_presence or not present[k, j]:
                v = Verdict.UNKNOWN
        if v is not last:
            out.append((float(time_ms[k]), v))
            last = v
    return out


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(name=st.sampled_from(registry.available()),
       condition=st.sampled_from((Condition.N, *FAULTS)),
       seed=st.integers(0, 10_000),
       jitter_ms=st.floats(0.0, 0.19 * PERIOD_MS),
       drops=st.lists(st.tuples(st.integers(0, 3), st.integers(0, 470), st.integers(1, 12)), max_size=4))
def test_batch_streaming_and_monitor_agree(calibrated, tmp_path, name, condition, seed, jitter_ms, drops):
    diag = calibrated[name]
    capture = _capture(condition, seed, jitter_ms, drops)
    assume(capture.grid().present.any(axis=1).all())  # no tick with every limb silent (docstring)
    path = tmp_path / f"capture-{name}-{seed}.txt"
    lines = format_log_lines(capture, precision=5, header=True)
    path.write_text("\n".join(lines) + "\n")

    f = trial_features(read_log(path), name=str(path))  # 1. batch, from the file
    batch = diag.diagnose_trial(f)
    g = f.grid
    time_ms = g.t0_ms + 1000.0 * g.time_s

    diag.reset()  # 2. streaming, tick by tick on the same grid
    codes = np.array([_CODE[diag.update_one(Tick(time_ms[k], g.values[k], g.present[k], g.limbs)).verdict]
                      for k in range(g.n_ticks)])
    np.testing.assert_array_equal(codes, batch.trace.verdict)

    diag.reset()  # 3. the monitor, from the capture's lines
    events = list(Monitor(diag, clock=ManualClock()).run(IterSource(path.read_text().splitlines())))
    diag.reset()
    assert not [e for e in events if e.sensor_fault], [e.describe() for e in events if e.sensor_fault]
    mon = [(e.time_ms, e.verdict) for e in events if e.verdict is not None]
    ref = _monitor_view(batch.trace.verdict, time_ms, g.present, g.limbs)
    assert [v for _, v in mon] == [v for _, v in ref], (mon, ref)
    for (tm, _), (tb, _) in zip(mon, ref, strict=True):
        assert abs(tm - tb) < PERIOD_MS, (tm, tb)
    if not drops:  # nothing for the guard to act on: the monitor ends where `diagnose` ends
        assert mon[-1][1] is batch.verdict


def test_monitor_and_diagnose_commands_agree_on_a_capture(default_model, midrun_heldout, tmp_path):
    """The two commands a user runs, on one held-out simulator capture (serial artefacts and all): ``limbwatch
    monitor MODEL - < capture`` and ``limbwatch diagnose MODEL capture --json`` give the same final verdict
    and the same alarm (the first verdict other than N), its time within one tick period (module docstring)."""
    import json
    import subprocess
    import sys

    capture = sorted(midrun_heldout.glob("*/trial_*.txt"))[0]
    run = [sys.executable, "-m", "limbwatch.cli"]
    d = subprocess.run([*run, "diagnose", str(default_model), str(capture), "--json"], capture_output=True,
                       text=True, timeout=300)
    assert d.returncode == 0, d.stderr
    diag = json.loads(d.stdout)[0]
    events = tmp_path / "events.jsonl"
    m = subprocess.run([*run, "monitor", str(default_model), "-", "--jsonl", str(events)],
                       stdin=capture.open("rb"), capture_output=True, timeout=300)
    assert m.returncode == 0, m.stderr
    verdicts = [e for e in map(json.loads, events.read_text().splitlines()) if e["event"] == "verdict"]
    alarms = [e for e in verdicts if e["verdict"] != "N"]
    assert diag["alarm_time_ms"] is not None and alarms
    assert abs(alarms[0]["time_ms"] - diag["alarm_time_ms"]) < PERIOD_MS, (alarms[0], diag["alarm_time_ms"])
    assert verdicts[-1]["verdict"] == diag["verdict"]


def test_monitor_told_the_gait_names_the_loss_sooner(default_model, midrun_heldout, tmp_path):
    """``limbwatch monitor MODEL - --gait pronk``: the controller's gait told, the loss signature names the lost
    limb sooner than the same command not told, on the same held-out capture; a bad gait is bad usage (2)."""
    import json
    import subprocess
    import sys

    from limbwatch.dataset import load_dataset

    info = sorted(load_dataset(midrun_heldout).labeled(), key=lambda i: str(i.path))[1]
    run = [sys.executable, "-m", "limbwatch.cli"]
    first = {}
    for told in (False, True):
        events = tmp_path / f"events-{told}.jsonl"
        m = subprocess.run([*run, "monitor", str(default_model), "-", "--jsonl", str(events),
                            *(["--gait", "pronk"] if told else [])],
                           stdin=info.path.open("rb"), capture_output=True, timeout=300)
        assert m.returncode == 0, m.stderr
        named = [e for e in map(json.loads, events.read_text().splitlines())
                 if e["event"] == "verdict" and e["verdict"] == info.condition.value]
        assert named, f"{info.path.name}: {info.condition.value} never named (told {told})"
        first[told] = named[0]["time_ms"]
        assert first[told] >= info.fault_time_ms
    assert first[True] < first[False], first
    bad = subprocess.run([*run, "monitor", str(default_model), "-", "--gait", "sideways"], stdin=subprocess.DEVNULL,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--gait" in bad.stderr
