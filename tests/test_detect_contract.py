"""The contract every registered detector keeps: seeded, round-trips through a bundle, finds its own limb's fault."""

from __future__ import annotations

import numpy as np
import pytest

from limbwatch.detect import registry
from limbwatch.detect.bundle import load_bundle, save_bundle
from limbwatch.detect.features import STATE_INDEX
from limbwatch.detect.metrics import roc_auc
from limbwatch.limbs import ARRAY_ORDER, Condition


@pytest.fixture(scope="module")
def synthetic_split(tmp_path_factory):
    import helpers

    return helpers.synthetic_split(tmp_path_factory.mktemp("contract") / "data", seed=3, duration_s=12.0,
                                   trials_per_condition={Condition.N: 8, Condition.LF: 3, Condition.RF: 3,
                                                         Condition.LB: 3, Condition.RB: 3})[1]


@pytest.fixture(scope="module", params=registry.available())
def fitted(request, synthetic_split):
    cls = registry.get_detector_class(request.param)
    train, val, _ = synthetic_split
    a = cls(cls.quick_config(seed=5)).fit(train, val)
    b = cls(cls.quick_config(seed=5)).fit(train, val)
    return cls, a, b


def test_same_seed_same_scores(fitted, synthetic_split):
    _, a, b = fitted
    for f in synthetic_split[2]:
        np.testing.assert_array_equal(a.score_trial(f), b.score_trial(f))
    assert a.threshold_ == b.threshold_


def test_scores_have_the_documented_shape(fitted, synthetic_split):
    _, a, _ = fitted
    f = synthetic_split[2][0]
    s = a.score_trial(f)
    assert s.shape == (f.grid.n_ticks, len(ARRAY_ORDER))
    # scored exactly where a limb has a sample (in motion, record present)
    for lb in a.limbs_:
        np.testing.assert_array_equal(np.isfinite(s[:, lb.code]), f.limb_mask(lb))
    flags = a.flag_trial(f)
    assert flags.dtype == bool and not flags[~f.motion].any()


def test_bundle_round_trip_same_scores(fitted, synthetic_split, tmp_path):
    cls, a, _ = fitted
    save_bundle(a, tmp_path / "m", data={"note": "contract"})
    loaded = load_bundle(tmp_path / "m")
    assert type(loaded.detector) is cls and loaded.detector.name == cls.name
    assert loaded.detector.config == a.config
    assert loaded.detector.threshold_rule == a.threshold_rule
    assert loaded.detector.threshold_ == a.threshold_ and loaded.detector.x_ == a.x_
    for f in synthetic_split[2]:
        np.testing.assert_array_equal(loaded.detector.score_trial(f), a.score_trial(f))


def _auc_own_limb(scores: np.ndarray, state: np.ndarray, limb) -> float:
    return roc_auc(scores[state == STATE_INDEX[Condition.N]], scores[state == STATE_INDEX[Condition.of(limb)]])


def single_channel_baseline_auc(train, test, limb) -> float:
    """The best ROC-AUC on ``limb``'s faults of one-channel rules: ``|x_c - mean_c| / sd_c`` of one channel,
    mean and sd from the training trials' (intact) samples of that limb, scored on the test trials."""
    x = np.concatenate([f.limb_values(limb)[f.state[f.limb_mask(limb)] == STATE_INDEX[Condition.N]] for f in train])
    mu, sd = x.mean(axis=0), x.std(axis=0)
    state = np.concatenate([f.state[f.limb_mask(limb)] for f in test])
    best = 0.0
    for c in range(x.shape[1]):
        s = np.concatenate([np.abs(f.limb_values(limb)[:, c] - mu[c]) / sd[c] for f in test])
        best = max(best, _auc_own_limb(s, state, limb))
    return best


def test_finds_its_own_limbs_fault(fitted, synthetic_split):
    """On the held-out test trials (by trial: never seen in fit), each detector's ROC-AUC on its own limb's
    faults beats the floor set by the simplest baseline, measured here on the same samples: the best
    single-channel z-score rule (one of the limb's four channels against its training mean and spread).
    A detector that reads all four channels and learns how they move together must do better than
    looking at one channel alone (on this gait that rule reaches about 0.73-0.77; the detectors 0.87-1.0).

    Not required (and not true for every quick config): beating the four-channel z-distance, which
    reaches 0.87-0.95 here; the ``quick_config`` dense16 and iforest are below it on some limbs."""
    _, a, _ = fitted
    train, _, test = synthetic_split
    pooled = a.pooled_scores(test)
    for lb in ARRAY_ORDER:
        s, st = pooled[lb]
        floor = single_channel_baseline_auc(train, test, lb)
        assert 0.6 < floor < 0.95  # the baseline is informative but not perfect: the comparison means something
        auc = _auc_own_limb(s, st, lb)
        assert auc > floor, f"{a.name}: ROC-AUC {auc:.3f} on {lb.name}'s faults, single-channel baseline {floor:.3f}"
