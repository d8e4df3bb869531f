"""Detectors by name. ``--model NAME`` picks one; a bundle records the name of its model.

Built-in detectors are listed by import path so that importing the registry does
not import their dependencies; :func:`register` adds others.
"""

from __future__ import annotations

import importlib

from limbwatch.errors import InputError

_BUILTIN: dict[str, str] = {
    "paper": "limbwatch.detect.autoencoder:PaperDetector",
    "dense16": "limbwatch.detect.models.dense:Dense16Detector",
    "conv1d": "limbwatch.detect.models.conv:Conv1dDetector",
    "pca": "limbwatch.detect.models.baselines:PCADetector",
    "iforest": "limbwatch.detect.models.baselines:IForestDetector",
    "winstats": "limbwatch.detect.models.stats:WinStatsDetector",
    "window-maha": "limbwatch.detect.models.window:WindowMahaDetector",
    "window-pca": "limbwatch.detect.models.window:WindowPCADetector",
    "window-iforest": "limbwatch.detect.models.window:WindowIForestDetector",
    "window-contrast": "limbwatch.detect.models.window:WindowContrastDetector",
}
_REGISTERED: dict[str, type] = {}


def register(cls: type) -> type:
    """Class decorator: make a :class:`~limbwatch.detect.base.Detector` subclass available by its ``name``."""
    if not getattr(cls, "name", ""):
        raise ValueError(f"{cls.__name__} has no name")
    _REGISTERED[cls.name] = cls
    return cls


def available() -> tuple[str, ...]:
    return tuple(sorted(set(_BUILTIN) | set(_REGISTERED)))


def get_detector_class(name: str) -> type:
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name in _BUILTIN:
        module, attr = _BUILTIN[name].split(":")
        cls = getattr(importlib.import_module(module), attr)
        _REGISTERED[name] = cls
        return cls
    raise InputError(f"unknown model {name!r}; available: {', '.join(available())}")
