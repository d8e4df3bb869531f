"""The study's detector and the tooling around it: train, evaluate, report, export.

A detector scores each (tick, limb) of a trial (higher = more anomalous) and flags
a sample when its score exceeds that limb's threshold. Detectors are registered by
name (:mod:`limbwatch.detect.registry`); ``paper`` is the published method
(:mod:`limbwatch.detect.autoencoder`). A trained detector lives in a bundle
folder (:mod:`limbwatch.detect.bundle`).

Importing this package does not import torch (scoring runs on NumPy), nor scikit-learn until
:class:`Detector` is used: the command line lists the models without loading them.
"""

from limbwatch.detect.registry import available, get_detector_class

__all__ = ["Detector", "available", "get_detector_class"]


def __getattr__(name: str):
    if name == "Detector":
        from limbwatch.detect.base import Detector

        return Detector
    raise AttributeError(f"module 'limbwatch.detect' has no attribute {name!r}")
