"""The workflow's defaults: which model ``train`` fits, and the note every ``--uncalibrated`` run prints."""

from __future__ import annotations

#: The model ``limbwatch train`` should use by default: the best of the comparison (docs/diagnosis.md).
DEFAULT_MODEL = "iforest"
#: The model of ``limbwatch train --intact-only`` (no fault labels) unless ``--model`` says otherwise: the
#: model the unlabeled protocol chose without the held-out gait for each of the four gaits of ``zoo``
#: (docs/generalisation.md); ``iforest`` stays the labelled default (chosen for all four there too).
DEFAULT_INTACT_ONLY_MODEL = "winstats"

#: The models ``limbwatch compare`` trains side by side.
CANDIDATES = ("paper", "dense16", "conv1d", "winstats", "pca", "iforest")
#: The candidates of ``--model auto`` and of the holdout's model choice: cheap, NumPy-scored models
#: (the torch autoencoders are left out by default: minutes per fit, and never ahead in ``compare``).
AUTO_CANDIDATES = ("iforest", "winstats", "window-maha", "window-iforest")

#: Said (stdout and stderr) whenever a command runs with ``--uncalibrated``.
UNCALIBRATED_NOTE = ("note: --uncalibrated: the Diagnoser is uncalibrated (default normalisation and CUSUM "
                     "threshold, not the model's diagnoser.json): verdicts are not the calibrated model's")

__all__ = ["AUTO_CANDIDATES", "CANDIDATES", "DEFAULT_INTACT_ONLY_MODEL", "DEFAULT_MODEL", "UNCALIBRATED_NOTE"]
