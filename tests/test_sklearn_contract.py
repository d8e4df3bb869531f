"""Detectors speak scikit-learn (issue 16): the sample-level estimators pass scikit-learn's own
estimator checks, every detector clones, a PyOD or scikit-learn estimator in a Pipeline drops in
as a limb detector, the window features are a Pipeline transformer, and every detector has the
one per-tick protocol."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.ensemble import IsolationForest
from sklearn.pipeline import make_pipeline
from sklearn.utils.estimator_checks import parametrize_with_checks
from sklearn.utils.validation import check_is_fitted

from limbwatch.detect import registry
from limbwatch.detect.autoencoder import LimbAutoencoder, PaperConfig
from limbwatch.detect.estimator import MinMaxScaler, OutlierScorer, StreamScorer
from limbwatch.detect.models.baselines import IsolationForestScorer, PCAReconstruction
from limbwatch.detect.models.conv import Conv1dAutoencoder
from limbwatch.detect.models.dense import DenseAutoencoder
from limbwatch.detect.models.window import MahalanobisScorer, PCAScorer
from limbwatch.detect.perlimb import PerLimbDetector, PerLimbStream, anomaly_scores
from limbwatch.detect.windows import WindowFeatureConfig, WindowFeatures, tick_matrix, window_features
from limbwatch.limbs import ARRAY_ORDER, Condition

# A small training budget: scikit-learn's checks fit each estimator dozens of times on toy data.
_TINY_AE = PaperConfig(epochs=2, n_init=1, init_steps=0, min_steps_per_epoch=2, batch_size=64)

# Checks that cannot apply, each with the reason (scikit-learn reports them as xfail): none so far.
def _expected_failures(est) -> dict:
    return {}


@parametrize_with_checks([LimbAutoencoder(_TINY_AE, seed=0), MahalanobisScorer(), PCAScorer(),
                          IsolationForestScorer(n_estimators=20), MinMaxScaler(dtype="float64"),
                          # variance_kept 0.5: the checks' data have 2 features, and a PCA keeping both
                          # reconstructs everything (all scores 0, no outlier to predict)
                          PCAReconstruction(variance_kept=0.5), DenseAutoencoder((4, 2), epochs=2, batch_size=32),
                          # one-tick windows: the checks' data have any number of features, a row is a window
                          Conv1dAutoencoder(window_ticks=1, conv_channels=(2,), kernel_size=1, stride=1,
                                            latent_size=2, decoder_hidden=4, epochs=2, batch_size=32)],
                         expected_failed_checks=_expected_failures)
def test_scikit_learn_estimator_checks(estimator, check):
    """Every check runs. Two kinds skip themselves inside scikit-learn, for inputs limbwatch does not take:
    pandas DataFrames (pandas is not a limbwatch dependency; the estimators take NumPy arrays) and the
    array API (``SCIPY_ARRAY_API``; the estimators are NumPy-only). Those are asserted to be exactly that
    skip, so a check that skips for any other reason, or starts to run, is not hidden."""
    from unittest import SkipTest

    try:
        check(estimator)
    except SkipTest as exc:
        msg = str(exc)
        assert "pandas is not installed" in msg or "SCIPY_ARRAY_API is not set" in msg, msg


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    from helpers import synthetic_split

    # three trials per lost limb: the 60:20:20 split by trial then puts one of each in the test part (with two,
    # `_allocate(2)` gives [1, 1, 0] and the quality checks below would see no fault at all)
    return synthetic_split(tmp_path_factory.mktemp("sk") / "data", seed=5, duration_s=8.0,
                           trials_per_condition={Condition.N: 4, Condition.LF: 3, Condition.RF: 3,
                                                 Condition.LB: 3, Condition.RB: 3})[1]


def test_sample_estimators_follow_the_outlier_conventions():
    rng = np.random.default_rng(0)
    b = rng.normal(size=(400, 2))
    x = np.column_stack([b[:, 0], b[:, 1], b.sum(axis=1), b[:, 0] - b[:, 1]]) + 0.05 * rng.normal(size=(400, 4))
    off = x[:50].copy()
    off[:, 2] += 6.0  # breaks the relation of the channels and leaves their range
    probe = np.vstack([x[:50], off])  # 50 like the training data, 50 far off
    for est in (MahalanobisScorer(), PCAScorer(), IsolationForestScorer(n_estimators=50)):
        with pytest.raises(Exception):
            check_is_fitted(est)
        assert est.fit(x) is est
        check_is_fitted(est)
        s = est.score_samples(probe)
        np.testing.assert_array_equal(est.anomaly_score(probe), -s)  # the negation is exact
        # higher = more normal: nearly every far sample scores below nearly every ordinary one
        assert (s[50:, None] < s[None, :50]).mean() > 0.9
        np.testing.assert_allclose(est.decision_function(probe), s - est.offset_)
        np.testing.assert_array_equal(est.predict(probe), np.where(s >= est.offset_, 1, -1))
        # the contamination quantile: about 10 % of the training samples are called outliers
        assert 0.05 < (est.predict(x) == -1).mean() < 0.15


@pytest.mark.parametrize("name", registry.available())
def test_every_detector_clones_and_sets_params(name):
    cls = registry.get_detector_class(name)
    det = cls(cls.quick_config(seed=3))
    c = clone(det)
    assert type(c) is cls and c is not det
    assert c.get_params()["config"] == det.config
    cfg2 = cls.quick_config(seed=4)
    assert c.set_params(config=cfg2).config == cfg2 and det.config == cls.quick_config(seed=3)
    assert not c.is_fitted()


def test_fitted_detector_clone_is_unfitted_and_refits_the_same(split):
    cls = registry.get_detector_class("iforest")
    det = cls(cls.quick_config(seed=2)).fit(split[0], split[1])
    c = clone(det)
    assert not c.is_fitted()
    c.fit(split[0], split[1])
    np.testing.assert_array_equal(c.score_trial(split[2][0]), det.score_trial(split[2][0]))
    assert c.threshold_ == det.threshold_


def test_pyod_estimator_in_a_pipeline_drops_in(split):
    from pyod.models.iforest import IForest

    train, val, test = split
    det = PerLimbDetector(make_pipeline(MinMaxScaler(), IForest(n_estimators=30, random_state=0)),
                          max_train_samples=3000, random_state=0).fit(train, val)
    assert set(det.estimators_) == set(det.limbs_) and len({id(e) for e in det.estimators_.values()}) == 4
    c = clone(det)
    assert c.get_params()["estimator__iforest__n_estimators"] == 30 and not c.is_fitted()
    # the wrapper's scores are PyOD's decision_function on the limb's scaled samples (higher = more outlying)
    f = test[0]
    lb = det.limbs_[0]
    m = f.limb_mask(lb)
    x = f.grid.values[m, f.grid.limb_index(lb)]
    est = det.estimators_[lb]
    np.testing.assert_array_equal(det.score_trial(f)[m, lb.code], est.decision_function(x))
    # thresholds as every detector's, and the per-tick protocol gives the batch numbers
    assert set(det.threshold_) == set(det.limbs_)
    s = det.stream_scorer()
    assert isinstance(s, StreamScorer)
    t = int(np.flatnonzero(m)[3])
    vals = np.full((4, x.shape[1]), np.nan)
    vals[[lb2.code for lb2 in f.grid.limbs]] = f.grid.values[t]
    row = s.score(vals, np.isin(np.arange(4), [lb2.code for lb2 in f.grid.limbs]), True)
    np.testing.assert_allclose(row[lb.code], det.score_trial(f)[t, lb.code])
    # lost limbs stand out: the faulty limb's samples score above its intact ones on the test trials
    pooled = det.pooled_scores(test)
    for limb in det.limbs_:
        sc, st = pooled[limb]
        fault = st == np.int8(list(Condition).index(Condition.of(limb)))
        intact = st == 0
        assert fault.any() and intact.any(), limb  # the test part holds the limb's loss and intact trials
        assert np.median(sc[fault]) > np.median(sc[intact]), limb


def test_scikit_learn_isolation_forest_drops_in_with_per_limb_seeds(split):
    train, val, test = split
    det = PerLimbDetector(IsolationForest(n_estimators=30), max_train_samples=2000, seed_per_limb=True,
                          random_state=7).fit(train, val)
    seeds = {lb: e.random_state for lb, e in det.estimators_.items()}
    assert len(set(seeds.values())) == len(seeds)  # one seed per limb, derived
    assert anomaly_scores(det.estimators_[det.limbs_[0]], np.zeros((1, 4))).shape == (1,)
    f = test[0]
    lb = det.limbs_[1]
    m = f.limb_mask(lb)
    np.testing.assert_array_equal(det.score_trial(f)[m, lb.code],
                                  -det.estimators_[lb].score_samples(f.grid.values[m, f.grid.limb_index(lb)]))


def test_window_features_transformer_in_a_pipeline(split):
    train, _, test = split
    channels = tuple(c.name for c in train[0].grid.channels)
    f = train[0]
    cfg = WindowFeatureConfig(window_ticks=30)
    X = tick_matrix(f, channels)
    wf = WindowFeatures(channels=channels, window_ticks=30).fit(X)
    F = wf.transform(X)
    ref = window_features(f, cfg, channels)
    np.testing.assert_array_equal(F, ref.reshape(len(X), -1))
    # one limb's complete windows feed a scorer in a Pipeline
    pipe = make_pipeline(WindowFeatures(channels=channels, window_ticks=30, limb=2, incomplete="drop"),
                         MahalanobisScorer())
    pipe.fit(X)
    rows = np.isfinite(ref[:, 2]).all(axis=1)
    direct = MahalanobisScorer().fit(ref[rows, 2])
    np.testing.assert_allclose(pipe.score_samples(tick_matrix(test[0], channels)),
                               direct.score_samples(ref_rows(test[0], cfg, channels, 2)))
    c = clone(pipe)
    assert c.get_params()["windowfeatures__limb"] == 2


def ref_rows(f, cfg, channels, j):
    F = window_features(f, cfg, channels)[:, j]
    return F[np.isfinite(F).all(axis=1)]


@pytest.mark.parametrize("name", registry.available())
def test_every_detector_has_the_stream_protocol(name, split):
    cls = registry.get_detector_class(name)
    det = cls(cls.quick_config(seed=1)).fit(split[0], split[1])
    s = det.stream_scorer()
    assert isinstance(s, StreamScorer)
    s.reset()
    row = s.score(np.zeros((4, len(det.channels_))), np.ones(4, bool), False)
    assert row.shape == (len(ARRAY_ORDER),)


def test_paper_limb_models_are_outlier_scorers(split):
    cls = registry.get_detector_class("paper")
    det = cls(cls.quick_config(seed=1)).fit(split[0], split[1])
    assert isinstance(det.stream_scorer(), PerLimbStream)
    for lb, m in det.models_.items():
        assert isinstance(m, OutlierScorer)
        # inside the detector, offset_ is minus the threshold: predict is the detector's flag
        f = split[2][0]
        mask = f.limb_mask(lb)
        x = f.grid.values[mask, f.grid.limb_index(lb)]
        np.testing.assert_array_equal(m.predict(x) == -1, det.flag_trial(f)[mask, lb.code])


def _faulty_limbs_stand_out(det, test) -> None:
    pooled = det.pooled_scores(test)
    for limb in det.limbs_:
        sc, st = pooled[limb]
        fault = st == np.int8(list(Condition).index(Condition.of(limb)))
        assert fault.any() and (st == 0).any(), limb  # the test part holds the limb's loss and intact trials
        assert np.median(sc[fault]) > np.median(sc[st == 0]), limb


@pytest.mark.parametrize("label", ["pyod.IForest", "pyod.ECOD", "river.HalfSpaceTrees"])
def test_benchmark_peers_are_pipelines_in_the_per_limb_wrapper(label, split):
    from benchmarks.peers import peer_specs

    train, val, test = split
    spec = next(s for s in peer_specs(0, small=True) if s.label == label)
    det = spec.make()
    assert isinstance(det, PerLimbDetector) and det.name == label
    det.fit(train, val)
    assert set(det.threshold_) == set(det.limbs_)
    _faulty_limbs_stand_out(det, test)


def test_benchmark_autoencoder_restarts_keep_the_best_seed():
    from pyod.models.auto_encoder import AutoEncoder

    from benchmarks.peers import BestOfRestarts

    x = np.random.default_rng(0).random((300, 4))
    ae = AutoEncoder(random_state=5, verbose=0, hidden_neuron_list=[8, 4, 2], epoch_num=2, batch_size=64)
    best = BestOfRestarts(ae, restarts=3, restart_steps=5).fit(x)
    losses = [float(np.mean(clone(ae).set_params(random_state=5 + k, epoch_num=1).fit(x).decision_function(x)))
              for k in range(3)]
    assert best.seed_ == 5 + int(np.argmin(losses))
    assert best.estimator_.epoch_num == 2 and best.decision_function(x).shape == (300,)
