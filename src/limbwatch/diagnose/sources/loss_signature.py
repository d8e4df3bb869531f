"""The loss signature as a source (:mod:`limbwatch.diagnose.signature`): a limb unloaded and extended beyond
the others, a CUSUM per limb against levels fitted per gait; its level is ``log1p(S / h)`` of the running gait
(0 while no gait is told: the signature judges only a told gait, so on calibration trials without one it
carries no weight)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.diagnose.kind import trial_kind
from limbwatch.diagnose.signature import SignatureTest, gait_key, signature_index, signature_inputs, \
    trial_inputs, tripod_condition
from limbwatch.diagnose.sources._rules import before_fault, ratio_level_into
from limbwatch.diagnose.sources.base import EvidenceSource


@dataclass(frozen=True)
class LossSignatureConfig:
    window_s: float = 3 / 60  # the RMS current window (60 Hz's 3 ticks)
    k: float = 1.0  # CUSUM reference, in units of the terms' intact percentiles
    load_quantile: float = 99.9
    extension_quantile: float = 99.99
    margin: float = 1.5
    current_a: float = 10.0
    clip_nats: float = 8.0


class LossSignatureSource(EvidenceSource):
    name = "loss_signature"
    config_class = LossSignatureConfig

    def fit(self, runs):
        self.fitted_ = False
        rows = []
        for r in runs:
            g = r.features.grid
            inp = trial_inputs(g.values, g.present, g.limbs, r.channels)
            if inp is None:
                return self
            rows.append((*inp, r.gate, before_fault(r.features), tripod_condition(r.features, trial_kind(r.features))))
        if not rows:
            return self
        c = self.config
        self.test_ = SignatureTest(window_ticks=max(1, int(round(c.window_s * runs[0].rate_hz))), k=c.k,
                                   load_quantile=c.load_quantile, extension_quantile=c.extension_quantile,
                                   margin=c.margin, current_a=c.current_a).fit(rows)
        self.fitted_ = bool(self.test_.levels_)
        return self

    def start(self, channels, rate_hz):
        idx = signature_index(channels) if self.fitted else None
        if idx is None:
            return None
        st = self.test_.state()
        st.gait = None  # not told: the signature judges nothing
        return (st, idx, np.zeros(4), np.ones(4, dtype=bool))

    def set_gait(self, state, gait) -> None:
        st = state[0]
        key = gait_key(gait)
        if st.gait != key:
            st.gait = key
            st.rearm()
            st.S[:] = 0.0
        j = state[3]
        j[:] = True
        stump = gait.missing_limb if gait is not None else None
        if stump is not None:
            j[stump.code] = False

    def step(self, state, values, present, codes, gate, z):
        st, (ix, ia, ib), level, judged = state
        signature_inputs(np.asarray(values, float), np.asarray(present, bool), codes, ix, ia, ib, st.x, st.cur2,
                         st.pres)
        self.test_.step(st, st.x, st.cur2, st.pres, judged, gate)
        lv = self.test_.levels_.get(st.gait) if st.gait is not None else None
        if lv is None:
            level[:] = 0.0
        else:
            ratio_level_into(st.S, lv.h, float(self.config.clip_nats), level)
        return level

    def _state_json(self) -> dict:
        return self.test_.to_state()

    def _load_state(self, d: Mapping) -> None:
        self.test_ = SignatureTest.from_state(d)


__all__ = ["LossSignatureConfig", "LossSignatureSource"]
