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
#: The model of ``limbwatch train --intact-only`` (no fault labels) unless ``--model`` says otherwise: the
#: model the unlabeled protocol chose without the held-out gait for each of the four gaits of ``zoo``
#: (docs/generalisation.md); ``iforest`` stays the labelled default (chosen for all four there too).
DEFAULT_INTACT_ONLY_MODEL = "winstats"

__all__ = ["DEFAULT_INTACT_ONLY_MODEL", "DEFAULT_MODEL", "DIAGNOSER_JSON", "Diagnoser", "DiagnoserConfig",
           "TrialAssessment", "VerdictTrace", "attach_diagnoser", "is_calibrated", "load_diagnoser"]
