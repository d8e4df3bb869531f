"""What a diagnosis says, and what a streaming scorer offers the monitor.

A :class:`Verdict` is ``N`` (intact), a faulty limb, or ``unknown`` (several limbs,
or data too poor to judge); an :class:`Assessment` adds what is wrong with the limb
named (``fault``: one :class:`~limbwatch.limbs.FaultKind`, or several that the logs
cannot tell apart). :func:`recovery_gait` maps verdict and kind to the gait the robot
should switch to: pure, so a controller can call it on every verdict.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from limbwatch.limbs import Condition, FaultKind, Limb


class Verdict(enum.Enum):
    N = "N"
    LF = "LF"
    RF = "RF"
    LB = "LB"
    RB = "RB"
    UNKNOWN = "unknown"

    @property
    def limb(self) -> Limb | None:
        return Limb[self.value] if self.value in Limb.__members__ else None

    @classmethod
    def of(cls, x: Limb | Condition | None) -> Verdict:
        if x is None or x is Condition.N:
            return cls.N
        return cls[x.name]

    @classmethod
    def parse(cls, text: str) -> Verdict:
        if not isinstance(text, str):  # a malformed file's value: a ValueError the reader turns into its error
            raise ValueError(f"not a verdict: {text!r}")
        t = text.strip()
        return cls.UNKNOWN if t.lower() == "unknown" else cls[Condition.parse(t).name]

    def __str__(self) -> str:
        return self.value


class Gait(enum.Enum):
    """The gaits a verdict can ask for (the simulator implements each)."""

    PRONK = "pronk"  # fore-aft quadrupedal pronking
    TRIPOD_NO_LF = "tripod_no_LF"  # fore-aft tripedal pronking without the left-front limb
    TRIPOD_NO_RF = "tripod_no_RF"
    TRIPOD_NO_LB = "tripod_no_LB"
    TRIPOD_NO_RB = "tripod_no_RB"
    STAND = "stand"  # stop and stand: the data does not say which body the robot has
    # The quadrupedal pronk with a reduced load share on one limb (a weak motor: the leg still
    # works, but less of the body's weight is put on it).
    SPARE_LF = "spare_LF"
    SPARE_RF = "spare_RF"
    SPARE_LB = "spare_LB"
    SPARE_RB = "spare_RB"

    @property
    def missing_limb(self) -> Limb | None:
        return Limb[self.value[-2:]] if self.value.startswith("tripod_no_") else None

    @property
    def spared_limb(self) -> Limb | None:
        return Limb[self.value[-2:]] if self.value.startswith("spare_") else None

    @classmethod
    def tripod_without(cls, limb: Limb) -> Gait:
        return cls(f"tripod_no_{limb.name}")

    @classmethod
    def sparing(cls, limb: Limb) -> Gait:
        return cls(f"spare_{limb.name}")

    def __str__(self) -> str:
        return self.value


def fault_kinds(fault: FaultKind | Iterable[FaultKind] | None) -> frozenset[FaultKind]:
    """The kinds a ``fault`` stands for (one kind, several, or None: ``lost``, the study's fault)."""
    if fault is None:
        return frozenset({FaultKind.LOST})
    if isinstance(fault, FaultKind):
        return frozenset({fault})
    kinds = frozenset(fault)
    if not kinds or not all(isinstance(k, FaultKind) for k in kinds):
        raise ValueError(f"a fault is a FaultKind or a non-empty set of them, got {fault!r}")
    return kinds


def fault_label(verdict: Verdict, fault: FaultKind | Iterable[FaultKind] | None) -> str | None:
    """What a verdict says is wrong: ``"lost"``, ``"lost|lower"`` (kinds not separable, in
    :class:`FaultKind` order), or None when the verdict names no limb (``fault`` None: ``lost``)."""
    if verdict.limb is None:
        return None
    return "|".join(k.value for k in FaultKind if k in fault_kinds(fault))


def recovery_gait(verdict: Verdict, fault: FaultKind | Iterable[FaultKind] | None = None) -> Gait:
    """The gait for a verdict and the kind of its fault: pronk when intact, stand when unknown; for a named
    limb the quadrupedal gait sparing it when the motor is ``weak`` (the leg still works), else the tripod
    without it (``lost``, ``lower``, ``locked``; ``fault`` None means ``lost``). A set of kinds that cannot be
    told apart takes the tripod as soon as one of them is not ``weak`` (the safer gait)."""
    if verdict is Verdict.N:
        return Gait.PRONK
    if verdict is Verdict.UNKNOWN:
        return Gait.STAND
    if fault_kinds(fault) == {FaultKind.WEAK}:
        return Gait.sparing(verdict.limb)  # type: ignore[arg-type]
    return Gait.tripod_without(verdict.limb)  # type: ignore[arg-type]


@dataclass(frozen=True)
class LimbEvidence:
    """Why a verdict names (or clears) a limb."""

    score: float  # the detector's anomaly score for this limb (higher = more anomalous)
    flagged_share: float  # share of the samples considered that were flagged anomalous
    channel_error: tuple[float, ...] | None = None  # per-channel reconstruction error, where the model has one


@dataclass(frozen=True)
class Assessment:
    """A verdict with its confidence and the evidence per limb."""

    verdict: Verdict
    confidence: float
    per_limb: Mapping[Limb, LimbEvidence] = field(default_factory=dict)
    time_ms: float | None = None
    #: What is wrong with the limb named (kinds in FaultKind order; several when the logs cannot tell them
    #: apart); None when the verdict names no limb, or the scorer does not judge the kind (then ``lost``).
    fault: tuple[FaultKind, ...] | None = None

    @property
    def recovery_gait(self) -> Gait:
        return recovery_gait(self.verdict, self.fault)

    @property
    def fault_text(self) -> str | None:
        """``"lost"``, ``"lost|lower"`` (not separable), or None when the verdict names no limb."""
        return fault_label(self.verdict, self.fault)


@dataclass(frozen=True, eq=False)
class Tick:
    """One tick of the stream: every limb's channels at one controller time.

    ``present[j]`` is False where limb ``limbs[j]`` had no record this tick (its
    ``values`` row is NaN then): a silent limb is missing data, not a lost limb.
    """

    time_ms: float
    values: np.ndarray  # (L, C)
    present: np.ndarray  # (L,) bool
    limbs: tuple[Limb, ...]


@runtime_checkable
class StreamScorer(Protocol):
    """What the monitor drives: a diagnosis that takes one tick at a time."""

    def reset(self) -> None: ...

    def update_one(self, tick: Tick) -> Assessment: ...
