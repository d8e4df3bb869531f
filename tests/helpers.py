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
