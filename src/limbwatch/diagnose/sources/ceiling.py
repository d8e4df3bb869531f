"""The current ceiling as a source (:mod:`limbwatch.diagnose.ceiling`): a motor whose current sits at a plateau
or below its mirror's; its level is ``log`` of the limb's largest ratio to its level (0 at the level, NaN before
``min_motion_s`` of motion -> 0), clipped to ``+-clip_nats``. The arbiter weighs it against the other sources:
the ceiling names a lost leg's diagonal partner (it is unloaded too), and the arbiter's partner weight can learn
that from the calibration trials."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.diagnose.ceiling import CeilingTest, ceiling_inputs, ceiling_trial_inputs, current_channels
from limbwatch.diagnose.sources._rules import before_fault
from limbwatch.diagnose.sources.base import EvidenceSource


@dataclass(frozen=True)
class CeilingConfig:
    min_motion_s: float = 10.0
    margin: float = 1.1
    half_life_s: float | None = 3.0
    every_s: float = 0.5
    clip_nats: float = 4.0


class CeilingSource(EvidenceSource):
    name = "ceiling"
    config_class = CeilingConfig

    def fit(self, runs):
        self.fitted_ = False
        want = current_channels(runs[0].channels) if runs else ()
        if not want:
            return self
        rows = []
        for r in runs:
            g = r.features.grid
            inp = ceiling_trial_inputs(g.values, g.present, g.limbs, r.channels, want)
            if inp is None:
                return self
            rows.append((*inp, r.gate, before_fault(r.features), r.rate_hz))
        c = self.config
        judged = np.array([any(np.isfinite(r.z[:, j]).any() for r in runs) for j in range(4)])
        self.test_ = CeilingTest(min_motion_s=c.min_motion_s, margin=c.margin, half_life_s=c.half_life_s,
                                 every_s=c.every_s).fit(rows, judged, want)
        self.judged_ = judged
        self.fitted_ = self.test_.levels_ is not None
        return self

    def start(self, channels, rate_hz):
        if not self.fitted or not set(self.test_.levels_.channels) <= set(channels):
            return None
        idx = np.asarray([list(channels).index(c) for c in self.test_.levels_.channels], dtype=np.int64)
        return (self.test_.state(), idx, np.zeros(4))

    def step(self, state, values, present, codes, gate, z):
        st, idx, level = state
        ceiling_inputs(np.asarray(values, float), np.asarray(present, bool), codes, idx, st.cur, st.pres)
        self.test_.step(st, self.judged_, gate)
        with np.errstate(divide="ignore", invalid="ignore"):
            lv = np.log(np.where(np.isfinite(st.E) & (st.E > 0), st.E, 1.0))
        c = self.config.clip_nats
        level[:] = np.clip(lv, -c, c)
        return level

    def _state_json(self) -> dict:
        return {"test": self.test_.to_state(), "judged": self.judged_.tolist()}

    def _load_state(self, d: Mapping) -> None:
        self.test_ = CeilingTest.from_state(d["test"])
        self.judged_ = np.asarray(d["judged"], bool)


__all__ = ["CeilingConfig", "CeilingSource"]
