"""One way to derive a seed from a run's seed and a few more integers (a limb's code, a
candidate's index, a trial's index): NumPy's ``SeedSequence`` hashes the keys, so nearby
keys give unrelated streams, and the result is a non-negative 31-bit int that torch,
scikit-learn and NumPy all accept."""

from __future__ import annotations

import numpy as np


def derive_seed(*keys: int) -> int:
    """``derive_seed(seed, limb.code)``: the same keys always give the same seed."""
    if not keys:
        raise ValueError("derive_seed needs at least one key")
    return int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1)[0] & 0x7FFFFFFF)
