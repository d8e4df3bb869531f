"""The top layer: the model folder (:class:`Model`), training and comparing, the CLI and the closed loop.

Layers, each importing only those below it (``tests/test_layering.py`` checks it):
the core modules (``limbs``, ``trial``, ``logs``, ``readers``, ``dataset``, ``splits``, ...)
< ``sim`` and ``detect`` < ``diagnose`` (with ``diagnostics``) < ``stream`` < ``workflow``.

* :mod:`.model`: :class:`Model`, one owner for ``bundle.json`` + ``weights.safetensors`` +
  ``diagnoser.json``; :mod:`.training`: the one training code path;
* :mod:`.evaluation`, :mod:`.report`, :mod:`.compare`, :mod:`.protocol`: evaluate, report,
  compare models, leave one gait out and ``--model auto``;
* :mod:`.closed_loop`: the monitor in the simulator's loop; :mod:`.cli`: the ``limbwatch`` command;
* :mod:`.defaults`: the default models.
"""

from limbwatch.workflow.defaults import DEFAULT_INTACT_ONLY_MODEL, DEFAULT_MODEL
from limbwatch.workflow.model import Model, read_diagnoser, train_model

__all__ = ["DEFAULT_INTACT_ONLY_MODEL", "DEFAULT_MODEL", "Model", "read_diagnoser", "train_model"]
