"""What a detector sees of a trial: the tick grid, the in-motion mask, and a label per tick.

Pure functions; no state. A *sample* of limb ``L`` is one tick of the grid at which
the robot is in motion (:func:`limbwatch.motion.in_motion`, as in the study) and
``L`` has a record: its channels (extension, velocity, current alpha, current beta
in log format v1) form the sample. Nothing is filled in: a missing record is no sample.

Labels: a tick of a trial with condition ``C`` is *damaged* when ``C`` is a lost limb
and the fault is active (the whole trial, or from ``fault_time_ms`` on for a
mid-run fault); the *state* of a tick is ``C`` when damaged, ``N`` otherwise.
Pre-fault ticks of a mid-run trial are intact samples.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limbwatch.dataset import Dataset, TrialInfo
from limbwatch.errors import InputError
from limbwatch.limbs import ARRAY_ORDER, CONDITIONS, Condition, Limb
from limbwatch.motion import in_motion
from limbwatch.trial import Grid, Trial

#: The index of each condition in :data:`CONDITIONS` (N, LF, RF, LB, RB), used in state arrays.
STATE_INDEX = {c: i for i, c in enumerate(CONDITIONS)}


def damage_mask(grid: Grid, condition: Condition | None, fault_time_ms: float | None) -> np.ndarray:
    """Per tick: True where the trial's fault is active (controller clock compared with ``fault_time_ms``)."""
    if condition is None or condition.is_intact:
        return np.zeros(grid.n_ticks, dtype=bool)
    if fault_time_ms is None:
        return np.ones(grid.n_ticks, dtype=bool)
    return (grid.t0_ms + 1000.0 * grid.time_s) >= fault_time_ms


@dataclass(frozen=True, eq=False)
class TrialFeatures:
    """One trial as the detectors see it."""

    name: str
    grid: Grid
    motion: np.ndarray  # (T,) bool
    damaged: np.ndarray  # (T,) bool
    condition: Condition | None
    info: TrialInfo | None = None

    @property
    def state(self) -> np.ndarray:
        """Per tick, the index in :data:`CONDITIONS` of the condition in effect (N before a mid-run fault)."""
        s = np.zeros(self.grid.n_ticks, dtype=np.int8)
        if self.condition is not None and not self.condition.is_intact:
            s[self.damaged] = STATE_INDEX[self.condition]
        return s

    def has_limb(self, limb: Limb) -> bool:
        return limb in self.grid.limbs

    def limb_mask(self, limb: Limb) -> np.ndarray:
        """Ticks that are samples of ``limb``: in motion and with a record of that limb."""
        if limb not in self.grid.limbs:
            return np.zeros(self.grid.n_ticks, dtype=bool)
        return self.motion & self.grid.present[:, self.grid.limb_index(limb)]

    def limb_values(self, limb: Limb, channel_idx: Sequence[int] | None = None) -> np.ndarray:
        """The samples of ``limb``: (n, C) float64, in tick order."""
        m = self.limb_mask(limb)
        if not m.any():
            return np.zeros((0, len(channel_idx) if channel_idx is not None else len(self.grid.channels)))
        v = self.grid.values[m, self.grid.limb_index(limb), :]
        return v if channel_idx is None else v[:, list(channel_idx)]


def trial_features(trial: Trial, info: TrialInfo | None = None, *, name: str | None = None) -> TrialFeatures:
    """Grid, motion mask and labels of one trial."""
    grid = trial.grid()
    motion = in_motion(grid)
    condition = info.condition if info is not None else None
    fault = info.fault_time_ms if info is not None else None
    return TrialFeatures(
        name=name or (info.name if info is not None else (trial.source or "trial")),
        grid=grid, motion=motion, damaged=damage_mask(grid, condition, fault),
        condition=condition, info=info)


def features_of(item: str | Path | Trial | TrialFeatures, profile=None) -> TrialFeatures:
    """The features of a log file (any format :func:`limbwatch.readers.read_any` reads, joint logs with
    ``profile``), a :class:`Trial`, or ``item`` itself when it is already features."""
    if isinstance(item, TrialFeatures):
        return item
    if isinstance(item, Trial):
        return trial_features(item, None, name=item.source)
    from limbwatch.readers import read_any

    return trial_features(read_any(item, profile=profile), None, name=str(item))

def dataset_features(dataset: Dataset, infos: Iterable[TrialInfo]) -> list[TrialFeatures]:
    from limbwatch.progress import bar

    infos = list(infos)
    return [trial_features(dataset.load(info), info) for info in bar(infos, desc="reading trials", unit="trial")]


def channel_indices(grid: Grid, names: Sequence[str], *, where: str = "") -> list[int]:
    """The indices of the named channels in ``grid``; an :class:`InputError` names a missing one."""
    have = [c.name for c in grid.channels]
    missing = [n for n in names if n not in have]
    if missing:
        raise InputError(f"the data lacks the channels {missing} the model needs (it has {have})",
                         path=where or None)
    return [have.index(n) for n in names]


@dataclass(frozen=True, eq=False)
class LimbSamples:
    """The samples of one limb pooled over trials, with where each came from."""

    limb: Limb
    values: np.ndarray  # (n, C)
    trial: np.ndarray  # (n,) index into the trial list
    tick: np.ndarray  # (n,) tick in that trial's grid
    state: np.ndarray  # (n,) index into CONDITIONS

    def __len__(self) -> int:
        return int(self.values.shape[0])

    @property
    def intact(self) -> np.ndarray:
        return self.state == STATE_INDEX[Condition.N]

    @property
    def own_fault(self) -> np.ndarray:
        """Samples taken while this very limb was lost."""
        return self.state == STATE_INDEX[Condition.of(self.limb)]


def pool_limb(features: Sequence[TrialFeatures], limb: Limb, channel_names: Sequence[str]) -> LimbSamples:
    vals, tr, tk, st = [], [], [], []
    for i, f in enumerate(features):
        m = f.limb_mask(limb)
        if not m.any():
            continue
        idx = channel_indices(f.grid, channel_names, where=f.name)
        ticks = np.flatnonzero(m)
        vals.append(f.grid.values[ticks, f.grid.limb_index(limb)][:, idx])
        tr.append(np.full(ticks.size, i, dtype=np.int32))
        tk.append(ticks.astype(np.int32))
        st.append(f.state[ticks])
    if not vals:
        c = len(channel_names)
        return LimbSamples(limb, np.zeros((0, c)), np.zeros(0, np.int32), np.zeros(0, np.int32),
                           np.zeros(0, np.int8))
    return LimbSamples(limb, np.concatenate(vals), np.concatenate(tr), np.concatenate(tk), np.concatenate(st))


def common_channels(features: Sequence[TrialFeatures]) -> tuple[str, ...]:
    """The channel names every trial has, in the order of the first trial."""
    if not features:
        return ()
    names = [c.name for c in features[0].grid.channels]
    for f in features[1:]:
        have = {c.name for c in f.grid.channels}
        names = [n for n in names if n in have]
    return tuple(names)


def limbs_with_samples(features: Sequence[TrialFeatures]) -> tuple[Limb, ...]:
    return tuple(limb for limb in ARRAY_ORDER if any(f.limb_mask(limb).any() for f in features))


def file_sha256(path: str | Path) -> str:
    """The content hash of a log file; of a rosbag2 folder, over its files' names and bytes (sorted)."""
    h = hashlib.sha256()
    p = Path(path)
    if p.is_dir():
        for f in sorted(x for x in p.rglob("*") if x.is_file()):
            h.update(f.relative_to(p).as_posix().encode() + b"\0" + file_sha256(f).encode() + b"\n")
        return h.hexdigest()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def data_fingerprint(file_hashes: Iterable[str], split_seed: int) -> str:
    """The training data's identity: sha256 over the sorted content hashes of its files and the split seed."""
    h = hashlib.sha256()
    for fh in sorted(file_hashes):
        h.update(fh.encode() + b"\n")
    h.update(f"split_seed={int(split_seed)}".encode())
    return h.hexdigest()
