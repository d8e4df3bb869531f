"""The alarm without fault labels read from the whole robot's window (``intact_alarm="robot_window"``, issue 27)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from limbwatch.detect.features import TrialFeatures
from limbwatch.diagnose.config import DiagnoserConfig
from limbwatch.diagnose.intact_arbiter import NAMED_UNKNOWN, IntactArbiterConfig, IntactState, intact_tick, \
    intact_verdict, name_limb
from limbwatch.diagnose.sources import Run
from limbwatch.diagnose.sources.robot_window import RobotWindowConfig, RobotWindowSource
from limbwatch.limbs import Condition
from limbwatch.verdict import Verdict

CFG = DiagnoserConfig(intact_alarm="robot_window")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Intact trials to fit on and calibrate on; a test set of another seed (intact, lost limbs, mid-run)."""
    from limbwatch.dataset import load_dataset
    from limbwatch.detect.features import dataset_features
    from limbwatch.detect._synthetic import write_synthetic_dataset

    base = tmp_path_factory.mktemp("intact_arbiter")
    fit = write_synthetic_dataset(base / "fit", seed=41, trials_per_condition={Condition.N: 12}, duration_s=10.0)
    test = write_synthetic_dataset(base / "test", seed=42, trials_per_condition={
        Condition.N: 4, Condition.LF: 2, Condition.RF: 2, Condition.LB: 2, Condition.RB: 2},
        midrun_per_fault=1, duration_s=10.0)
    fds, tds = load_dataset(fit), load_dataset(test)
    return dataset_features(fds, fds.labeled()), dataset_features(tds, tds.labeled())


@pytest.fixture(scope="module")
def fitted(data):
    from limbwatch.diagnose.unlabeled import calibrate_intact
    from limbwatch.workflow.training import detector_for

    intact, _ = data
    det = detector_for("winstats", quick=True).fit(intact[:6], intact[6:])
    return det, calibrate_intact(det, intact[6:], config=CFG, fit=intact[:6])


def _run(diag, f: TrialFeatures) -> Run:
    T = f.grid.n_ticks
    nan = np.full((T, 4), np.nan)
    return Run(f, nan, diag.gate_of(f), nan)


# ----------------------------------------------------------------------------------------- the source
def test_the_compiled_tick_judges_the_same_windows_as_the_vectorised_ones(fitted, data):
    _, diag = fitted
    src = diag.intact_
    for f in data[1][:6]:
        run = _run(diag, f)
        R, ends = src.ratios(run)
        st = src.start(run.channels, run.rate_hz)
        g = f.grid
        judged, got = [], []
        for k in range(g.n_ticks):
            src.step(st, g.values[k], g.present[k], run.codes, bool(run.gate[k]), None)
            if st.judged:
                judged.append(k)
                got.append(st.ratio.copy())
        assert judged == list(ends)
        assert len(ends) > 10
        np.testing.assert_allclose(np.asarray(got), R, rtol=1e-9, atol=1e-12)


def test_levels_come_from_intact_windows_the_covariance_did_not_see(fitted, data):
    _, diag = fitted
    src = diag.intact_
    intact = data[0]
    # the level is margin x the largest calibration distance: no calibration window is above 1 / margin, one on it
    top = np.max([src.ratios(_run(diag, f))[0].max(axis=0) for f in intact[6:]], axis=0)
    m = src.config.margin
    assert m == diag.config.intact_margin > 1.0
    assert np.all(top <= 1.0 / m + 1e-9) and np.isclose(top[0], 1.0 / m)
    assert diag.fit_report_["arbiter"]["kind"] == "intact"
    assert diag.fit_report_["arbiter"]["level_from"] == "calibration trials"
    # without calibration trials the levels come out of fold and are still positive, finite
    runs = [_run(diag, f) for f in intact]
    oof = RobotWindowSource().fit(runs)
    assert oof.fitted and np.all(np.isfinite(oof.levels_)) and np.all(oof.levels_ > 0)
    assert oof.report_["level_from"].startswith("4 folds")


def test_the_json_round_trip_keeps_the_ratios_and_a_bad_shape_is_refused(fitted, data):
    _, diag = fitted
    src = diag.intact_
    back = RobotWindowSource.from_json(src.to_json())
    run = _run(diag, data[1][4])
    np.testing.assert_array_equal(back.ratios(run)[0], src.ratios(run)[0])
    bad = src.to_json()
    bad["state"]["levels"] = [1.0, 2.0]
    with pytest.raises(ValueError, match="shapes"):
        RobotWindowSource.from_json(bad)


def test_windows_are_in_seconds_and_follow_the_rate():
    src = RobotWindowSource(RobotWindowConfig(window_s=1.0, hop_s=0.25, min_gated_share=0.75))
    for rate in (60.0, 100.0, 200.0, 500.0):
        W, hop, need = src._ticks(rate)
        assert W == round(rate) and hop == round(0.25 * rate) and need == int(np.ceil(0.75 * W))


# --------------------------------------------------------------------------------------- the decision
def test_a_limb_is_named_only_above_its_own_level_and_twice_the_runner_up():
    j, c = name_limb(np.array([3.0, 5.0, 1.0, 1.5, 0.5]), 2.0)
    assert j == 0 and c == pytest.approx(5.0 / 8.0)
    # the runner-up within x2: the limb cannot be told
    assert name_limb(np.array([3.0, 3.0, 1.6, 0.2, 0.1]), 2.0)[0] == NAMED_UNKNOWN
    # far ahead of the others but inside its own intact range: not named
    assert name_limb(np.array([3.0, 0.9, 0.1, 0.1, 0.1]), 2.0)[0] == NAMED_UNKNOWN


def test_the_alarm_needs_consecutive_abnormal_windows_and_a_name_may_come_later():
    cfg = IntactArbiterConfig(confirm_windows=2, separation=2.0, name_within_windows=3)
    st = IntactState(None)
    high_unclear = np.array([4.0, 2.0, 1.5, 0.3, 0.3])
    normal = np.array([0.5, 0.5, 0.5, 0.5, 0.5])
    clear_rf = np.array([4.0, 0.5, 0.5, 3.0, 0.5])  # RF (array order LF LB RF RB)
    intact_tick(st, True, high_unclear, cfg)
    intact_tick(st, True, normal, cfg)  # the run breaks
    intact_tick(st, True, high_unclear, cfg)
    intact_tick(st, False, normal, cfg)  # a tick without a judged window does not break it
    assert not st.alarmed and intact_verdict(st, True, cfg)[0] is Verdict.N
    intact_tick(st, True, high_unclear, cfg)
    assert st.alarmed and intact_verdict(st, True, cfg)[0] is Verdict.UNKNOWN
    intact_tick(st, True, clear_rf, cfg)  # within the horizon: named, and held
    assert intact_verdict(st, True, cfg)[0] is Verdict.RF
    intact_tick(st, True, np.array([4.0, 9.0, 0.5, 0.5, 0.5]), cfg)
    assert intact_verdict(st, True, cfg)[0] is Verdict.RF
    # past the horizon an unknown stays unknown
    st2 = IntactState(None)
    for _ in range(2 + 3):
        intact_tick(st2, True, high_unclear, cfg)
    intact_tick(st2, True, clear_rf, cfg)
    assert intact_verdict(st2, True, cfg)[0] is Verdict.UNKNOWN
    st2.rearm()
    assert intact_verdict(st2, True, cfg)[0] is Verdict.N


# ------------------------------------------------------------------------------------ the Diagnoser
def test_intact_trials_stay_quiet_and_lost_limbs_alarm_never_a_wrong_limb(fitted, data):
    _, diag = fitted
    intact_ok = alarmed = wrong = 0
    n_lost = 0
    for f in data[1]:
        v = diag.diagnose_trial(f).verdict
        if f.condition.is_intact:
            intact_ok += v is Verdict.N
            continue
        n_lost += 1
        alarmed += v is not Verdict.N
        wrong += v.limb is not None and v.limb is not f.condition.limb
    assert intact_ok == 4
    assert alarmed >= n_lost - 1 and wrong == 0, (alarmed, n_lost, wrong)
    # the detector's scores still fill the assessment's per-limb summary (what `diagnose` prints as flagged)
    lost = next(f for f in data[1] if not f.condition.is_intact)
    per_limb = dict(diag.diagnose_trial(lost).per_limb)
    assert per_limb and all(np.isfinite(e.score) for e in per_limb.values())
    assert max(e.flagged_share for e in per_limb.values()) > 0.0


def test_diagnose_says_what_an_intact_only_models_confidence_is(fitted):
    from limbwatch.workflow.cli.diagnose import INTACT_LEGEND, LEGEND, legend_for

    _, diag = fitted
    assert legend_for(diag) is INTACT_LEGEND and "not a probability" in INTACT_LEGEND
    assert legend_for(object()) is LEGEND


def test_batch_and_stream_agree_and_the_model_round_trips(fitted, data, tmp_path):
    import json

    from limbwatch.diagnose.diagnoser import Diagnoser

    det, diag = fitted
    back = Diagnoser.from_dict(det, json.loads(json.dumps(diag.to_dict())))
    assert back.intact_ is not None and back.config.intact_alarm == "robot_window"
    for f in data[1][4:8]:
        a = diag.diagnose_trial(f)
        b = back.diagnose_trial(f)
        np.testing.assert_array_equal(a.trace.verdict, b.trace.verdict)
        back.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
        out = [back.update_one(t) for t in f.grid.ticks()]
        np.testing.assert_allclose([o.confidence for o in out], a.trace.confidence, atol=1e-9)
        assert out[-1].verdict is a.verdict


def test_a_malformed_intact_state_is_a_model_error(fitted):
    from limbwatch.diagnose.diagnoser import Diagnoser
    from limbwatch.errors import ModelError

    det, diag = fitted
    d = diag.to_dict()
    d["state"]["intact_arbiter"]["source"]["state"]["whiten0"] = [[1.0]]
    with pytest.raises(ModelError, match="intact arbiter"):
        Diagnoser.from_dict(det, d)


def test_without_windows_to_fit_on_the_per_limb_cusum_is_kept(fitted, data):
    from limbwatch.diagnose.unlabeled import calibrate_intact

    det, _ = fitted
    short = []
    for f in data[0][6:9]:
        g = f.grid
        cut = slice(0, 20)  # a third of a second: no 1 s window
        g2 = dataclasses.replace(g, values=g.values[cut], present=g.present[cut], time_s=g.time_s[cut])
        short.append(TrialFeatures(f.name, g2, f.motion[cut], f.damaged[cut], f.condition))
    d = calibrate_intact(det, short, config=CFG)
    assert getattr(d, "intact_", None) is None and d.detection_ == "cusum_z"


# ---------------------------------------------------------------- labelled: the window's alarm beside the test
def test_the_window_alarm_beside_the_arbiters_test_only_adds_alarms_and_round_trips(tmp_path_factory):
    import json

    import helpers

    from limbwatch.diagnose.diagnoser import Diagnoser
    from limbwatch.workflow.defaults import DEFAULT_MODEL
    from limbwatch.workflow.training import detector_for

    tr, va, te = helpers.synthetic_split(tmp_path_factory.mktemp("window_alarm") / "data", seed=3, duration_s=12.0,
                                         trials_per_condition={Condition.N: 6, Condition.LF: 3, Condition.RF: 3,
                                                               Condition.LB: 3, Condition.RB: 3},
                                         midrun_per_fault=1)[1]
    det = detector_for(DEFAULT_MODEL, quick=True).fit(tr, va)
    # the arbiter's test off (h at least 3000 nat-s: 300 s of the largest llr): what rings is the window's alarm
    base = DiagnoserConfig(arbiter="evidence", classifier="linear", arbiter_h_min_nat_s=3000.0,
                           arbiter_window_alarm=False)
    plain = Diagnoser(det, base).fit(tr, val=va)
    # these few trials give the window's covariance fewer intact windows than the guard asks for: off, and said
    guarded = Diagnoser(det, dataclasses.replace(base, arbiter_window_alarm=True)).fit(tr, val=va)
    assert guarded.window_alarm_ is None and "per feature" in guarded.fit_report_["arbiter"]["window_alarm"]["off"]
    both = Diagnoser(det, dataclasses.replace(base, arbiter_window_alarm=True,
                                              arbiter_window_min_per_feature=0.0)).fit(tr, val=va)
    assert plain.window_alarm_ is None and both.window_alarm_ is not None
    assert "window_alarm" in both.fit_report_["arbiter"]
    back = Diagnoser.from_dict(det, json.loads(json.dumps(both.to_dict())))
    assert back.window_alarm_ is not None
    earlier = lost = 0
    for f in te:
        a, b = plain.diagnose_trial(f), both.diagnose_trial(f)
        fa, fb = a.trace.first_alarm(), b.trace.first_alarm()
        # the arbiter's own test is untouched: an alarm it raises is there, no later, with the window's beside it
        assert fa is None or (fb is not None and fb <= fa), (f.name, fa, fb)
        earlier += fb is not None and (fa is None or fb < fa)
        if f.condition.is_intact:
            assert b.verdict is Verdict.N, f.name
        else:
            lost += 1
            assert b.verdict.limb is None or b.verdict.limb is f.condition.limb, (f.name, b.verdict)
        np.testing.assert_array_equal(back.diagnose_trial(f).trace.verdict, b.trace.verdict)
        back.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
        out = [back.update_one(t) for t in f.grid.ticks()]
        np.testing.assert_allclose([o.confidence for o in out], b.trace.confidence, atol=1e-9)
    assert earlier >= lost - 1 >= 1, (earlier, lost)  # the window rang where the arbiter's test could not
