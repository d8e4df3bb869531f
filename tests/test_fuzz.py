"""The fuzz harness: any bytes into every entry point that reads a log; no traceback out.

Two engines over one oracle (``tests/fuzzing.py``):

* **atheris** (coverage-guided, libFuzzer) mutates raw bytes from a seed corpus (the
  inputs that once crashed ``inspect``, the head of the shipped sample log) into the
  reader, ``Trial.grid()`` and the ``inspect`` row, in a subprocess for a bounded time;
* **Hypothesis** draws capture bytes from targeted strategies (random, huge, negative and
  duplicated time stamps, one limb only, a single record, NUL bytes, 10 MB lines, UTF-16
  and Latin-1 lines, byte-order marks, cut files) into the same checks, then ``diagnose``
  and the monitor in process, and the command line itself: ``inspect``, ``diagnose``,
  ``train`` on a folder with a hostile member, and ``monitor -`` in a real subprocess.

In the suite it is bounded (about 60 s on 2 cores, beside the shared model's training);
``make fuzz`` runs it longer: ``LIMBWATCH_FUZZ_SCALE`` multiplies the examples and
``LIMBWATCH_FUZZ_SECONDS`` is atheris's time.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, assume, example, given, settings
from hypothesis import strategies as st

import fuzzing
from limbwatch.cli import main
from limbwatch.limbs import Condition, Limb
from limbwatch.logs import Record, parse_line

ROOT = Path(__file__).resolve().parent.parent
HOSTILE = Path(__file__).resolve().parent / "data" / "hostile"
SAMPLE = ROOT / "src" / "limbwatch" / "data" / "sample_trial.txt"
SCALE = int(os.environ.get("LIMBWATCH_FUZZ_SCALE", "1"))
ATHERIS_SECONDS = int(os.environ.get("LIMBWATCH_FUZZ_SECONDS", "12"))
REGRESSIONS = sorted(p.read_bytes() for p in HOSTILE.glob("*.txt"))
# A user sees NumPy's RuntimeWarnings on stderr: on hostile input they are failures too.
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")
_SLOW_OK = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture]


def _fuzz(n: int, **kw):
    return settings(max_examples=n * SCALE, deadline=None, suppress_health_check=_SLOW_OK, derandomize=SCALE == 1,
                    **kw)


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    return env


# ------------------------------------------------------------------------------ coverage-guided
def test_atheris_coverage_guided_reader_grid_and_inspect(tmp_path):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    for p in HOSTILE.glob("*.txt"):
        shutil.copy(p, corpus / p.name)
    (corpus / "sample_head.txt").write_bytes(b"".join(SAMPLE.read_bytes().splitlines(keepends=True)[:40]))
    art = tmp_path / "artifacts"
    art.mkdir()
    argv = [sys.executable, str(ROOT / "tests" / "fuzz" / "fuzz_logs.py"), str(corpus),
            f"-max_total_time={ATHERIS_SECONDS}", "-max_len=8192", "-seed=1", f"-artifact_prefix={art}/",
            "-rss_limit_mb=2048", "-print_final_stats=1"]
    out = subprocess.run(argv, capture_output=True, text=True, env=_env(), timeout=ATHERIS_SECONDS + 120)
    crashes = sorted(art.glob("*"))
    found = "\n".join(f"{c.name}: {c.read_bytes()[:2000]!r}" for c in crashes)
    assert out.returncode == 0 and not crashes, f"atheris found a failing input:\n{found}\n{out.stderr[-4000:]}"
    runs = [ln for ln in out.stderr.splitlines() if ln.startswith("Done ")]
    assert runs and int(runs[-1].split()[1]) > 20, out.stderr[-2000:]  # it did run (thousands on an idle machine)


# ------------------------------------------------------------------------------ Hypothesis, in process
@_fuzz(150)
@given(data=fuzzing.hostile_logs(long_lines=True))
@example(data=REGRESSIONS[0])
@example(data=REGRESSIONS[1])
@example(data=fuzzing.LONG_LINES[0])
@example(data=fuzzing.LONG_LINES[1] + b"\n" + b"0,1,0.1,0,1,1\n")
@example(data=b"\x00" * 1000)
@example(data=b"0,5,1,1,1,1\n")
def test_fuzz_reader_grid_and_inspect_row(data):
    trial = fuzzing.check_reader(data, source="capture.txt")
    if trial is not None:
        fuzzing.check_grid(trial)
        fuzzing.check_inspect_row(trial)


@pytest.fixture(scope="module")
def diagnoser(tiny_model):
    from limbwatch.workflow.model import read_diagnoser

    return read_diagnoser(tiny_model)


@_fuzz(40)
@given(data=fuzzing.hostile_logs(max_records=120))
@example(data=REGRESSIONS[0])
@example(data=REGRESSIONS[1])
def test_fuzz_diagnose_and_monitor_in_process(diagnoser, data):
    with tempfile.TemporaryDirectory() as d:
        fuzzing.check_all(data, tmp=Path(d), diagnoser=diagnoser)


# ------------------------------------------------------------------------------ valid records planted among hostile bytes
_junk_only = st.lists(fuzzing._junk_line, max_size=40)


@st.composite
def planted_among_hostile(draw, hostile_records: bool = False):
    limbs = draw(st.sampled_from([(0, 1, 2, 3), (2,), (0, 3), (1, 2, 3)]))
    n = draw(st.integers(1, 80))
    t0 = draw(st.sampled_from([0.0, 1000.0, 123456.5, -5000.0]))
    vals = draw(st.lists(st.floats(-100, 100), min_size=4, max_size=4))
    planted = [f"{c},{t0 + k * fuzzing.TICK_MS!r},{vals[0] + k!r},{vals[1]!r},{vals[2]!r},{vals[3] - k!r}".encode()
               for k in range(n) for c in limbs]
    junk = draw(_junk_only)
    if hostile_records:
        junk += draw(fuzzing.record_lines(max_records=40))
    else:  # no junk line may itself be a record (then "every planted record and nothing else" is exact)
        junk = [b"\n".join(ln for ln in j.split(b"\n") if not isinstance(parse_line(ln), Record)) for j in junk]
    lines = list(planted)
    for j in junk:
        lines.insert(draw(st.integers(0, len(lines))), j)
    eol = draw(st.sampled_from([b"\n", b"\r\n"]))
    data = eol.join(lines) + eol
    return data, planted


def _by_limb(records) -> dict:
    out: dict = {}
    for r in records:
        out.setdefault(r.limb, []).append((r.time_ms, r.values))
    return out


@_fuzz(150)
@given(case=planted_among_hostile())
def test_fuzz_every_planted_record_is_kept_among_hostile_bytes(case):
    data, planted = case
    want = _by_limb(parse_line(p) for p in planted)
    assume(len(fuzzing.streamed_records(data)) == len(planted))  # a junk line's BOM did not make a record
    trial = fuzzing.check_reader(data)
    assert trial is not None
    got = {lb: [(float(t), tuple(float(v) for v in vals)) for t, vals in zip(r.time_ms, r.values, strict=True)]
           for lb, r in trial.records.items()}
    assert got == want
    assert fuzzing.check_grid(trial) is not None


@_fuzz(100)
@given(case=planted_among_hostile(hostile_records=True))
def test_fuzz_hostile_records_never_cost_more_records_than_they_add(case):
    """With hostile *records* too (random, huge, duplicated times for the same limbs) the reader
    keeps a longest in-order run per limb: at least as many records as were planted."""
    data, planted = case
    trial = fuzzing.check_reader(data)
    assert trial is not None
    for lb, recs in _by_limb(parse_line(p) for p in planted).items():
        assert len(trial.records[lb]) >= len(recs)


# ------------------------------------------------------------------------------ the command line
def _cli(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@_fuzz(25)
@given(data=fuzzing.hostile_logs(max_records=120))
@example(data=REGRESSIONS[0])
@example(data=REGRESSIONS[1])
@example(data=b"hello\n")
def test_fuzz_cli_inspect_and_diagnose(tiny_model, data):
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "capture.txt"
        f.write_bytes(data)
        rc, out, _ = _cli(["inspect", "--json", "--no-cache", str(f)])
        (row,) = json.loads(out)
        assert rc in (0, 2) and (rc == 2) == ("error" in row)
        if rc == 2:
            assert row["error"].startswith(f"{f}: ")
        rc, out, _ = _cli(["diagnose", str(tiny_model), str(f), "--json"])
        (res,) = json.loads(out)
        assert rc in (0, 2) and (rc == 2) == ("error" in res)
        if rc == 2:
            assert res["error"].startswith(f"{f}: ")


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    """Condition folders of tiny synthetic trials (no manifest), to add a hostile member to."""
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.logs import write_log

    root = tmp_path_factory.mktemp("hostile_member") / "data"
    k = 0
    for cond, n in ((Condition.N, 4), (Condition.LF, 1), (Condition.RF, 1), (Condition.LB, 1), (Condition.RB, 1)):
        for i in range(n):
            write_log(synthetic_trial(cond, seed=k, duration_s=5.0, rest_s=1.0), root / cond.value / f"t{i}.txt")
            k += 1
    return root


@_fuzz(3, phases=[Phase.explicit, Phase.reuse, Phase.generate])  # a subprocess per example: no shrinking
@given(data=fuzzing.hostile_logs(max_records=60))
@example(data=REGRESSIONS[1])
@example(data=b"\xff\xfe\x00\x00garbage\n")
def test_fuzz_train_on_a_folder_with_a_hostile_member(small_dataset, data):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d) / "data"
        shutil.copytree(small_dataset, folder)
        (folder / "N" / "zz_hostile.txt").write_bytes(data)
        rc, out, err = _cli(["train", str(folder), "--out", str(Path(d) / "model"), "--model", "pca"])
        assert rc in (0, 2), err
        if rc == 2:
            assert "zz_hostile.txt: " in err and "cannot be used" in err
        else:
            assert (Path(d) / "model" / "bundle.json").is_file()


def test_train_names_every_unreadable_member_before_fitting(small_dataset, tmp_path):
    folder = tmp_path / "data"
    shutil.copytree(small_dataset, folder)
    (folder / "LB" / "empty.txt").write_bytes(b"")
    (folder / "N" / "banner.txt").write_bytes(b"Minitaur boot\n")
    rc, _, err = _cli(["train", str(folder), "--out", str(tmp_path / "model")])
    assert rc == 2
    assert "2 of 10 trial file(s) cannot be used" in err
    assert "empty.txt: no records: the file is empty" in err and "banner.txt: no records in 1 line(s)" in err
    assert not (tmp_path / "model").exists()  # nothing fitted, nothing written


@_fuzz(3, phases=[Phase.explicit, Phase.reuse, Phase.generate])  # a subprocess per example: no shrinking
@given(data=fuzzing.hostile_logs(max_records=120))
@example(data=REGRESSIONS[0])
@example(data=fuzzing.LONG_LINES[0][:2_000_000] + b"\n0,1,0.1,0,1,1")
@example(data=b"".join(b"%d,%d,0.1,0.2,1.0,%s\n" % (k % 4, 17 * (k // 4), b"3.4028235677973366e+38" if k == 9 else b"2.0")
                       for k in range(80)))  # beyond float32: once a RuntimeWarning of the iforest stream scorer
def test_fuzz_monitor_stdin_in_a_real_process(tiny_model, data):
    with tempfile.TemporaryDirectory() as d:
        jsonl = Path(d) / "events.jsonl"
        done = subprocess.run([sys.executable, "-m", "limbwatch.cli", "monitor", str(tiny_model), "-",
                               "--jsonl", str(jsonl)], input=data, capture_output=True, env=_env(), timeout=120)
        err = done.stderr.decode("utf-8", "replace")
        assert done.returncode == 0 and "Traceback" not in err and "Warning" not in err, err[-3000:]
        events = [json.loads(ln) for ln in jsonl.read_text().splitlines()] if jsonl.exists() else []
        assert all(e["event"] in ("verdict", "sensor_fault") for e in events)
        n = len(fuzzing.streamed_records(data))
        if max((len(x) for x in data.split(b"\n")), default=0) <= 4096:
            assert f", {n} records, " in err.splitlines()[-1]


def test_oracle_catches_a_reader_that_drops_a_record(monkeypatch):
    """The oracle is not vacuous: a reader that loses one valid record fails it."""
    import limbwatch.logs as logs

    real = logs._parse_bytes

    def lossy(data, source, strict):
        trial = real(data, source, strict)
        rec = trial.records[Limb.LF]
        from limbwatch.trial import LimbRecords

        trial.records[Limb.LF] = LimbRecords(rec.time_ms[1:], rec.values[1:], rec.lines[1:])
        trial.report.records_kept -= 1
        return trial

    monkeypatch.setattr(logs, "_parse_bytes", lossy)
    with pytest.raises(AssertionError):
        fuzzing.check_reader(SAMPLE.read_bytes())
