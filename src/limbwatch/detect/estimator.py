"""The scikit-learn side of limbwatch's detectors: sample-level outlier estimators, one scaler,
one standardiser, and the per-tick protocol every limb detector implements.

**Sample-level estimators** (the study's limb autoencoder, the window scorers, the isolation
forest, winstats' Mahalanobis distance, the joint PCA / dense / convolutional autoencoders)
follow the scikit-learn estimator contract: settings are constructor parameters
(``get_params`` / ``set_params`` / :func:`sklearn.base.clone` work), ``fit(X, y=None)`` returns
``self``, learned state ends in ``_`` (``check_is_fitted`` works), and

* ``score_samples(X)``: higher = more normal (scikit-learn's convention);
* ``anomaly_score(X) = -score_samples(X)``: higher = more anomalous, what limbwatch's
  thresholds and reports use (the negation is exact, so it is the detector's score bit for bit);
* ``decision_function(X) = score_samples(X) - offset_`` and ``predict(X)`` (+1 inlier, -1 outlier),
  ``offset_`` being the ``contamination`` quantile of the training scores, or, inside a limb
  detector, minus that limb's threshold (so ``predict`` agrees with the detector's flags).

A limb detector (:class:`~limbwatch.detect.perlimb.PerLimbDetector`) turns any such
estimator — or a scikit-learn / PyOD one — into per-limb scores with thresholds.
"""

from __future__ import annotations

from numbers import Real
from typing import Protocol, runtime_checkable

import numpy as np
from sklearn.base import BaseEstimator, OutlierMixin, TransformerMixin
from sklearn.utils._param_validation import Interval
from sklearn.utils.validation import check_is_fitted, validate_data


@runtime_checkable
class StreamScorer(Protocol):
    """The per-tick protocol of every detector (``Detector.stream_scorer()``), what the streaming
    Diagnoser calls once per tick: the numbers ``score_trial`` gives for a whole trial, tick by tick.

    ``score(values (4, C), present (4,), gate) -> (4,)``: the tick's score per limb (array
    order, NaN where there is none); ``values`` are the tick's channels in the detector's
    ``channels_`` order, ``present`` whether each limb has a record, ``gate`` whether the robot
    is in motion. ``reset()`` forgets the past (a new trial).
    """

    def reset(self) -> None: ...

    def score(self, values: np.ndarray, present: np.ndarray, gate: bool) -> np.ndarray: ...


class OutlierScorer(OutlierMixin, BaseEstimator):
    """Base of limbwatch's sample-level estimators (see the module doc).

    A subclass sets its parameters in ``__init__`` (including ``contamination``) and implements
    ``_fit(X)`` (X validated, float64) and ``_anomaly(X) -> (n,)`` (higher = more anomalous,
    no validation: the detectors' fast path).
    """

    _parameter_constraints: dict = {"contamination": [Interval(Real, 0, 0.5, closed="right"), None]}

    def fit(self, X, y=None, **fit_params) -> OutlierScorer:
        self._validate_params()
        X = validate_data(self, X, dtype=np.float64, ensure_min_samples=2)
        self._fit(X, **fit_params)
        if self.contamination is not None:
            self.offset_ = float(np.percentile(-self._anomaly(X), 100.0 * self.contamination))
        return self

    def _fit(self, X: np.ndarray, **fit_params) -> None:
        raise NotImplementedError

    def _anomaly(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _checked(self, X) -> np.ndarray:
        check_is_fitted(self)
        return validate_data(self, X, dtype=np.float64, reset=False)

    def anomaly_score(self, X) -> np.ndarray:
        """(n,) float64, higher = more anomalous: ``-score_samples(X)``."""
        return np.asarray(self._anomaly(self._checked(X)), dtype=np.float64)

    def score_samples(self, X) -> np.ndarray:
        """(n,) float64, higher = more normal (scikit-learn's convention)."""
        return -self.anomaly_score(X)

    def decision_function(self, X) -> np.ndarray:
        """``score_samples(X) - offset_``: negative for outliers."""
        s = self.score_samples(X)
        if not hasattr(self, "offset_"):
            raise AttributeError(f"{type(self).__name__} has no offset_: fit it with a contamination, "
                                 "or use it inside a limb detector (which sets it from the threshold)")
        return s - self.offset_

    def predict(self, X) -> np.ndarray:
        """+1 inlier, -1 outlier (``decision_function(X) >= 0``)."""
        return np.where(self.decision_function(X) >= 0, 1, -1).astype(np.int64)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = False
        return tags


class MinMaxScaler(TransformerMixin, BaseEstimator):
    """limbwatch's one MinMax scaler: each feature to [0, 1] from its training min and max.

    ``transform(X) = (X - data_min_) * scale_`` (``centre_first``, the extra models') or
    ``X * scale_ + min_`` (scikit-learn's ``MinMaxScaler`` arithmetic, the study model's): the
    two forms round differently in the last bit, and each model keeps the one it was trained
    with so that its saved weights reproduce bit for bit. A feature whose range is not above
    ``min_range`` gets scale 1. The output is ``dtype`` (the networks are float32).
    """

    def __init__(self, centre_first: bool = True, min_range: float = 1e-12, dtype: str = "float32"):
        self.centre_first = centre_first
        self.min_range = min_range
        self.dtype = dtype

    def fit(self, X, y=None) -> MinMaxScaler:
        X = validate_data(self, X, dtype=np.float64, ensure_all_finite="allow-nan")
        return self._set(np.nanmin(X, axis=0), np.nanmax(X, axis=0))

    def _set(self, data_min: np.ndarray, data_max: np.ndarray) -> MinMaxScaler:
        """Set the learned state from a min and a max (a loaded model's)."""
        self.data_min_ = np.asarray(data_min, dtype=np.float64)
        self.data_max_ = np.asarray(data_max, dtype=np.float64)
        span = self.data_max_ - self.data_min_
        ok = span > self.min_range
        self.scale_ = np.where(ok, 1.0 / np.where(ok, span, 1.0), 1.0)
        self.min_ = 0.0 - self.data_min_ * self.scale_
        if not hasattr(self, "n_features_in_"):
            self.n_features_in_ = int(self.data_min_.shape[0])
        return self

    def _transform(self, X: np.ndarray) -> np.ndarray:
        """No validation (the detectors' fast path)."""
        x = np.asarray(X, dtype=np.float64)
        y = (x - self.data_min_) * self.scale_ if self.centre_first else x * self.scale_ + self.min_
        return y.astype(self.dtype, copy=False)

    def transform(self, X) -> np.ndarray:
        check_is_fitted(self)
        return self._transform(validate_data(self, X, dtype=np.float64, reset=False,
                                             ensure_all_finite="allow-nan"))

    # the names the extra models' code and bundles use
    @property
    def lo(self) -> np.ndarray:
        return self.data_min_

    @property
    def hi(self) -> np.ndarray:
        return self.data_max_

    def __call__(self, X) -> np.ndarray:
        return self._transform(X)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = True  # NaN passes through (ignored when fitting), as scikit-learn's
        tags.transformer_tags.preserves_dtype = ["float64"] if self.dtype == "float64" else []
        return tags


def principal_components(z: np.ndarray, variance_kept: float, max_components: int) -> tuple[np.ndarray, np.ndarray]:
    """limbwatch's one PCA fit: ``(components (k, D), singular values)`` of ``z`` (already centred), the
    fewest components whose share of the variance reaches ``variance_kept`` (at most ``max_components``),
    each signed so that its largest ``|loading|`` is positive (deterministic output)."""
    _, s, vt = np.linalg.svd(z, full_matrices=False)
    var = s ** 2
    frac = np.cumsum(var) / var.sum() if var.sum() > 0 else np.ones_like(var)
    k = int(min(np.searchsorted(frac, variance_kept - 1e-12) + 1, max_components, vt.shape[0]))
    comps = vt[:k]
    signs = np.sign(comps[np.arange(k), np.argmax(np.abs(comps), axis=1)])
    return comps * signs[:, None], s


def standardiser(x: np.ndarray, min_std: float) -> tuple[np.ndarray, np.ndarray]:
    """limbwatch's one standardiser: ``(mean, 1 / std)`` per feature of ``x``, scale 1 where the
    standard deviation is not above ``min_std``; ``z = (x - mean) * scale``."""
    mu = x.mean(axis=0)
    sd = x.std(axis=0)
    ok = sd > min_std
    return mu, np.where(ok, 1.0 / np.where(ok, sd, 1.0), 1.0)
