"""The one contract every evidence source implements (issue 27; ``docs/diagnosis.md``, "The evidence arbiter").

A source turns one trial (batch) or one stream (tick by tick) into per-limb **evidence levels**: after each tick,
a (4,) array (array order LF, LB, RF, RB) in nats, a log-likelihood ratio "this limb is the faulty one" against
"intact", possibly off in scale (the arbiter's fitted weight rescales it; a source whose evidence does not help
on the calibration trials gets ~0 weight). The **increments** are the per-tick changes of that level (their
running sum is the level), so every source speaks the same units whatever its inner statistic (an EWMA-fed
classifier, a windowed Mahalanobis distance, a CUSUM over its own level).

The contract:

* ``fit(runs) -> self``: learn from calibration runs (:class:`Run`); learned state ends in ``_``;
* ``start(channels, rate_hz) -> state | None``: a fresh per-stream state for a layout (None: the layout lacks the
  source's inputs; the source then says nothing, zeros);
* ``step(state, values, present, codes, gate, z) -> (4,)``: one tick; ``values`` (rows, C) in the layout's
  channel order, rows per ``codes`` (the limbs' codes), ``gate`` the motion gate, ``z`` (4,) the normalised
  scores (NaN where unscored). Off the gate a level holds;
* ``levels(run) -> (T, 4)`` and ``increments(run) -> (T, 4)``: the same over a whole trial. The default is the
  tick loop itself (one code path for batch and stream); a source may override it with a vectorised path only
  where a test holds it equal to the loop;
* ``get_params() -> dict`` (its config), ``to_json() -> dict`` / ``from_json(d)``: state as JSON (no pickle).

Every constant is in the source's frozen config dataclass; windows and spans are in seconds and follow the data's
rate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from limbwatch.detect.features import TrialFeatures


@dataclass(frozen=True, eq=False)
class Run:
    """One calibration or judged trial as the sources see it: its features, the detector's scores (T, 4) at the
    gated ticks (NaN elsewhere), the motion gate (T,) and the normalised scores ``z`` (T, 4)."""

    features: TrialFeatures
    scores: np.ndarray
    gate: np.ndarray
    z: np.ndarray

    @property
    def rate_hz(self) -> float:
        r = self.features.grid.rate_hz
        return float(r) if np.isfinite(r) and r > 0 else 60.0

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.features.grid.channels)

    @property
    def codes(self) -> np.ndarray:
        return np.asarray([lb.code for lb in self.features.grid.limbs], dtype=np.int64)


class EvidenceSource:
    """The base of every source (see the module doc). Subclasses set ``name`` and ``config_class``."""

    name: str = ""
    config_class: type = object
    #: hard evidence (the controller's word) is not weighted by the arbiter: it has precedence
    hard: bool = False

    def __init__(self, config=None):
        self.config = config if config is not None else self.config_class()

    # ---------------------------------------------------------------- the contract
    def fit(self, runs: Sequence[Run]) -> EvidenceSource:
        raise NotImplementedError

    @property
    def fitted(self) -> bool:
        return getattr(self, "fitted_", False)

    def start(self, channels: Sequence[str], rate_hz: float):
        raise NotImplementedError

    def step(self, state, values: np.ndarray, present: np.ndarray, codes: np.ndarray, gate: bool,
             z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def levels(self, run: Run, gait=None) -> np.ndarray:
        """(T, 4) the level after each tick: the tick loop (:meth:`step`) over the trial; ``gait``: the gait the
        controller tells from the first tick (a source with ``set_gait`` judges it; None: not told)."""
        g = run.features.grid
        T = g.n_ticks
        out = np.zeros((T, 4))
        state = self.start(run.channels, run.rate_hz) if self.fitted else None
        if state is None:
            return out
        if gait is not None and hasattr(self, "set_gait"):
            self.set_gait(state, gait)
        codes = run.codes
        for k in range(T):
            out[k] = self.step(state, g.values[k], g.present[k], codes, bool(run.gate[k]), run.z[k])
        return out

    def increments(self, run: Run) -> np.ndarray:
        """(T, 4) the per-tick change of the level (nats; their running sum is :meth:`levels`)."""
        return np.diff(self.levels(run), axis=0, prepend=np.zeros((1, 4)))

    def get_params(self) -> dict:
        return dataclasses.asdict(self.config)

    def to_json(self) -> dict:
        return {"name": self.name, "config": _jsonable(self.get_params()), "fitted": self.fitted,
                "state": self._state_json() if self.fitted else None}

    @classmethod
    def from_json(cls, d: Mapping) -> EvidenceSource:
        if d.get("name") != cls.name:
            raise ValueError(f"not a {cls.name!r} source: {d.get('name')!r}")
        cfg = cls.config_class(**{k: tuple(v) if isinstance(v, list) else v for k, v in d["config"].items()})
        src = cls(cfg)
        if d.get("fitted"):
            src._load_state(d["state"])
            src.fitted_ = True
        return src

    def _state_json(self) -> dict:
        raise NotImplementedError

    def _load_state(self, d: Mapping) -> None:
        raise NotImplementedError


def _jsonable(d):
    if isinstance(d, dict):
        return {k: _jsonable(v) for k, v in d.items()}
    if isinstance(d, tuple | list):
        return [_jsonable(v) for v in d]
    return d


def limb_rows(values: np.ndarray, present: np.ndarray, codes: np.ndarray, idx: np.ndarray):
    """(4, len(idx)) the tick's values of the channels ``idx`` in array order and (4,) presence (False for a limb
    without a row)."""
    out = np.full((4, len(idx)), np.nan)
    pres = np.zeros(4, dtype=bool)
    for r, c in enumerate(codes):
        if present[r]:
            out[c] = values[r, idx]
            pres[c] = True
    return out, pres


__all__ = ["EvidenceSource", "Run", "limb_rows"]
