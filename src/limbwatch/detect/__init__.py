"""The study's detector and the tooling around it: train, evaluate, report, export.

A detector scores each (tick, limb) of a trial (higher = more anomalous) and flags
a sample when its score exceeds that limb's threshold. Detectors are registered by
name (:mod:`limbwatch.detect.registry`); ``paper`` is the published method
(:mod:`limbwatch.detect.autoencoder`). A trained detector lives in a bundle
folder (:mod:`limbwatch.detect.bundle`).

Importing this package does not import torch: scoring runs on NumPy.
"""

from limbwatch.detect.base import Detector
from limbwatch.detect.registry import available, get_detector_class

__all__ = ["Detector", "available", "get_detector_class"]
