"""The joint signature as a source (:mod:`limbwatch.diagnose.joint_signature`): a limb whose knee carries no
load or one of whose joints does not move, against the other limbs; its level is ``log1p(S / h)``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.diagnose.joint_signature import JointSignatureTest, joint_inputs, joint_signature_index, \
    joint_step, joint_trial_inputs
from limbwatch.diagnose.sources._rules import before_fault, ratio_level_into
from limbwatch.diagnose.sources.base import EvidenceSource


@dataclass(frozen=True)
class JointSignatureConfig:
    window_s: float = 0.25
    quantile: float = 0.1
    factor: float = 0.5
    hold_s: float = 0.1
    margin: float = 1.5
    clip_nats: float = 8.0


class JointSignatureSource(EvidenceSource):
    name = "joint_signature"
    config_class = JointSignatureConfig

    def fit(self, runs):
        self.fitted_ = False
        rows = []
        for r in runs:
            g = r.features.grid
            inp = joint_trial_inputs(g.values, g.present, g.limbs, r.channels)
            if inp is None:
                return self
            rows.append((inp[0], r.gate, before_fault(r.features), r.rate_hz))
        if not rows:
            return self
        c = self.config
        judged = np.array([any(np.isfinite(r.z[:, j]).any() for r in runs) for j in range(4)])
        self.test_ = JointSignatureTest(window_s=c.window_s, quantile=c.quantile, factor=c.factor, hold_s=c.hold_s,
                                        margin=c.margin).fit(rows, judged)
        self.judged_ = judged
        self.fitted_ = self.test_.levels_ is not None
        return self

    def start(self, channels, rate_hz):
        idx = joint_signature_index(channels) if self.fitted else None
        if idx is None:
            return None
        return (self.test_.state(), idx, np.zeros(4))

    def step(self, state, values, present, codes, gate, z):
        st, idx, level = state
        joint_inputs(values, present, codes, idx, st.vals, st.pres)
        t = self.test_
        # the test's compiled step (JointSignatureTest.step without its verdict, which the arbiter does not read)
        st.rpos, st.count, _ = joint_step(st.vals, st.ring, st.rpos, st.count, self.judged_, gate, t._log_level,
                                          t.clip, st.S, st.E)
        ratio_level_into(st.S, t.levels_.h, float(self.config.clip_nats), level)
        return level

    def _state_json(self) -> dict:
        return {"test": self.test_.to_state(), "judged": self.judged_.tolist()}

    def _load_state(self, d: Mapping) -> None:
        self.test_ = JointSignatureTest.from_state(d["test"])
        self.judged_ = np.asarray(d["judged"], bool)


__all__ = ["JointSignatureConfig", "JointSignatureSource"]
