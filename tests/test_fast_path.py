"""The compiled per-tick path (issue 14) gives the scores and verdicts of the NumPy code it replaced.

The NumPy reference below is the previous implementation, kept here verbatim in its
arithmetic: the forest walk (``_Forest.score_numpy`` / ``_ForestStream.score_numpy`` stay
in the package), the motion gate's ring, the normalised log-score and the learned rule's
step. Batch (``diagnose_trial``) and streaming (``update_one``) must agree exactly, and
both with the reference to 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest

from limbwatch.detect import registry
from limbwatch.diagnose import Diagnoser
from limbwatch.diagnose.diagnoser import _CODE, MotionGate, _logsumexp, _phi, _windowed_rms
from limbwatch.limbs import ARRAY_ORDER, Condition
from limbwatch.verdict import Tick


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    from limbwatch.dataset import load_dataset
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.detect.features import dataset_features
    from limbwatch.splits import split_trials

    root = write_synthetic_dataset(tmp_path_factory.mktemp("fast") / "data", seed=7,
                                   trials_per_condition={Condition.N: 5, Condition.LF: 2, Condition.RF: 2,
                                                         Condition.LB: 2, Condition.RB: 2},
                                   midrun_per_fault=1, duration_s=8.0)
    ds = load_dataset(root)
    sp = split_trials(ds.labeled(), seed=0)
    tr, va, te = (dataset_features(ds, p) for p in (sp.train, sp.val, sp.test))
    cls = registry.get_detector_class("iforest")
    det = cls(cls.quick_config(seed=0)).fit(tr, va)
    return det, tr, va, te


def _ticks(f):
    g = f.grid
    for k in range(g.n_ticks):
        yield Tick(g.t0_ms + 1000.0 * g.time_s[k], g.values[k], g.present[k], g.limbs)


# ------------------------------------------------------------------ the previous NumPy implementation
def _ref_gate_step(gate: MotionGate, velocity, present) -> bool:
    gate.v2[gate.pos] = np.where(present, np.nan_to_num(velocity) ** 2, 0.0)
    gate.n[gate.pos] = present
    gate.pos = (gate.pos + 1) % gate.wl
    order = np.r_[gate.pos:gate.wl, 0:gate.pos]
    v2, n = gate.v2[order], gate.n[order]
    short = _windowed_rms(v2[-gate.ws:].sum(axis=0), n[-gate.ws:].sum(axis=0))
    long = _windowed_rms(v2.sum(axis=0), n.sum(axis=0)) if gate.ratio > 0 else 0.0
    return gate._bout(bool(gate._raw(np.asarray(short), np.asarray(long))))


def _ref_z(d: Diagnoser, scores):
    with np.errstate(invalid="ignore", divide="ignore"):
        z = (np.log(np.maximum(scores, 0.0) + d.eps_) - d.mu_) / d.sd_
    c = d.config.evidence_clip
    return np.clip(z, -c, c)


class _RefLearned:
    """E, L and the posterior of the learned rule, step by step, as the NumPy code computed them."""

    def __init__(self, d: Diagnoser):
        self.d = d
        self.E = np.zeros((len(d.config.spans_ticks), 4))
        self.L = 0.0
        self.post = np.zeros(4)

    def step(self, z, gate):
        d, cfg = self.d, self.d.config
        ok = np.isfinite(z)
        if not gate or not ok.any():
            return
        zz = np.where(ok, z, 0.0)
        self.E = np.where(ok, self.E + d._alpha * (zz - self.E), self.E)
        x = (_phi(self.E).reshape(-1) - d.feat_mean_) * d.feat_scale_
        if d.hidden_ is not None:
            x = np.maximum(x @ d.hidden_[0].T + d.hidden_[1], 0.0)
        lg = x @ d.coef_.T + d.intercept_
        fl = lg[d._fault_rows]
        llr = float(np.clip(_logsumexp(fl) - lg[d._n_row], -cfg.llr_clip, cfg.llr_clip))
        self.L = min(max(self.L + llr - d.llr_k_, 0.0), 10.0 * d.h_)
        p = np.exp(fl - fl.max())
        self.post = np.zeros(4)
        self.post[d._fault_codes] = p / p.sum()


# ------------------------------------------------------------------ the tests
def test_forest_walks_equal_the_numpy_walk_and_scikit_learn():
    from pyod.models.iforest import IForest

    from limbwatch.detect.models.baselines import _Forest, _ForestStream

    rng = np.random.default_rng(3)
    forests = {}
    for lb in ARRAY_ORDER:
        clf = IForest(n_estimators=37, max_samples=200, random_state=lb.code).fit(rng.normal(size=(800, 4)))
        forests[lb] = _Forest.from_sklearn(clf.detector_)
    probe = rng.normal(scale=2.0, size=(501, 4))
    probe[3, 1] = np.nan  # NaN goes right, as in scikit-learn
    f = forests[ARRAY_ORDER[-1]]
    np.testing.assert_allclose(f.score(probe), f.score_numpy(probe), rtol=0, atol=1e-12)
    ok = np.isfinite(probe).all(axis=1)
    np.testing.assert_allclose(f.score(probe[ok]), -clf.detector_.score_samples(probe[ok]), rtol=1e-9)
    st = _ForestStream(forests)
    for k in range(300):
        v = rng.normal(scale=2.0, size=(4, 4))
        if k % 5 == 0:
            v[k % 4, k % 3] = np.nan
        pres = rng.random(4) < 0.8
        gate = k % 11 != 0
        a, b = st.score(v, pres, gate), st.score_numpy(v, pres, gate)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["linear", "mlp"])
def test_batch_stream_and_the_numpy_reference_agree(fitted, kind):
    from limbwatch.diagnose import DiagnoserConfig

    det, tr, va, te = fitted
    d = Diagnoser(det, DiagnoserConfig(classifier=kind)).fit(va, tr)
    assert d.detection_ == "learned" and d.classifier_ == kind
    # equality, not accuracy, is checked: any trial with a mid-run fault serves
    trials = [f for f in te + va if f.info.is_midrun][:1] + [f for f in te if f.condition is Condition.N][:1]
    assert len(trials) == 2
    for f in trials:
        batch = d.diagnose_trial(f)
        d.reset()
        ref_gate = MotionGate(d.config)
        ref = _RefLearned(d)
        scorer = d._stream_scorer()
        codes, conf, stat = [], [], []
        alarmed = 0
        for k, tk in enumerate(_ticks(f)):
            a = d.update_one(tk)
            codes.append(_CODE[a.verdict])
            conf.append(a.confidence)
            stat.append(d.statistic())
            # the reference, fed the same tick
            vel = np.zeros(4)
            pres = np.zeros(4, dtype=bool)
            vals = np.full((4, len(d._ch_idx)), np.nan)
            for j, lb in enumerate(tk.limbs):
                if tk.present[j]:
                    vals[lb.code] = tk.values[j][d._ch_idx]
                    pres[lb.code] = bool(np.isfinite(vals[lb.code]).all())
                    vel[lb.code] = tk.values[j][1] if pres[lb.code] else 0.0
            g = _ref_gate_step(ref_gate, vel, pres)
            assert g == bool(batch.trace.gate[k]), k
            s = np.where(d.active_ & g, scorer.score_numpy(vals, pres, g), np.nan)
            z = _ref_z(d, s)
            np.testing.assert_allclose(d.z_of(s), z, rtol=0, atol=1e-12)
            ref.step(z, g)
            np.testing.assert_allclose(d.E_, ref.E, rtol=0, atol=1e-12)
            np.testing.assert_allclose(d.L_, ref.L, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(d.post_, ref.post, rtol=0, atol=1e-12)
            alarmed += d.alarmed_
        np.testing.assert_array_equal(np.array(codes), batch.trace.verdict)
        np.testing.assert_array_equal(np.array(conf), batch.trace.confidence)
        np.testing.assert_array_equal(np.array(stat), batch.trace.statistic)
        if f.info.is_midrun:
            assert alarmed > 0  # the trial exercised the alarm and the isolation, not only the quiet rule
        d.reset()
