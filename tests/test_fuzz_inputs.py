"""Fuzzing every input past the text log (Hypothesis, bounded; atheris in tests/fuzz/fuzz_inputs.py).

A ROS 1 bag, a plain MCAP file, a rosbag2 ``metadata.yaml``, a joint CSV, ``manifest.csv``, a profile TOML
and a model folder's three files, each a valid seed mutated by a few drawn edits (and the model's files also
re-sealed with a consistent hash, to reach the checks past it): a result or a clear error naming the file
(``tests/fuzzing_inputs.py``). Then the monitor-vs-batch oracle on clean captures: the monitor's final
verdict is ``diagnose``'s. ``make fuzz`` runs it 20x longer (``LIMBWATCH_FUZZ_SCALE``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import fuzzing
import fuzzing_inputs as fi

ROOT = Path(__file__).resolve().parent.parent
SCALE = int(os.environ.get("LIMBWATCH_FUZZ_SCALE", "1"))
ATHERIS_SECONDS = int(os.environ.get("LIMBWATCH_FUZZ_SECONDS", "6"))
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")
_SLOW_OK = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture]


def _fuzz(n: int):
    return settings(max_examples=n * SCALE, deadline=None, suppress_health_check=_SLOW_OK, derandomize=SCALE == 1)


_edit = st.tuples(st.integers(0, 4), st.integers(0, 1 << 20),
                  st.binary(min_size=1, max_size=12) | st.sampled_from([b"\x00", b"\xff" * 4, b"nan", b"-1",
                                                                        b"1e308", b",", b"\n", b"\"", b"[", b"{"]))
_edits = st.lists(_edit, min_size=1, max_size=4)
_json_value = st.recursive(st.none() | st.booleans() | st.integers(-2**40, 2**40) | st.floats(allow_nan=False)
                           | st.text(max_size=8), lambda c: st.lists(c, max_size=3)
                           | st.dictionaries(st.text(max_size=5), c, max_size=3), max_leaves=6)


@pytest.fixture(scope="module")
def tmp():
    d = Path(tempfile.mkdtemp(prefix="limbwatch-fuzz-inputs-"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.mark.parametrize("target", fi.TARGETS)
def test_every_seed_is_read(target, tmp):
    """The oracle is not vacuous: each valid seed gives a result (a trial, a dataset, a profile, a model)."""
    assert fi.check_target(target, fi.seeds()[target], tmp) is not None


@pytest.mark.parametrize("target", ["bag", "mcap", "rosbag2_metadata", "joint_csv", "manifest", "profile"])
@_fuzz(12)
@given(edits=_edits)
def test_fuzz_log_bag_csv_manifest_and_profile_bytes(tmp, target, edits):
    fi.check_target(target, fi.mutate(fi.seeds()[target], edits), tmp)


@pytest.mark.parametrize("target", ["bundle_json", "weights", "diagnoser_json"])
@_fuzz(10)
@given(edits=_edits, reseal=st.booleans())
def test_fuzz_model_folder_bytes(tmp, target, edits, reseal):
    fi.check_target(target, fi.mutate(fi.seeds()[target], edits), tmp, reseal=reseal)


def _spot_of(target: str, key: str) -> int:
    """The index :func:`fuzzing_inputs.json_edit` gives the config setting ``key`` of a seed's JSON."""
    for spot in range(10_000):
        doc = json.loads(fi.json_edit(fi.seeds()[target], spot, "\0marker"))
        if isinstance(doc, dict) and isinstance(doc.get("config"), dict) and doc["config"].get(key) == "\0marker":
            return spot
    raise AssertionError(key)


@pytest.mark.parametrize("target", ["bundle_json", "diagnoser_json"])
@_fuzz(15)
@given(spot=st.integers(0, 10_000), value=_json_value)
@example(spot=0, value=None)
def test_fuzz_model_json_values_resealed(tmp, target, spot, value):
    """One value of the JSON replaced by any JSON value, the folder re-sealed consistently: past the hash,
    every check must still hold (or the model loads and diagnoses).

    Which values are drawn depends on the whole run, not on this file alone: Hypothesis mixes into its draws the
    constants of every local module loaded so far (``derandomize`` fixes the seed, not that pool), so the whole
    suite's run draws values this file alone never draws. Every setting of diagnoser.json's ``config`` tried
    with a null, a string, a flag, a list and extreme numbers: a null in any of several crashed the Diagnoser
    (a TypeError in its gate); such values are now refused as a ModelError by ``limbwatch.configio``, pinned by
    the next test whatever the pool."""
    fi.check_target(target, fi.json_edit(fi.seeds()[target], spot, value), tmp, reseal=True)


@pytest.mark.parametrize("key, value", [("gate_window_s", None), ("steady_ratio", None), ("rest_s", None),
                                        ("warmup_s", None), ("spans_s", [0.1, None]), ("signature", "yes"),
                                        ("h_min", True), ("evidence_clip", float("inf")), ("confirm_s", "0.25")])
def test_a_resealed_diagnoser_json_with_a_setting_of_the_wrong_type_is_refused(tmp, key, value):
    """What trying every setting found (a null gate window reached the gate and raised a TypeError there), and its
    kin: a ModelError naming diagnoser.json and the setting."""
    from limbwatch.errors import ModelError

    data = fi.json_edit(fi.seeds()["diagnoser_json"], _spot_of("diagnoser_json", key), value)
    with pytest.raises(ModelError, match=f"diagnoser.json: {key} = "):
        _load_with(tmp, "diagnoser.json", data, reseal=True)
    assert fi.check_target("diagnoser_json", data, tmp, reseal=True) is None  # the fuzz oracle's view: refused


def test_a_resealed_diagnoser_json_with_an_absurd_tick_window_is_refused(tmp):
    from limbwatch.errors import ModelError

    """A file of the time the settings were in ticks, with a window of 2**40 ticks (32 TiB of NumPy once)."""
    doc = json.loads(fi.seeds()["diagnoser_json"])
    del doc["config"]["presence_window_s"]
    doc["config"]["presence_window_ticks"] = 1 << 40
    data = (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode()
    with pytest.raises(ModelError, match="presence_window_ticks"):
        model = _load_with(tmp, "diagnoser.json", data, reseal=True)
        model.diagnose([fi._small_trial()])


def test_a_resealed_diagnoser_json_with_a_zero_score_scale_is_refused(tmp):
    from limbwatch.errors import ModelError

    doc = json.loads(fi.seeds()["diagnoser_json"])
    doc["state"]["sd"][0] = 0
    data = (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode()
    with pytest.raises(ModelError, match="sd"):
        model = _load_with(tmp, "diagnoser.json", data, reseal=True)
        model.diagnose([fi._small_trial()])


def test_a_resealed_edit_is_what_reaches_past_the_hash(tmp):
    """The re-seal is real: an edit of diagnoser.json is refused for its hash without it, and for what it
    says with it."""
    from limbwatch.errors import ModelError

    data = fi.json_edit(fi.seeds()["diagnoser_json"], 1, "nosuchmodel")
    with pytest.raises(ModelError, match="sha256 mismatch"):
        _load_with(tmp, "diagnoser.json", data, reseal=False)
    with pytest.raises(ModelError) as e:
        _load_with(tmp, "diagnoser.json", data, reseal=True)
    assert "sha256" not in str(e.value)


def _load_with(tmp, name, data, *, reseal):
    from limbwatch.workflow.model import Model

    folder = fi._fresh_dir(tmp) / "model"
    shutil.copytree(fi.model_seed(), folder)
    (folder / name).write_bytes(data)
    if reseal:
        fi._reseal_json(folder, name)
    return Model.load(folder)


# ------------------------------------------------------------------------------ monitor = batch
@pytest.fixture(scope="module")
def diagnoser(tiny_model):
    from limbwatch.workflow.model import read_diagnoser

    return read_diagnoser(tiny_model)


@st.composite
def clean_captures(draw) -> bytes:
    """A synthetic trial of any condition (a mid-run loss or not) as a clean 60 Hz capture, long enough to be
    scored (6-10 s; shorter ones are the known disagreement below)."""
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition
    from limbwatch.logs import format_log_lines

    cond = draw(st.sampled_from(list(Condition)))
    fault = None if cond is Condition.N else draw(st.none() | st.floats(2.0, 5.0))
    trial = synthetic_trial(cond, seed=draw(st.integers(0, 10_000)), duration_s=draw(st.floats(6.0, 10.0)),
                            fault_time_s=fault)
    return ("\n".join(format_log_lines(trial, precision=5, header=draw(st.booleans()))) + "\n").encode()


@_fuzz(8)
@given(data=clean_captures())
def test_fuzz_monitor_ends_on_the_batch_verdict(diagnoser, data):
    with tempfile.TemporaryDirectory() as d:
        assert fuzzing.check_all(data, tmp=Path(d), diagnoser=diagnoser)  # the oracle applied, and held


@pytest.mark.xfail(strict=True, reason="known (issue 32): on a log too short for any score `diagnose` says unknown "
                   "('nothing to judge') while the monitor keeps its first N; when they agree this test passes and "
                   "strict xfail fails: then drop fuzzing_inputs.nothing_to_judge")
def test_monitor_and_batch_agree_on_a_log_with_nothing_to_judge(diagnoser):
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition
    from limbwatch.logs import format_log_lines
    from limbwatch.workflow.cli.diagnose import diagnose_file

    data = ("\n".join(format_log_lines(synthetic_trial(Condition.N, seed=0, duration_s=4.0), precision=5)) + "\n")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "short.txt"
        path.write_text(data)
        batch = diagnose_file(diagnoser, path)
        assert fi.nothing_to_judge(batch)
        diagnoser.reset()
        events = fuzzing.check_monitor(diagnoser, data.encode())
        diagnoser.reset()
        assert [e for e in events if e["event"] == "verdict"][-1]["verdict"] == batch["verdict"]


def test_the_verdict_oracle_catches_a_monitor_that_disagrees(diagnoser, monkeypatch):
    """Not vacuous: a monitor whose last verdict is not the batch one fails the oracle."""
    import limbwatch.stream.monitor as mon
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition
    from limbwatch.logs import format_log_lines
    from limbwatch.verdict import Verdict

    data = ("\n".join(format_log_lines(synthetic_trial(Condition.RB, seed=4, duration_s=8.0), precision=5))
            + "\n").encode()
    real = mon.Monitor.run

    def wrong(self, items):
        for ev in real(self, items):
            if ev.verdict is not None:
                ev = type(ev)(**{**ev.__dict__, "verdict": Verdict.LF if ev.verdict is not Verdict.LF else Verdict.RF})
            yield ev

    with tempfile.TemporaryDirectory() as d:
        assert fuzzing.check_all(data, tmp=Path(d), diagnoser=diagnoser)
        monkeypatch.setattr(mon.Monitor, "run", wrong)
        with pytest.raises(AssertionError):
            fuzzing.check_all(data, tmp=Path(d), diagnoser=diagnoser)


# ------------------------------------------------------------------------------ atheris
def _env(**extra) -> dict:
    env = dict(os.environ, **extra)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    return env


def _atheris(script: str, corpus: Path, art: Path, seconds: int, env: dict) -> subprocess.CompletedProcess:
    argv = [sys.executable, str(ROOT / "tests" / "fuzz" / script), str(corpus), f"-max_total_time={seconds}",
            "-max_len=65536", "-seed=1", f"-artifact_prefix={art}/", "-rss_limit_mb=3072", "-print_final_stats=1"]
    return subprocess.run(argv, capture_output=True, text=True, env=env, timeout=seconds + 240)


def _assert_ran(out, art: Path, minimum: int) -> None:
    crashes = sorted(art.glob("*"))
    found = "\n".join(f"{c.name}: {c.read_bytes()[:2000]!r}" for c in crashes)
    assert out.returncode == 0 and not crashes, f"atheris found a failing input:\n{found}\n{out.stderr[-4000:]}"
    runs = [ln for ln in out.stderr.splitlines() if ln.startswith("Done ")]
    assert runs and int(runs[-1].split()[1]) > minimum, out.stderr[-2000:]


def test_atheris_every_input_past_the_text_log(tmp_path):
    """atheris over all targets (the first byte picks one, tests/fuzz/fuzz_inputs.py) from a corpus of the seeds."""
    corpus, art = tmp_path / "corpus", tmp_path / "art"
    corpus.mkdir()
    art.mkdir()
    for i, t in enumerate(fi.TARGETS):  # each target's seed unmutated: its index, no reseal, no edits
        (corpus / t).write_bytes(bytes([i, 0]))
    _assert_ran(_atheris("fuzz_inputs.py", corpus, art, ATHERIS_SECONDS, _env()), art, minimum=20)


def test_atheris_reaches_diagnose_and_the_monitor(tiny_model, tmp_path):
    """tests/fuzz/fuzz_logs.py with LIMBWATCH_FUZZ_MODEL set: each input also through ``diagnose``, the monitor
    and the monitor-vs-batch oracle; the harness says how many inputs reached the Diagnoser."""
    corpus, art = tmp_path / "corpus", tmp_path / "art"
    corpus.mkdir()
    art.mkdir()
    sample = ROOT / "src" / "limbwatch" / "data" / "sample_trial.txt"
    (corpus / "sample_head.txt").write_bytes(b"".join(sample.read_bytes().splitlines(keepends=True)[:200]))
    out = _atheris("fuzz_logs.py", corpus, art, ATHERIS_SECONDS, _env(LIMBWATCH_FUZZ_MODEL=str(tiny_model)))
    _assert_ran(out, art, minimum=5)
    reached = [ln for ln in out.stderr.splitlines() if ln.startswith("limbwatch-fuzz: diagnosed ")]
    assert reached and int(reached[-1].split()[2]) > 0, out.stderr[-2000:]
