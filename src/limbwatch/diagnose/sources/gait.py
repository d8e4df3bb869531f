"""The controller's gait: hard evidence. A tripod without limb X means the controller has acted on X's loss.

It is not weighted by the arbiter (calibration trials carry no told gait to fit a weight on): it has an explicit
precedence (``docs/diagnosis.md``): while the controller runs a tripod without X, the verdict is X with
confidence ``told_confidence``; the learned sources stand still (their models know only the four-legged gait). A
stream of unknown gait is judged by the weighted sources alone. Its level is ``told_nats`` for X, 0 elsewhere.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.diagnose.sources.base import EvidenceSource


@dataclass(frozen=True)
class GaitConfig:
    told_nats: float = 50.0  # the level of the limb the controller acts on (beyond any weighted evidence)
    told_confidence: float = 1.0


class GaitSource(EvidenceSource):
    name = "gait"
    config_class = GaitConfig
    hard = True

    def fit(self, runs):
        self.fitted_ = True  # nothing to learn: the controller says what it does
        return self

    def start(self, channels, rate_hz):
        return {"stump": None, "level": np.zeros(4)}

    def set_gait(self, state, gait) -> None:
        stump = gait.missing_limb if gait is not None else None
        state["stump"] = stump
        state["level"] = np.zeros(4)
        if stump is not None:
            state["level"][stump.code] = self.config.told_nats

    def step(self, state, values, present, codes, gate, z):
        return state["level"]

    def _state_json(self) -> dict:
        return {}

    def _load_state(self, d: Mapping) -> None:
        pass


__all__ = ["GaitConfig", "GaitSource"]
