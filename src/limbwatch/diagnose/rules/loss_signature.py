"""Rule 8, the loss signature when the gait is told (:mod:`limbwatch.diagnose.signature`): its fit on the
calibration runs and its tick, which fires the lock (:mod:`.lock`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbwatch.diagnose.kind import trial_kind
from limbwatch.diagnose.rules._runs import before_fault, run_inputs
from limbwatch.diagnose.signature import QUAD, SignatureTest, trial_inputs, tripod_condition
from limbwatch.verdict import Gait


@dataclass(frozen=True)
class LossSignatureConfig:
    """The loss signature's settings: ``DiagnoserConfig.signature_<name>`` (``on``: ``signature``)."""

    on: bool
    window_s: float  # the RMS current window, in ticks at the calibration data's rate
    k: float  # the CUSUM's reference, in units of the terms' intact percentiles
    load_quantile: float  # the load deficit is scaled by this percentile (%) of its intact values
    extension_quantile: float  # the extension excess, by this one
    margin: float  # h = margin x the largest intact CUSUM ...
    h_min: float  # ... at least this
    current_a: float  # the load deficit's offset (A)
    clip: float  # one tick's term is clipped to this


class LossSignatureRule:
    """The loss signature's part of the Diagnoser (``signature_``)."""

    def _fit_signature(self, runs) -> SignatureTest | None:
        """The loss signature's levels per gait from the calibration trials (None: a trial lacks its channels)."""
        cfg = self.config
        got = run_inputs(runs, lambda g, names: trial_inputs(g.values, g.present, g.limbs, names))
        if got is None:
            return None
        rows = [(*inp, gate, before_fault(f), tripod_condition(f, trial_kind(f))) for f, gate, inp in got]
        c = cfg.settings(cfg.part(LossSignatureConfig, "signature_"))
        c["window_ticks"] = cfg.ticks(self._fit_rate(runs)).signature_window
        del c["window_s"]
        test = SignatureTest(**c).fit(rows)
        return test if test.levels_ else None


    def _judged_of(self, key: str) -> np.ndarray:
        """(4,) the limbs the signature judges in a gait: the active ones but a tripod's stump."""
        j = self._judged.get(key)
        if j is None:
            j = self.normaliser_.active_.copy()
            stump = Gait(key).missing_limb if key is not None and key != QUAD else None
            if stump is not None:
                j[stump.code] = False
            self._judged[key] = j
        return j

    def _signature(self, gate: bool) -> None:
        """One tick of the loss signature (inputs already in ``sig``); when it first fires in the running
        gait, the alarm is up and the limb it names is locked in."""
        st = self._state
        sg = st.sig
        self._fire(sg, self.signature_.step(sg, sg.x, sg.cur2, sg.pres, self._judged_of(sg.gait), gate))



__all__ = ["LossSignatureConfig", "LossSignatureRule"]
