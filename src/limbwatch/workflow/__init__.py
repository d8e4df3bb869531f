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

from __future__ import annotations

import importlib
from typing import Any

from limbwatch.workflow.defaults import DEFAULT_INTACT_ONLY_MODEL, DEFAULT_MODEL

_LAZY = {"Model": "limbwatch.workflow.model", "read_diagnoser": "limbwatch.workflow.model",
         "train_model": "limbwatch.workflow.model"}

__all__ = ["DEFAULT_INTACT_ONLY_MODEL", "DEFAULT_MODEL", "Model", "read_diagnoser", "train_model"]


def __getattr__(name: str) -> Any:  # the model (and the Diagnoser's kernels) load on first use
    if name not in _LAZY:
        raise AttributeError(f"module 'limbwatch.workflow' has no attribute {name!r}")
    return getattr(importlib.import_module(_LAZY[name]), name)
