"""The fault-kind stage as a source (:mod:`limbwatch.diagnose.kind`): it labels the kind of the named limb's
fault (lost, lower, locked, weak, or the set the logs cannot tell apart), never the limb: its limb levels are 0
and the arbiter does not weigh it; :meth:`KindSource.predict` is read once a limb is named."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.diagnose.kind import FaultKindClassifier
from limbwatch.diagnose.sources.base import EvidenceSource
from limbwatch.limbs import FaultKind


@dataclass(frozen=True)
class KindConfig:
    seed: int = 0


class KindSource(EvidenceSource):
    name = "kind"
    config_class = KindConfig
    labels_kind = True

    def fit(self, runs):
        try:
            self.clf_ = FaultKindClassifier(seed=self.config.seed).fit([r.features for r in runs])
        except ValueError:
            self.clf_ = FaultKindClassifier.only(FaultKind.LOST)
        self.fitted_ = True
        return self

    def start(self, channels, rate_hz):
        return np.zeros(4)

    def step(self, state, values, present, codes, gate, z):
        return state

    def predict(self, features, limb, since_tick: int):
        return self.clf_.predict(features, limb, since_tick)

    def _state_json(self) -> dict:
        return self.clf_.to_state()

    def _load_state(self, d: Mapping) -> None:
        self.clf_ = FaultKindClassifier.from_state(d, where="diagnoser.json")


__all__ = ["KindConfig", "KindSource"]
