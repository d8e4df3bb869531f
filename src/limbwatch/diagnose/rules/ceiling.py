"""Rule 10, the current ceiling of a weak motor (:mod:`limbwatch.diagnose.ceiling`): its fit on the calibration
runs, its tick (which fires the lock unless one is in, :mod:`.lock`) and the ``weak`` it adds to the kinds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbwatch.diagnose.ceiling import CeilingTest, ceiling_trial_inputs, current_channels
from limbwatch.diagnose.rules._runs import before_fault, run_inputs
from limbwatch.diagnose.stream_state import StreamState
from limbwatch.limbs import FaultKind
from limbwatch.verdict import Verdict


@dataclass(frozen=True)
class CeilingConfig:
    """The current ceiling's settings: ``DiagnoserConfig.ceiling_<name>`` (``on``: ``ceiling``)."""

    on: bool
    bin_a: float  # the histograms' bin
    plateau_a: float  # the plateau: ticks within this below the motor's 99.5th percentile
    min_current_a: float  # a motor whose 99.5th percentile is below this is not judged
    min_motion_s: float  # judged after this much motion
    every_s: float  # one evaluation every this much motion
    margin: float  # levels: margin x the largest intact values
    confirm: int  # evaluations in a row over the level that name the limb
    plateau_below: float  # plateaus count only below this x the largest intact current
    half_life_s: float | None  # the evidence forgotten at this half-life (None: never)
    over_learned: bool  # the limb named replaces one the learned isolation locked in


class CeilingRule:
    """The current ceiling's part of the Diagnoser (``ceiling_``)."""

    def _fit_ceiling(self, runs, judged: np.ndarray) -> CeilingTest | None:
        """The current ceiling's levels from the intact ticks of the calibration trials (None: no current channel,
        trials with other channels, or too little intact motion)."""
        cfg = self.config
        want = current_channels([c.name for c in runs[0][0].grid.channels]) if runs else ()
        got = run_inputs(runs, lambda g, names: ceiling_trial_inputs(g.values, g.present, g.limbs, names, want)) \
            if want else None
        if got is None:
            return None
        rows = [(*inp, gate, before_fault(f), f.grid.rate_hz) for f, gate, inp in got]
        test = CeilingTest(**cfg.settings(cfg.part(CeilingConfig, "ceiling_"))).fit(rows, judged, want)
        return test if test.levels_ is not None else None


    def _ceiling(self, gate: bool) -> None:
        """One tick of the current ceiling (inputs already in ``ceil``); when it first fires, the alarm is up and
        the limb it names is locked in, unless a verdict is locked in already by rules 8-9 or the controller (a
        stump's flat current is no weak motor) or, with ``over_learned`` off, by the learned isolation."""
        cs = self._state.ceil
        if self._fire(cs, self.ceiling_.step(cs, self.normaliser_.active_, gate), unless_locked=True,
                      over_learned=self.ceiling_.over_learned):
            cs.locked = True



def with_ceiling(fault, st: StreamState, verdict: Verdict, kinds) -> tuple[FaultKind, ...]:
    """The kinds reported for the named limb, with ``weak`` joined in when the current ceiling named it (a current
    cut off at a limit is a weak motor's, which the kind stage may not see: it judges the limb's channels since
    the alarm, not their top) and the model knows the kind."""
    cs = st.ceil
    if fault is None or cs is None or not cs.locked or cs.fired is not verdict.limb or FaultKind.WEAK not in kinds \
            or FaultKind.WEAK in fault:
        return fault
    return tuple(k for k in kinds if k in fault or k is FaultKind.WEAK)


__all__ = ["CeilingConfig", "CeilingRule", "with_ceiling"]
