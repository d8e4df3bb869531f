"""Diagnosis: from a detector's per-limb scores to a verdict (N, the lost limb, or unknown).

:class:`Diagnoser` (batch over a trial, or tick by tick as a
:class:`limbwatch.verdict.StreamScorer`), the evaluation (:mod:`.evaluate`), the
comparison of models (:mod:`.compare`) and the ``limbwatch diagnose`` command.
"""

from limbwatch.diagnose.diagnoser import (
    DIAGNOSER_JSON,
    Diagnoser,
    DiagnoserConfig,
    TrialAssessment,
    VerdictTrace,
    attach_diagnoser,
    is_calibrated,
    load_diagnoser,
)

#: The model ``limbwatch train`` should use by default: the best of the comparison (docs/diagnosis.md).
DEFAULT_MODEL = "iforest"

__all__ = ["DEFAULT_MODEL", "DIAGNOSER_JSON", "Diagnoser", "DiagnoserConfig", "TrialAssessment", "VerdictTrace",
           "attach_diagnoser", "is_calibrated", "load_diagnoser"]
