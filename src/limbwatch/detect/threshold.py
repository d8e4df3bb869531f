"""The study's threshold, ``mean + x * std`` of the training scores, and the rule that picks ``x``.

The rule (stated in ``docs/detector.md`` and in every report):

* **With fault labels** for a limb in the validation split: ``x`` is the *largest*
  value on the grid ``x_min, x_min + x_step, ..., x_max`` such that at least
  ``target_recall`` of that limb's validation fault samples score above the
  threshold. Catching faults comes first (the study: "it is more important that
  the anomalous data be correctly identified"); among the ``x`` that catch enough,
  the largest raises the fewest false alarms. If no ``x`` on the grid reaches the
  target, the target becomes the best recall the grid reaches minus ``fallback_slack``
  (the largest ``x`` within that of the best) and the choice says ``reached: false``.
* **Without fault labels** (the study's premise, or a limb with no fault trials in
  validation): ``x`` is the *smallest* value on the grid such that at most
  ``target_false_alarm_rate`` of the intact validation samples score above the
  threshold (the most sensitive threshold within the false-alarm budget). With no
  intact validation samples either, the training scores stand in.

A sample is anomalous when its score is strictly greater than the threshold.
The whole (x, TNR, TPR) curve on the validation split is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from limbwatch.configio import config_from_dict, config_to_dict
from limbwatch.errors import ModelError


@dataclass(frozen=True)
class ThresholdRule:
    target_recall: float = 0.99
    target_false_alarm_rate: float = 0.05
    x_min: float = 0.0
    x_max: float = 10.0
    x_step: float = 0.01
    use_fault_labels: bool = True
    fallback_slack: float = 0.01

    def __post_init__(self) -> None:
        if not 0.0 < self.target_recall <= 1.0:
            raise ValueError("target_recall must be in (0, 1]")
        if not 0.0 <= self.target_false_alarm_rate < 1.0:
            raise ValueError("target_false_alarm_rate must be in [0, 1)")
        if not 0.0 <= self.fallback_slack < 1.0:
            raise ValueError("fallback_slack must be in [0, 1)")
        if not (self.x_step > 0 and self.x_max >= self.x_min):
            raise ValueError("need x_step > 0 and x_max >= x_min")

    def x_grid(self) -> np.ndarray:
        n = int(np.floor((self.x_max - self.x_min) / self.x_step + 1e-9)) + 1
        return np.round(self.x_min + self.x_step * np.arange(n), 10)

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ThresholdRule:
        return _from_dict(cls, d, "threshold rule")


@dataclass(frozen=True)
class ThresholdChoice:
    """The threshold of one limb, how it was chosen, and the validation trade-off curve."""

    x: float
    threshold: float
    train_mean: float
    train_std: float
    rule: str  # "target_recall" | "target_false_alarm_rate" | "target_false_alarm_rate(train)"
    reached: bool
    n_val_intact: int
    n_val_fault: int
    curve_x: tuple[float, ...] = field(default=())
    curve_tnr: tuple[float | None, ...] = field(default=())
    curve_tpr: tuple[float | None, ...] = field(default=())

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ThresholdChoice:
        return _from_dict(cls, d, "threshold")


def _from_dict(cls: type, d: dict, where: str):
    """:func:`limbwatch.configio.config_from_dict`, a bad value as a ``ValueError`` (the bundle
    loader names the file)."""
    try:
        return config_from_dict(cls, d, where=where)
    except ModelError as exc:
        raise ValueError(str(exc)) from None


def share_above(scores: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """For each threshold, the share of ``scores`` strictly above it (NaN when there are no scores)."""
    s = np.sort(np.asarray(scores, dtype=np.float64))
    if s.size == 0:
        return np.full(np.shape(thresholds), np.nan)
    return (s.size - np.searchsorted(s, thresholds, side="right")) / s.size


def _nan_to_none(a: np.ndarray) -> tuple[float | None, ...]:
    return tuple(None if not np.isfinite(v) else float(v) for v in a)


def choose_threshold(train_scores: np.ndarray, val_intact: np.ndarray, val_fault: np.ndarray,
                     rule: ThresholdRule = ThresholdRule()) -> ThresholdChoice:
    """Pick ``x`` by :class:`ThresholdRule` and return the threshold ``mean + x * std`` of ``train_scores``."""
    train_scores = np.asarray(train_scores, dtype=np.float64)
    if train_scores.size == 0:
        raise ValueError("no training scores to set a threshold from")
    mu = float(train_scores.mean())
    sd = float(train_scores.std())
    xs = rule.x_grid()
    thr = mu + xs * sd
    tnr = 1.0 - share_above(val_intact, thr)
    tpr = share_above(val_fault, thr)
    val_fault = np.asarray(val_fault)
    val_intact = np.asarray(val_intact)
    if rule.use_fault_labels and val_fault.size:
        ok = np.flatnonzero(tpr >= rule.target_recall)
        reached = ok.size > 0
        if not reached:
            ok = np.flatnonzero(tpr >= np.nanmax(tpr) - rule.fallback_slack)
        i = int(ok[-1])
        name = "target_recall"
    else:
        ref = val_intact if val_intact.size else train_scores
        far = share_above(ref, thr)
        ok = np.flatnonzero(far <= rule.target_false_alarm_rate)
        reached = ok.size > 0
        i = int(ok[0]) if reached else xs.size - 1
        name = "target_false_alarm_rate" if val_intact.size else "target_false_alarm_rate(train)"
    return ThresholdChoice(
        x=float(xs[i]), threshold=float(thr[i]), train_mean=mu, train_std=sd, rule=name, reached=bool(reached),
        n_val_intact=int(val_intact.size), n_val_fault=int(val_fault.size),
        curve_x=tuple(float(v) for v in xs), curve_tnr=_nan_to_none(tnr), curve_tpr=_nan_to_none(tpr))
