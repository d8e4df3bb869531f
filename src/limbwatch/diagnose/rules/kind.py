"""Rule 7, the fault's kind (:mod:`limbwatch.diagnose.kind`): its fit, and the kind of the named limb, in a
stream and over a trial (with ``weak`` joined in when the current ceiling named the limb)."""

from __future__ import annotations

from collections.abc import Sequence

from limbwatch.detect.features import TrialFeatures
from limbwatch.diagnose.kind import FaultKindClassifier, StreamKind
from limbwatch.diagnose.rules.ceiling import with_ceiling
from limbwatch.limbs import FaultKind
from limbwatch.verdict import Tick, Verdict

_LIMB_OF = {v: v.limb for v in Verdict}


class KindRule:
    """The kind stage's part of the Diagnoser (``kind_``)."""

    def _stream_fault(self, tick: Tick, v: Verdict, gate: bool):
        """The kind of the named limb's fault in the stream (:class:`~.kind.StreamKind`; only while named)."""
        st = self._state
        if st.kind is None:
            st.kind = StreamKind(self.kind_, self._layout[0], self._layout[2])
        return with_ceiling(st.kind.update(tick.values, tick.present, st.codes, gate, _LIMB_OF[v]), st, v,
                            self.kind_.kinds_)

    def _trial_fault(self, features: TrialFeatures, final: Verdict, first_alarm: int):
        """The kind of the limb a trial's verdict names, from its channels since the first alarm."""
        return with_ceiling(self.kind_.predict(features, final.limb, first_alarm), self._state, final,
                            self.kind_.kinds_)


def fit_kind_stage(trials: Sequence[TrialFeatures], seed: int = 0) -> FaultKindClassifier:
    """The fault-kind stage fitted on labelled trials; ``lost`` only when they cannot fit it (no intact motion)."""
    try:
        return FaultKindClassifier(seed=seed).fit(trials)
    except ValueError:
        return FaultKindClassifier.only(FaultKind.LOST)



__all__ = ["KindRule", "fit_kind_stage"]
