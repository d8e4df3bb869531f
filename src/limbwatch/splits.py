"""Train / validation / test splits.

The default is **by trial**, stratified by condition (and by mid-run or not), seeded:
samples of one trial never land on both sides. The study split 60:20:20 without
saying how; :func:`split_samples` splits pooled samples the way a naive
replication would, and leaks neighbouring samples between train and test. It
exists only to replicate the study and says so.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from limbwatch.dataset import TrialInfo

DEFAULT_RATIOS = (0.6, 0.2, 0.2)


@dataclass(frozen=True)
class Split:
    train: tuple[TrialInfo, ...]
    val: tuple[TrialInfo, ...]
    test: tuple[TrialInfo, ...]
    seed: int
    ratios: tuple[float, float, float] = DEFAULT_RATIOS
    mode: str = "by_trial"

    def part(self, name: str) -> tuple[TrialInfo, ...]:
        return {"train": self.train, "val": self.val, "test": self.test}[name]

    def which(self, info: TrialInfo) -> str | None:
        for name in ("train", "val", "test"):
            if info in self.part(name):
                return name
        return None


def _allocate(n: int, ratios: Sequence[float]) -> list[int]:
    """Largest-remainder counts; with n >= 3 every part with a positive ratio gets one."""
    r = np.asarray(ratios, float) / float(sum(ratios))
    raw = r * n
    counts = np.floor(raw).astype(int)
    for i in np.argsort(-(raw - counts), kind="stable")[: n - counts.sum()]:
        counts[i] += 1
    if n >= len(r):
        for i in range(len(r)):
            if counts[i] == 0 and r[i] > 0:
                counts[int(np.argmax(counts))] -= 1
                counts[i] += 1
    return counts.tolist()


def split_trials(infos: Sequence[TrialInfo], *, seed: int = 0,
                 ratios: tuple[float, float, float] = DEFAULT_RATIOS) -> Split:
    """Split labelled trials 60:20:20 by trial, stratified by :attr:`TrialInfo.stratum`."""
    groups: dict[str, list[TrialInfo]] = defaultdict(list)
    for info in infos:
        if info.is_labeled:
            groups[info.stratum].append(info)
    parts: list[list[TrialInfo]] = [[], [], []]
    for key in sorted(groups):
        members = sorted(groups[key], key=lambda i: str(i.path))
        ss = np.random.SeedSequence([seed, *key.encode()])
        order = np.random.default_rng(ss).permutation(len(members))
        counts = _allocate(len(members), ratios)
        start = 0
        for p, c in enumerate(counts):
            parts[p].extend(members[i] for i in order[start:start + c])
            start += c
    return Split(tuple(parts[0]), tuple(parts[1]), tuple(parts[2]), seed=seed, ratios=ratios)


def split_samples(n_samples: int, *, seed: int = 0,
                  ratios: tuple[float, float, float] = DEFAULT_RATIOS) -> tuple[np.ndarray, ...]:
    """REPLICATION ONLY: shuffle pooled samples and cut 60:20:20 (leaks neighbours between parts)."""
    order = np.random.default_rng(seed).permutation(n_samples)
    counts = _allocate(n_samples, ratios)
    a, b = counts[0], counts[0] + counts[1]
    return order[:a], order[a:b], order[b:]
