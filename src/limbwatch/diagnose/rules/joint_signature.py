"""Rule 9, the joint signature for data with joint channels (:mod:`limbwatch.diagnose.joint_signature`): its fit
on the calibration runs and its tick, which fires the lock (:mod:`.lock`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbwatch.diagnose.joint_signature import JointSignatureTest, joint_trial_inputs
from limbwatch.diagnose.rules._runs import before_fault, run_inputs


@dataclass(frozen=True)
class JointSignatureConfig:
    """The joint signature's settings: ``DiagnoserConfig.joint_signature_<name>`` (``on``: ``joint_signature``)."""

    on: bool
    window_s: float  # the windowed RMS
    quantile: float  # a channel's level: factor x this percentile (%) of its intact ratios
    factor: float
    hold_s: float  # h at least this long at the clipped evidence
    margin: float  # h at least margin x the largest intact CUSUM
    clip: float  # one tick's evidence is clipped to +-this


class JointSignatureRule:
    """The joint signature's part of the Diagnoser (``joint_signature_``)."""

    def _fit_joint_signature(self, runs, judged: np.ndarray) -> JointSignatureTest | None:
        """The joint signature's levels from the intact ticks of the calibration trials (None: a trial lacks its
        channels, or too little intact motion)."""
        cfg = self.config
        got = run_inputs(runs, lambda g, names: joint_trial_inputs(g.values, g.present, g.limbs, names))
        if got is None:
            return None
        rows = [(inp[0], gate, before_fault(f), f.grid.rate_hz) for f, gate, inp in got]
        test = JointSignatureTest(**cfg.settings(cfg.part(JointSignatureConfig, "joint_signature_"))).fit(rows, judged)
        return test if test.levels_ is not None else None


    def _joint_signature(self, gate: bool) -> None:
        """One tick of the joint signature (inputs already in ``jsig``; off while a tripod runs, as the
        quadrupedal evidence); when it first fires, the alarm is up and the limb it names is locked in."""
        js = self._state.jsig
        self._fire(js, self.joint_signature_.step(js, self.normaliser_.active_, gate))



__all__ = ["JointSignatureConfig", "JointSignatureRule"]
