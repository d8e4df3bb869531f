"""What the Diagnoser reports over a trial: the verdict at every tick (:class:`VerdictTrace`) and the
trial's assessment (:class:`TrialAssessment`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbwatch.verdict import Assessment, Verdict

#: Per-tick verdict codes of a trace: index into this tuple.
TRACE_VERDICTS: tuple[Verdict, ...] = (Verdict.N, Verdict.LF, Verdict.RF, Verdict.LB, Verdict.RB, Verdict.UNKNOWN)
VERDICT_CODE = {v: i for i, v in enumerate(TRACE_VERDICTS)}


@dataclass(frozen=True, eq=False)
class VerdictTrace:
    """Per tick of a trial: the verdict code (index into :data:`TRACE_VERDICTS`), confidence, gate, statistic."""

    verdict: np.ndarray  # (T,) int8
    confidence: np.ndarray  # (T,) float
    gate: np.ndarray  # (T,) bool
    time_ms: np.ndarray  # (T,)
    statistic: np.ndarray  # (T,) the detection statistic divided by h (alarm above 1)
    #: (T, 4) per limb (array order) the slow EWMA of the normalised log-score ``z`` after the tick: the
    #: evidence the isolation and the fallback use (NaN for a limb the diagnoser does not use).
    evidence: np.ndarray | None = None
    #: (T, 4) the isolation posterior over the limbs after the tick (0 before any gated tick).
    posterior: np.ndarray | None = None

    def verdict_at(self, t: int) -> Verdict:
        return TRACE_VERDICTS[int(self.verdict[t])]

    def first_alarm(self) -> int | None:
        """The first tick whose verdict is not N, or None."""
        idx = np.flatnonzero(self.verdict != VERDICT_CODE[Verdict.N])
        return int(idx[0]) if idx.size else None


@dataclass(frozen=True)
class TrialAssessment(Assessment):
    """An :class:`Assessment` of a whole trial, with the per-tick verdict trace."""

    trace: VerdictTrace | None = None
    alarm_time_ms: float | None = None
    name: str = ""


__all__ = ["TRACE_VERDICTS", "VERDICT_CODE", "TrialAssessment", "VerdictTrace"]
