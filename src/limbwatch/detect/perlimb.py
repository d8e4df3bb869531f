"""Limb detectors made of one sample-level estimator per limb, and the per-tick scorer they share.

:class:`LimbDetector` is the one per-limb loop (training samples, fitting, ``score_trial``,
the stream scorer) of every detector with a model per limb (``paper``, ``iforest``,
``winstats``, ``window-*``); a subclass says what a limb's samples are (the limb's channels
at a tick, or its window features) and which estimator it gets.

:class:`PerLimbDetector` is that loop around ANY scikit-learn style estimator (limbwatch's,
scikit-learn's ``IsolationForest``, a PyOD detector, a ``Pipeline``): cloned per limb, fitted
on the limb's intact training samples, scored on its samples, thresholded like every detector::

    from pyod.models.iforest import IForest
    from sklearn.pipeline import make_pipeline
    from limbwatch.detect.estimator import MinMaxScaler
    det = PerLimbDetector(make_pipeline(MinMaxScaler(), IForest(random_state=0))).fit(train, val)
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial

import numpy as np
from sklearn.base import clone

from limbwatch.detect.base import Detector
from limbwatch.detect.features import STATE_INDEX, TrialFeatures, channel_indices
from limbwatch.detect.models._common import subsample
from limbwatch.detect.threshold import ThresholdRule
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER, Condition, Limb
from limbwatch.seeding import derive_seed

N_IDX = STATE_INDEX[Condition.N]


class PerLimbStream:
    """Per-tick scoring of a per-sample, per-limb model: ``fns[code](x (1, C)) -> (1,)``
    (a :class:`~limbwatch.detect.estimator.StreamScorer`)."""

    def __init__(self, fns: Mapping[int, object]):
        self.fns = dict(fns)

    def reset(self) -> None:
        pass

    def score(self, values: np.ndarray, present: np.ndarray, gate: bool) -> np.ndarray:
        out = np.full(len(ARRAY_ORDER), np.nan)
        if not gate:
            return out
        for c, fn in self.fns.items():
            if present[c]:
                out[c] = fn(values[c:c + 1])[0]
        return out


def anomaly_scores(estimator, X: np.ndarray, how: str = "auto") -> np.ndarray:
    """(n,) scores, higher = more anomalous, of any outlier estimator.

    ``how``: ``"anomaly_score"`` (limbwatch's estimators), ``"decision_function"`` (PyOD's
    convention: higher = more outlying), ``"-score_samples"`` / ``"-decision_function"``
    (scikit-learn's: higher = more normal, negated), or ``"auto"``: the first that applies in
    that order, a PyOD estimator (or a pipeline ending in one) taking ``decision_function``.
    """
    if how == "auto":
        final = estimator.steps[-1][1] if hasattr(estimator, "steps") else estimator
        if hasattr(final, "anomaly_score") and not hasattr(estimator, "steps"):
            how = "anomaly_score"
        elif type(final).__module__.startswith("pyod."):
            how = "decision_function"
        elif hasattr(estimator, "score_samples"):
            how = "-score_samples"
        else:
            how = "-decision_function"
    if how == "anomaly_score":
        fast = getattr(estimator, "_anomaly", None)
        s = fast(X) if fast is not None else estimator.anomaly_score(X)
    elif how == "decision_function":
        s = estimator.decision_function(X)
    elif how == "-score_samples":
        s = -np.asarray(estimator.score_samples(X))
    elif how == "-decision_function":
        s = -np.asarray(estimator.decision_function(X))
    else:
        raise ValueError(f"unknown score {how!r}")
    return np.asarray(s, dtype=np.float64)


class _Channels:
    """A trial's channel indices, looked up once and only when a limb has samples."""

    def __init__(self, f: TrialFeatures, channels):
        self.f, self.channels, self._idx = f, channels, None

    def idx(self) -> list[int]:
        if self._idx is None:
            self._idx = channel_indices(self.f.grid, self.channels, where=self.f.name)
        return self._idx


class LimbDetector(Detector):
    """The per-limb loop: one estimator per limb, fitted on that limb's intact training samples.

    Subclasses implement ``_limb_estimator(limb)`` and, when a limb's samples are not its
    channels at a tick, ``_trial_inputs`` / ``_limb_samples``. Fitted: ``estimators_`` (limb ->
    estimator, also as ``models_``).
    """

    #: the detector fits its limbs' estimators on validation samples too (early stopping)
    fit_uses_val = False
    #: how the estimators' scores are read (see :func:`anomaly_scores`)
    score_method = "anomaly_score"

    # ------------------------------------------------------------------ what a sample is
    def _trial_inputs(self, f: TrialFeatures, training: bool):
        """Per-trial inputs shared by its limbs (``None``: the trial has no sample)."""
        return _Channels(f, self.channels_)

    def _limb_samples(self, f: TrialFeatures, limb: Limb, inputs) -> tuple[np.ndarray, np.ndarray | None]:
        """(mask (T,), samples (mask.sum(), F)) of ``limb``: its in-motion records, its channels."""
        m = f.limb_mask(limb)
        if not m.any():
            return m, None
        return m, f.grid.values[m, f.grid.limb_index(limb)][:, inputs.idx()]

    def _pooled(self, feats, limbs) -> dict:
        """Per limb: its intact samples over ``feats`` in trial and tick order (``None``: it has none)."""
        xs: dict = {lb: [] for lb in limbs}
        for f in feats:
            inputs = self._trial_inputs(f, True)
            if inputs is None:
                continue
            for lb in limbs:
                m, x = self._limb_samples(f, lb, inputs)
                if x is not None:
                    xs[lb].append(x[f.state[m] == N_IDX])
        return {lb: (np.concatenate(v) if v else None) for lb, v in xs.items()}

    # ------------------------------------------------------------------ fitting
    def _limb_estimator(self, limb: Limb):
        raise NotImplementedError

    def _max_train_samples(self) -> tuple[int, int] | None:
        """(cap, seed): at most ``cap`` training samples per limb, chosen by ``subsample(n, cap, seed)``."""
        return None

    def _check_samples(self, limb: Limb, x: np.ndarray | None) -> np.ndarray:
        if x is None or len(x) < 2:
            raise ValueError(f"{self.name}: no intact training samples of {limb.name}")
        return x

    def _fit_estimators(self, estimators: dict, xs: dict, xvs: dict) -> None:
        from limbwatch.progress import bar

        for lb, est in bar(list(estimators.items()), desc=f"fitting {self.name}", unit="limb"):
            est.fit(xs[lb])

    def _fit(self, train: list[TrialFeatures], val: list[TrialFeatures]) -> None:
        cap = self._max_train_samples()
        pooled = self._pooled(train, self.limbs_)
        pooled_val = self._pooled(val, self.limbs_) if self.fit_uses_val and val else {}
        ests, xs, xvs = {}, {}, {}
        for lb in self.limbs_:
            x = self._check_samples(lb, pooled[lb])
            if cap is not None:
                x = x[subsample(len(x), *cap)]
            xs[lb] = x
            if self.fit_uses_val:
                xvs[lb] = None if not val else (pooled_val[lb] if pooled_val[lb] is not None
                                                else np.zeros((0, len(self.channels_))))
            ests[lb] = self._limb_estimator(lb)
        self._fit_estimators(ests, xs, xvs)
        self.estimators_ = ests

    def _after_thresholds(self) -> None:
        """Each limb's estimator's ``offset_`` becomes minus its threshold: its ``predict`` is the detector's flag."""
        for lb, est in self.estimators_.items():
            if hasattr(est, "_anomaly") and lb in self.thresholds_:
                est.offset_ = -float(self.thresholds_[lb].threshold)

    # ------------------------------------------------------------------ scoring
    @property
    def models_(self) -> dict:
        return self.estimators_

    def _anomaly(self, est, x: np.ndarray) -> np.ndarray:
        return anomaly_scores(est, x, self.score_method)

    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        f = features
        out = np.full((f.grid.n_ticks, len(ARRAY_ORDER)), np.nan)
        inputs = self._trial_inputs(f, False)
        if inputs is None:
            return out
        for lb, est in self.estimators_.items():
            m, x = self._limb_samples(f, lb, inputs)
            if x is not None:
                out[m, lb.code] = self._anomaly(est, x)
        return out

    def stream_scorer(self) -> PerLimbStream:
        return PerLimbStream({lb.code: partial(self._anomaly, est) for lb, est in self.estimators_.items()})


class PerLimbDetector(LimbDetector):
    """Any scikit-learn style outlier estimator as a limb detector (see the module doc).

    ``estimator`` is cloned per limb; ``score_with`` says how its scores are read
    (:func:`anomaly_scores`); ``max_train_samples`` caps each limb's training samples (chosen
    with ``random_state``); ``seed_per_limb`` gives each limb's clone ``random_state =
    derive_seed(random_state, limb.code)`` (every parameter named ``random_state``), else the
    clones keep the estimator's own. Benchmark and library use: it cannot be saved in a bundle
    (a foreign estimator's state has no pickle-free form).
    """

    name = "per-limb"
    config_class = type(None)

    def __init__(self, estimator=None, threshold_rule: ThresholdRule | None = None, *, score_with: str = "auto",
                 max_train_samples: int | None = None, random_state: int = 0, seed_per_limb: bool = False):
        self.estimator = estimator
        self.threshold_rule = threshold_rule
        self.score_with = score_with
        self.max_train_samples = max_train_samples
        self.random_state = random_state
        self.seed_per_limb = seed_per_limb

    @property
    def config(self):
        return None

    @property
    def score_method(self) -> str:  # type: ignore[override]
        return self.score_with

    @property
    def _rule(self) -> ThresholdRule:
        return self.threshold_rule if self.threshold_rule is not None else ThresholdRule()

    def _limb_estimator(self, limb: Limb):
        if self.estimator is None:
            raise ValueError("PerLimbDetector needs an estimator")
        est = clone(self.estimator)
        if self.seed_per_limb:
            seed = derive_seed(self.random_state, limb.code)
            est.set_params(**{k: seed for k in est.get_params(deep=True)
                              if k == "random_state" or k.endswith("__random_state")})
        return est

    def _max_train_samples(self) -> tuple[int, int] | None:
        return None if self.max_train_samples is None else (int(self.max_train_samples), int(self.random_state))

    def _state(self):
        raise ModelError("a PerLimbDetector cannot be saved in a bundle (no pickle-free form of its estimator)")

    def _load_state(self, meta, arrays):
        raise ModelError("a PerLimbDetector cannot be loaded from a bundle")
