"""The workflow's defaults: which model ``train`` fits, and the note every ``--uncalibrated`` run prints."""

from __future__ import annotations

#: The model ``limbwatch train`` should use by default: the best of the comparison (docs/diagnosis.md).
DEFAULT_MODEL = "iforest"
#: The model of ``limbwatch train --intact-only`` (no fault labels) unless ``--model`` says otherwise: the
#: model the unlabeled protocol chose without the held-out gait for each of the four gaits of ``zoo``
#: (docs/generalisation.md); ``iforest`` stays the labelled default (chosen for all four there too).
DEFAULT_INTACT_ONLY_MODEL = "winstats"

#: Said (stdout and stderr) whenever a command runs with ``--uncalibrated``.
UNCALIBRATED_NOTE = ("note: --uncalibrated: the Diagnoser is uncalibrated (default normalisation and CUSUM "
                     "threshold, not the model's diagnoser.json): verdicts are not the calibrated model's")

__all__ = ["DEFAULT_INTACT_ONLY_MODEL", "DEFAULT_MODEL", "UNCALIBRATED_NOTE"]
