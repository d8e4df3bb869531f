"""What the rules' fits share: a calibration run's inputs, and the ticks before a trial's fault."""

from __future__ import annotations

import numpy as np

from limbwatch.detect.features import TrialFeatures


def run_inputs(runs, inputs_of):
    """Per calibration run ``(features, scores, gate)``: ``(features, gate, inputs_of(grid, channel names))``; None
    when a run lacks the inputs (its channels)."""
    out = []
    for f, _, gate in runs:
        inp = inputs_of(f.grid, [c.name for c in f.grid.channels])
        if inp is None:
            return None
        out.append((f, gate, inp))
    return out



def before_fault(f: TrialFeatures) -> np.ndarray:
    """(T,) the ticks of a trial before its fault's first damaged tick (every tick of an intact trial): after
    a mid-run loss, ticks off the motion mask are not damaged, yet not intact either."""
    d = np.flatnonzero(f.damaged)
    out = np.ones(f.grid.n_ticks, dtype=bool)
    if d.size and f.condition is not None and not f.condition.is_intact:
        out[d[0]:] = False
    return out


__all__ = ["before_fault", "run_inputs"]
