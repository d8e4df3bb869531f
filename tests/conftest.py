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


@pytest.fixture(scope="session")
def quick_dataset_clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The simulator's `quick` preset without serial artefacts (`--clean`), seed 0."""
    from limbwatch.sim import simulate_dataset

    out = tmp_path_factory.mktemp("quick_clean") / "data"
    return Path(simulate_dataset(out, preset="quick", seed=0, jobs=2, clean=True))


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """Where tests keep artefacts worth looking at (screenshots)."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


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
