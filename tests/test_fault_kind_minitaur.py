"""The fault kind on the Minitaur (issue 13): lost, weak and locked motors, told apart from the logs.

Two small simulated sets of the pronk with the Minitaur's fault kinds (every limb x kind once,
whole-trial, four intact; 3 s of gait), simulator seeds 0 (training) and 1 (judged: trials the stage has
not seen). The stage is told the faulty limb, so what is tested is the kind alone: per kind, the kind
reported or an honest set holding it, and the sets more informative than guessing."""

from __future__ import annotations

from pathlib import Path

import pytest

from limbwatch.dataset import load_dataset
from limbwatch.detect.features import dataset_features
from limbwatch.diagnose.kind import FaultKindClassifier, fault_text, trial_kind
from limbwatch.limbs import FaultKind
from limbwatch.sim.dataset import MINITAUR_FAULT_KINDS, FaultPreset, simulate_dataset

KINDS = FaultPreset("kinds-test", intact=4, per_limb_kind=1, midrun_per_kind=0, gait_s=(3.0, 3.0),
                    stand_s=(0.8, 0.8))


def _features(folder: Path):
    ds = load_dataset(folder)
    return dataset_features(ds, ds.labeled())


@pytest.fixture(scope="module")
def train_f(tmp_path_factory):
    return _features(simulate_dataset(tmp_path_factory.mktemp("mk") / "train", preset=KINDS, seed=0, jobs=2))


@pytest.fixture(scope="module")
def judged_f(tmp_path_factory):
    return _features(simulate_dataset(tmp_path_factory.mktemp("mk") / "judged", preset=KINDS, seed=1, jobs=2))


@pytest.fixture(scope="module")
def stage(train_f) -> FaultKindClassifier:
    return FaultKindClassifier().fit(train_f)


def test_the_minitaur_stage_learns_its_three_kinds(stage, train_f):
    assert set(stage.kinds_) == set(MINITAUR_FAULT_KINDS) == {FaultKind.LOST, FaultKind.WEAK, FaultKind.LOCKED}
    assert sum(1 for f in train_f if trial_kind(f) is not None) == 12


@pytest.mark.parametrize("kind", list(MINITAUR_FAULT_KINDS), ids=lambda k: k.value)
def test_each_minitaur_kind_is_named_or_an_honest_set_on_another_seeds_trials(stage, judged_f, kind):
    mine = [f for f in judged_f if trial_kind(f) is kind]
    assert len(mine) == 4
    for f in mine:
        got = stage.predict(f, f.condition.limb)
        assert kind in got, f"{f.name}: {kind.value} trial reported as {fault_text(got)}"


def test_the_minitaur_sets_beat_guessing_sets_of_the_same_size(stage, judged_f):
    """Over the 12 judged fault trials the reported sets hold the true kind more often than random sets of
    the same sizes from the three kinds would, at p < 1 % (reporting all three every time cannot pass)."""
    from test_fault_kind import _tail_p

    faults = [f for f in judged_f if trial_kind(f) is not None]
    got = [stage.predict(f, f.condition.limb) for f in faults]
    hits = sum(1 for f, g in zip(faults, got, strict=True) if trial_kind(f) in g)
    assert _tail_p([len(g) for g in got], hits, n_kinds=3) < 0.01, [fault_text(g) for g in got]
