"""The extra detectors (issue 5): streaming equals batch, causality, PyOD parity, missing data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from limbwatch.detect import registry
from limbwatch.detect.features import trial_features
from limbwatch.limbs import Condition
from limbwatch.trial import Trial

EXTRA = ("dense16", "conv1d", "winstats", "pca", "iforest", "window-maha", "window-pca", "window-iforest")


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    from helpers import synthetic_split

    return synthetic_split(tmp_path_factory.mktemp("extra") / "data", seed=11, duration_s=10.0,
                           trials_per_condition={Condition.N: 6, Condition.LF: 3, Condition.RF: 3,
                                                 Condition.LB: 3, Condition.RB: 3})[1]


@pytest.fixture(scope="module", params=EXTRA)
def fitted(request, split):
    cls = registry.get_detector_class(request.param)
    return cls(cls.quick_config(seed=1)).fit(split[0], split[1])


def _with_gaps(f, seed=0):
    """The trial with some records dropped (single ticks and a longer gap of one limb)."""
    g = f.grid
    rng = np.random.default_rng(seed)
    present = g.present.copy()
    present[rng.random(present.shape) < 0.02] = False
    present[300:310, 2] = False
    values = np.where(present[:, :, None], g.values, np.nan)
    time_ms = g.t0_ms + 1000.0 * g.time_s
    trial = Trial.from_arrays(time_ms, values, present=present)
    f2 = trial_features(trial, f.info)
    assert f2.grid.n_ticks == g.n_ticks
    return f2


def test_streaming_scores_equal_batch_scores(fitted, split):
    f = _with_gaps(split[2][0])
    batch = fitted.score_trial(f)
    s = fitted.stream_scorer()
    s.reset()
    g = f.grid
    cols = [lb.code for lb in g.limbs]
    for t in range(g.n_ticks):
        vals = np.full((4, g.values.shape[2]), np.nan)
        pres = np.zeros(4, dtype=bool)
        vals[cols] = g.values[t]
        pres[cols] = g.present[t]
        row = s.score(vals, pres, bool(f.motion[t]))
        np.testing.assert_array_equal(np.isfinite(row), np.isfinite(batch[t]), err_msg=f"tick {t}")
        np.testing.assert_allclose(row[np.isfinite(row)], batch[t][np.isfinite(row)], rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("name", ["conv1d", "winstats", "window-maha", "window-iforest"])
def test_windowed_models_are_causal(name, split):
    cls = registry.get_detector_class(name)
    det = cls(cls.quick_config(seed=1)).fit(split[0], split[1])
    f = split[2][0]
    t = int(np.flatnonzero(f.motion)[len(np.flatnonzero(f.motion)) // 2])
    values = f.grid.values.copy()
    values[t + 1:] += 5.0  # the future changes
    f2 = dataclasses.replace(f, grid=dataclasses.replace(f.grid, values=values))
    a, b = det.score_trial(f), det.score_trial(f2)
    np.testing.assert_array_equal(a[:t + 1], b[:t + 1])
    assert not np.allclose(a[t + 5:][np.isfinite(a[t + 5:])], b[t + 5:][np.isfinite(b[t + 5:])])


def test_iforest_numpy_scores_match_pyod(split):
    from pyod.models.iforest import IForest

    from limbwatch.detect.models.baselines import _Forest

    x = np.random.default_rng(0).normal(size=(600, 4))
    clf = IForest(n_estimators=30, max_samples=128, random_state=3).fit(x)
    forest = _Forest.from_sklearn(clf.detector_)
    probe = np.random.default_rng(1).normal(scale=2.0, size=(200, 4))
    np.testing.assert_allclose(forest.score(probe), -clf.detector_.score_samples(probe), rtol=1e-9)
    # PyOD's own scores order the samples the same way
    assert np.array_equal(np.argsort(forest.score(probe)), np.argsort(clf.decision_function(probe)))


def test_joint_models_need_every_limb(split):
    cls = registry.get_detector_class("dense16")
    det = cls(cls.quick_config(seed=1)).fit(split[0], split[1])
    f = _with_gaps(split[2][0])
    s = det.score_trial(f)
    assert f.motion[305] and np.isnan(s[305]).all()  # RF silent longer than the hold: no joint input, no score
    assert np.isfinite(s[np.flatnonzero(f.motion & f.grid.present.all(axis=1))[5]]).all()
