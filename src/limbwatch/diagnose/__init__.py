"""Diagnosis: from a detector's per-limb scores to a verdict (N, the lost limb, or unknown).

:class:`Diagnoser` (batch over a trial, or tick by tick as a
:class:`limbwatch.verdict.StreamScorer`), the evaluation (:mod:`.evaluate`) and the unlabeled
calibration (:mod:`.unlabeled`). The model folder, the comparison of models and the ``limbwatch
diagnose`` command are in :mod:`limbwatch.workflow` (the default models: :mod:`limbwatch.workflow.defaults`).
"""

from limbwatch.diagnose.diagnoser import (
    DIAGNOSER_JSON,
    Diagnoser,
    DiagnoserConfig,
    TrialAssessment,
    VerdictTrace,
    is_calibrated,
)

__all__ = ["DIAGNOSER_JSON", "Diagnoser", "DiagnoserConfig",
           "TrialAssessment", "VerdictTrace", "is_calibrated"]
