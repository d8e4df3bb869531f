"""The contract every registered detector keeps: seeded, round-trips through a bundle, finds its own limb's fault."""

from __future__ import annotations

import numpy as np
import pytest

from limbwatch.detect import registry
from limbwatch.detect.bundle import load_bundle, save_bundle
from limbwatch.detect.features import STATE_INDEX, dataset_features
from limbwatch.detect.metrics import roc_auc
from limbwatch.limbs import ARRAY_ORDER, Condition

#: Each detector's ROC-AUC on its own limb's faults must clear this on the synthetic gait.
AUC_FLOOR = 0.85


@pytest.fixture(scope="module")
def synthetic_split(tmp_path_factory):
    from limbwatch.dataset import load_dataset
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.splits import split_trials

    root = write_synthetic_dataset(tmp_path_factory.mktemp("contract") / "data", seed=3,
                                   trials_per_condition={Condition.N: 8, Condition.LF: 3, Condition.RF: 3,
                                                         Condition.LB: 3, Condition.RB: 3},
                                   duration_s=12.0)
    ds = load_dataset(root)
    sp = split_trials(ds.labeled(), seed=0)
    return tuple(dataset_features(ds, p) for p in (sp.train, sp.val, sp.test))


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


def test_finds_its_own_limbs_fault(fitted, synthetic_split):
    _, a, _ = fitted
    pooled = a.pooled_scores(synthetic_split[2])
    for lb in ARRAY_ORDER:
        s, st = pooled[lb]
        auc = roc_auc(s[st == STATE_INDEX[Condition.N]], s[st == STATE_INDEX[Condition.of(lb)]])
        assert auc > AUC_FLOOR, f"{a.name}: ROC-AUC {auc:.3f} on {lb.name}'s faults"
