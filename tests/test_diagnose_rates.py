"""Time in seconds: the Diagnoser's windows, spans, holds and alarm level follow the data's rate.

The same motion (a simulated Minitaur's mid-run losses, which no model trained on the `quick` data saw),
resampled at 60, 100, 200 and 500 Hz and judged by one model (the default, calibrated on the 60 Hz `quick`
logs), gives the same verdict at every rate, and the alarm within ``ONSET_TOL_S`` of the 60 Hz one.

Every rate, 60 Hz included, is resampled on a clock half a 60 Hz tick off the log's: interpolated samples are
not the log's own, and the per-sample detector scores them differently from the log's (which would compare
the detector's view of two kinds of samples, not the Diagnoser's clock).
"""

from __future__ import annotations

import numpy as np
import pytest

from limbwatch.diagnose.config import DiagnoserConfig
from limbwatch.trial import Trial
from limbwatch.verdict import Verdict

RATES_HZ = (60.0, 100.0, 200.0, 500.0)
#: The alarm of the same motion at another rate may move by this much (s): the ticks of a window round to the
#: rate, and a resampled tick falls between two of the 60 Hz log's.
ONSET_TOL_S = 0.1
#: A verdict at least this confident at 60 Hz must be the same at every rate (the evidence arbiter's posterior:
#: a limb is named at 0.5, so a verdict near it may fall to ``unknown`` when the samples change)
FIRM = 0.6


def _resampled(trial: Trial, rate_hz: float) -> Trial:
    """The trial's records, every limb and channel linearly interpolated onto one clock at ``rate_hz`` that
    starts half a 60 Hz tick after the log's first record."""
    t0 = trial.t0_ms + 0.5 * 1000.0 / 60.0
    end = min(float(trial.records[lb].time_ms[-1]) for lb in trial.limbs)
    time_ms = t0 + np.arange(int((end - t0) * rate_hz / 1000.0) + 1) * (1000.0 / rate_hz)
    vals = np.empty((len(time_ms), len(trial.limbs), len(trial.channels)))
    for j, lb in enumerate(trial.limbs):
        r = trial.records[lb]
        for c in range(len(trial.channels)):
            vals[:, j, c] = np.interp(time_ms, r.time_ms, r.values[:, c])
    return Trial.from_arrays(time_ms, vals, limbs=trial.limbs, channels=trial.channels, source=trial.source,
                             motion=trial.motion)


@pytest.fixture(scope="module")
def judged(default_model, midrun_heldout):
    """Per held-out trial: ``[(rate, features, assessment)]`` at every rate."""
    from limbwatch.dataset import load_dataset
    from limbwatch.detect.features import trial_features
    from limbwatch.workflow.model import Model

    model = Model.load(default_model)
    ds = load_dataset(midrun_heldout)
    out = {}
    for info in ds.labeled():
        trial = ds.load(info)
        rows = []
        for rate in RATES_HZ:
            f = trial_features(_resampled(trial, rate), info)
            assert abs(f.grid.rate_hz - rate) < 1e-6 * rate
            rows.append((rate, f, model.diagnoser.diagnose_trial(f)))
        out[info.name] = rows
    return model, out


def test_the_same_motion_at_any_rate_gives_the_same_verdict_and_onset(judged):
    """The same verdict at every rate, but for a marginal limb (named below ``FIRM``: the posterior near the naming
    level, which the resampled samples move by a few hundredths) and ``unknown``, which may trade places; never
    another limb, never N against an alarm. The alarm, at every rate, within ``ONSET_TOL_S`` of the 60 Hz one."""
    _, out = judged
    assert len(out) == 8
    alarmed = firm = 0
    for name, rows in out.items():
        (_, _, ref), *others = rows
        alarmed += ref.alarm_time_ms is not None
        firm += ref.confidence >= FIRM
        for rate, _, a in others:
            if a.verdict is not ref.verdict:  # only a marginal limb and unknown may trade places
                pair = {ref.verdict, a.verdict}
                named = ref if ref.verdict.limb is not None else a
                assert Verdict.UNKNOWN in pair and named.verdict.limb is not None and named.confidence < FIRM, (
                    name, rate, ref.verdict, ref.confidence, a.verdict, a.confidence)
            if ref.alarm_time_ms is None:
                assert a.alarm_time_ms is None, (name, rate)
            else:
                assert a.alarm_time_ms is not None, (name, rate)
                assert abs(a.alarm_time_ms - ref.alarm_time_ms) / 1000.0 <= ONSET_TOL_S, (
                    name, rate, ref.alarm_time_ms, a.alarm_time_ms)
    assert alarmed >= 1  # else the onsets above compared nothing
    assert firm >= 2  # else the verdicts above were compared loosely only


def test_the_stream_at_another_rate_gives_the_batch_verdict(judged):
    """Streaming follows the layout's rate as batch follows the trial's: the same verdict at every tick."""
    model, out = judged
    d = model.diagnoser
    rate, f, a = next(iter(out.values()))[2]  # 200 Hz
    assert rate == 200.0
    g = f.grid
    d.set_stream_layout(g.channels, g.motion, g.rate_hz)
    got = [d.update_one(t) for t in g.ticks()]
    assert [o.verdict for o in got][-1] is a.verdict
    np.testing.assert_allclose([o.confidence for o in got], a.trace.confidence, atol=1e-12)
    d.set_stream_layout(g.channels, g.motion, 60.0)


def test_the_settings_in_seconds_are_the_old_ticks_at_60_hz_and_follow_the_rate():
    c = DiagnoserConfig()
    t = c.ticks(60.0)
    assert (t.spans, t.confirm, t.presence_window, t.rest, t.warmup, t.signature_window) == ((5, 30), 15, 60, 30, 0, 3)
    t = c.ticks(500.0)
    assert (t.spans, t.confirm, t.presence_window, t.rest) == ((42, 250), 125, 500, 250)
    assert c.ticks(float("nan")) == c.ticks(60.0)  # data that says no rate: the log format's 60 Hz


def test_a_diagnoser_json_in_ticks_reads_them_as_ticks_of_the_rate_it_was_fitted_at(judged):
    """A ``diagnoser.json`` written before the settings were in seconds (``spans_ticks``, ...; no ``rate_hz``)
    loads with the same ticks at its own data's rate, so it judges as it did."""
    from limbwatch.diagnose import Diagnoser
    from limbwatch.errors import ModelError

    model, out = judged
    d = model.diagnoser
    new = d.to_dict()
    assert new["state"]["rate_hz"] == pytest.approx(60.0, rel=0.02)
    old = __import__("copy").deepcopy(new)
    cfg = old["config"]
    t = d.config.ticks(d.rate_hz_)
    for key, ticks in (("spans", list(t.spans)), ("confirm", t.confirm), ("presence_window", t.presence_window),
                       ("rest", t.rest), ("warmup", t.warmup), ("signature_window", t.signature_window)):
        del cfg[key + "_s"]
        cfg[key + "_ticks"] = ticks
    del old["state"]["rate_hz"]
    back = Diagnoser.from_dict(d.detector, old)
    assert back.config.ticks(60.0) == d.config.ticks(60.0)
    _, f, a = next(iter(out.values()))[0]
    b = back.diagnose_trial(f)
    assert (b.verdict, b.confidence, b.alarm_time_ms) == (a.verdict, a.confidence, a.alarm_time_ms)
    # a model fitted on 500 Hz data (its ceiling's levels say so) had its ticks at 500 Hz
    if old["state"].get("ceiling") is not None:
        old["state"]["ceiling"]["levels"]["rate_hz"] = 500.0
        assert Diagnoser.from_dict(d.detector, old).config.ticks(500.0).spans == tuple(t.spans)
    both = __import__("copy").deepcopy(old)
    both["config"]["spans_s"] = [0.1, 0.5]
    with pytest.raises(ModelError, match="both spans_ticks and spans_s"):
        Diagnoser.from_dict(d.detector, both)
