"""Small builders for synthetic trials, shared by the tests."""

from __future__ import annotations

import numpy as np

from limbwatch.trial import Trial


def synthetic_trial(*, stand_s: float = 2.0, pronk_s: float = 4.0, rate_hz: float = 60.0, seed: int = 0,
                    hop_hz: float = 2.5, noise: float = 0.002) -> tuple[Trial, np.ndarray]:
    """Stand, pronk, stand again. Returns the trial and the true in-motion mask per tick."""
    rng = np.random.default_rng(seed)
    n_stand = int(stand_s * rate_hz)
    n_pronk = int(pronk_s * rate_hz)
    n = 2 * n_stand + n_pronk
    t_s = np.arange(n) / rate_hz
    moving = np.zeros(n, dtype=bool)
    moving[n_stand:n_stand + n_pronk] = True
    phase = 2 * np.pi * hop_hz * t_s
    values = np.zeros((n, 4, 4))
    for j in range(4):
        ext = 0.2 + np.where(moving, 0.05 * np.sin(phase + 0.1 * j), 0.0)
        vel = np.where(moving, 0.05 * 2 * np.pi * hop_hz * np.cos(phase + 0.1 * j), 0.0)
        ia = 2.0 + np.where(moving, 8.0 * np.maximum(0, -np.sin(phase)), 0.0)
        ib = 2.1 + np.where(moving, 7.0 * np.maximum(0, -np.sin(phase)), 0.0)
        values[:, j, 0] = ext + rng.normal(0, noise * 0.1, n)
        values[:, j, 1] = vel + rng.normal(0, noise * 2, n)
        values[:, j, 2] = ia + rng.normal(0, noise * 20, n)
        values[:, j, 3] = ib + rng.normal(0, noise * 20, n)
    time_ms = 5000.0 + t_s * 1000.0
    return Trial.from_arrays(np.round(time_ms, 1), values), moving


def simulate_midrun_trials(out, *, seed: int, per_limb: int = 2, gait_s: float = 8.0, jobs: int = 2):
    """Mid-run lost-limb trials only (the quadrupedal controller keeps pronking after the loss: no switch),
    short, with serial artefacts, written as a dataset folder (files + manifest.csv). ``seed`` other than
    the shared ``quick`` data's 0 gives trials no model trained on ``quick`` has seen."""
    from limbwatch.sim.dataset import Preset, preset_specs

    preset = Preset("midrun-heldout", (), midrun_per_limb=per_limb, gait_s=(gait_s, gait_s), stand_s=(1.0, 1.5))
    return write_specs(out, preset_specs(preset, seed=seed, clean=False), jobs)


def simulate_unaware_trials(out, *, seed: int, intact: int = 2, per_limb: int = 2, gait_s: float = 8.0,
                            jobs: int = 2):
    """Whole-trial lost-limb trials with the controller unaware (``tripedal=False``: the quadrupedal pronk
    runs from the start with the leg gone, what the robot does until it detects the loss), plus ``intact``
    intact trials, short, with serial artefacts, as a dataset folder. ``seed`` other than the shared
    ``quick`` data's 0 gives trials no model trained on ``quick`` has seen."""
    from dataclasses import replace

    from limbwatch.limbs import Condition
    from limbwatch.sim.dataset import LOST_CONDITIONS, Preset, preset_specs

    counts = ((Condition.N, intact), *((c, per_limb) for c in LOST_CONDITIONS))
    preset = Preset("unaware-heldout", counts, midrun_per_limb=0, gait_s=(gait_s, gait_s), stand_s=(1.0, 1.5))
    return write_specs(out, [replace(s, tripedal=False) for s in preset_specs(preset, seed=seed, clean=False)], jobs)


def write_specs(out, specs, jobs: int):
    """Simulate ``specs`` and write them as a dataset folder (trial files, with serial artefacts unless the specs
    are clean, + manifest.csv)."""
    from pathlib import Path

    from limbwatch.dataset import write_manifest
    from limbwatch.fsutil import atomic_write_bytes
    from limbwatch.sim.dataset import _run_local, trial_relpath

    out = Path(out)
    by_index = {s.index: s for s in specs}
    for index, data, _summary, _motors in _run_local(specs, jobs):
        atomic_write_bytes(out / trial_relpath(by_index[index]), data)
    write_manifest(out / "manifest.csv", [{"file": trial_relpath(s), "condition": s.condition.name,
                                           "trial": s.index, "fault_time_ms": s.fault_time_ms} for s in specs])
    return out


def synthetic_split(root, *, seed: int, trials_per_condition, duration_s: float, midrun_per_fault: int = 0):
    """A synthetic dataset written to ``root`` and split by trial (seed 0): (root, (train, val, test) features)."""
    from limbwatch.dataset import load_dataset
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.detect.features import dataset_features
    from limbwatch.splits import split_trials

    root = write_synthetic_dataset(root, seed=seed, trials_per_condition=trials_per_condition,
                                   midrun_per_fault=midrun_per_fault, duration_s=duration_s)
    ds = load_dataset(root)
    sp = split_trials(ds.labeled(), seed=0)
    return root, tuple(dataset_features(ds, p) for p in (sp.train, sp.val, sp.test))
