"""The Minitaur simulator (PyBullet): pronking and tripedal pronking, written as gait logs.

Public API: :func:`simulate_dataset`, :func:`simulate_trial`, :func:`run_trial`,
:class:`TrialSpec`, :data:`PRESETS`. PyBullet is imported only when a trial runs.
"""

from limbwatch.sim.dataset import PRESETS, FaultPreset, preset_specs, simulate_dataset, validation_summary
from limbwatch.sim.engine import TrialControl, TrialRun, TrialSpec, random_spec, run_trial, simulate_trial
from limbwatch.sim.cyclic import GaitKind
from limbwatch.sim.gaits import GaitParams, Policy, StumpPose

__all__ = ["simulate_dataset", "simulate_trial", "run_trial", "TrialSpec", "TrialRun", "TrialControl",
           "random_spec", "preset_specs", "PRESETS", "validation_summary", "GaitParams", "Policy", "StumpPose",
           "GaitKind", "FaultPreset"]
