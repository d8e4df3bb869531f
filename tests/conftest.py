"""Shared fixtures. The simulator's `quick` preset is generated once per test session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep the Parquet cache of the tests out of the user's home."""
    os.environ["LIMBWATCH_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="session")
def quick_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The simulator's `quick` preset (with serial artefacts), seed 0."""
    from limbwatch.sim import simulate_dataset

    out = tmp_path_factory.mktemp("quick") / "data"
    return Path(simulate_dataset(out, preset="quick", seed=0, jobs=2, clean=False))


#: The trials of the `quick` preset (seed 0) simulated clean for the tests of the clean files: each kind of the
#: plan once (intact under both stepping policies, each limb's whole-trial loss with the policies alternating, two
#: mid-run losses), 8 of its 21 trials. A trial is a pure function of (preset, seed, index, clean): these files are
#: byte for byte those of ``limbwatch simulate --preset quick --seed 0 --clean``.
QUICK_CLEAN_TRIALS = (0, 1, 5, 9, 11, 15, 17, 20)


@pytest.fixture(scope="session")
def quick_dataset_clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The `quick` preset's trials :data:`QUICK_CLEAN_TRIALS` without serial artefacts (`--clean`), seed 0, as a
    dataset folder (files + manifest.csv). The preset's plan itself is checked from its specs (test_sim.py)."""
    from helpers import write_specs
    from limbwatch.sim.dataset import preset_specs

    specs = [s for s in preset_specs("quick", seed=0, clean=True) if s.index in QUICK_CLEAN_TRIALS]
    return write_specs(tmp_path_factory.mktemp("quick_clean") / "data", specs, jobs=2)


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """Where tests keep artefacts worth looking at (screenshots)."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


@pytest.fixture(scope="session")
def default_model(quick_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default model (with its calibrated Diagnoser) trained by ``train_model`` on the shared `quick`
    data, split seed 0: its test split (one whole-trial loss per limb, one intact trial) is held out."""
    from limbwatch.workflow.model import train_model
    from limbwatch.workflow.defaults import DEFAULT_MODEL

    out = tmp_path_factory.mktemp("default_model") / DEFAULT_MODEL
    train_model(quick_dataset, out, model=DEFAULT_MODEL, seed=0, log=lambda m: None)
    return out


@pytest.fixture(scope="session")
def rules_model(quick_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:func:`default_model` with the rules' arbiter (``DiagnoserConfig(arbiter="rules")``): the tests of the rules
    themselves (the loss signature's rule 8, the one-call fast path), which the default arbiter no longer runs."""
    from limbwatch.diagnose import DiagnoserConfig
    from limbwatch.workflow.defaults import DEFAULT_MODEL
    from limbwatch.workflow.model import train_model

    out = tmp_path_factory.mktemp("rules_model") / DEFAULT_MODEL
    train_model(quick_dataset, out, model=DEFAULT_MODEL, seed=0, log=lambda m: None,
                diagnoser=DiagnoserConfig(arbiter="rules"))
    return out


@pytest.fixture(scope="session")
def midrun_heldout(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Eight short mid-run lost-limb trials (two per limb; the quadrupedal controller keeps pronking after
    the loss, no switch), simulator seed 23: no model trained on the `quick` data (seed 0) has seen them.
    `quick` itself puts its four mid-run trials in the training split, so none of them is held out.
    Seed 7 is retired (issue 32): five files used it and docstrings quoted results measured on it, so it
    had become a tuning set. Quote no result measured on these trials in a docstring or a floor."""
    from helpers import simulate_midrun_trials

    return simulate_midrun_trials(tmp_path_factory.mktemp("midrun") / "data", seed=23, per_limb=2, gait_s=8.0,
                                  jobs=2)


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default model (``limbwatch train``, iforest) on a tiny synthetic dataset: for the tests
    that need *a* model (fuzzing diagnose and monitor, the monitor's soak), not a good one."""
    from limbwatch.cli import main
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.limbs import Condition

    root = tmp_path_factory.mktemp("tiny_model")
    data = write_synthetic_dataset(root / "data", seed=1, duration_s=8.0, trials_per_condition={
        Condition.N: 4, Condition.LF: 2, Condition.RF: 2, Condition.LB: 2, Condition.RB: 2})
    assert main(["train", str(data), "--out", str(root / "model"), "--seed", "0"]) == 0
    return root / "model"


# ---------------------------------------------------------------- the A1 (issue 13): fault kinds, joint signature
#: Every limb x kind once (whole-trial), four intact: 20 short trials per seed.
def _kinds_preset():
    from limbwatch.limbs import FaultKind
    from limbwatch.sim.a1.dataset import A1Preset

    return A1Preset("kinds", intact=4, per_limb_kind=1, midrun_per_kind=0, gait_s=(2.5, 2.5), stand_s=(0.6, 0.6),
                    kinds=tuple(FaultKind))


def _a1_features(folder: Path):
    from limbwatch.dataset import load_dataset
    from limbwatch.detect.features import dataset_features

    ds = load_dataset(folder)
    return dataset_features(ds, ds.labeled())


@pytest.fixture(scope="session")
def a1_train(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A1 data, every limb x kind once and four intact, simulator seed 0 (the training seed)."""
    from limbwatch.sim.a1.dataset import simulate_a1_dataset

    return simulate_a1_dataset(tmp_path_factory.mktemp("a1k") / "train", preset=_kinds_preset(), seed=0, jobs=2)


@pytest.fixture(scope="session")
def a1_judged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same plan at simulator seed 1: trials no model here has seen."""
    from limbwatch.sim.a1.dataset import simulate_a1_dataset

    return simulate_a1_dataset(tmp_path_factory.mktemp("a1k") / "judged", preset=_kinds_preset(), seed=1, jobs=2)


@pytest.fixture(scope="session")
def train_f(a1_train: Path):
    return _a1_features(a1_train)


@pytest.fixture(scope="session")
def judged_f(a1_judged: Path):
    return _a1_features(a1_judged)


@pytest.fixture(scope="session")
def a1_model(a1_train: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default model trained on the training seed's trials (split seed 0), saved."""
    from limbwatch.cli import main

    out = tmp_path_factory.mktemp("a1k_model") / "model"
    assert main(["train", str(a1_train), "--out", str(out), "--seed", "0"]) == 0
    return out


@pytest.fixture(scope="session")
def a1_rules_model(a1_train: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:func:`a1_model` with the rules' arbiter (``train --arbiter rules``): the tests of rules 9 and 10 (the joint
    signature, the current ceiling) as the rules run them; the default arbiter weighs them as sources."""
    from limbwatch.cli import main

    out = tmp_path_factory.mktemp("a1k_rules_model") / "model"
    assert main(["train", str(a1_train), "--out", str(out), "--seed", "0", "--arbiter", "rules"]) == 0
    return out
