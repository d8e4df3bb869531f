"""The evidence classifier: classes N and each lost limb, from the evidence feature vector.

A multinomial logistic regression (``linear``) or one hidden ReLU layer (``mlp``), fitted
on standardised features with balanced (or given) sample weights on at most
``max_ticks`` ticks (a seeded subsample). Its fitted state is its own (``classes_``,
``feat_mean_``, ``feat_scale_``, ``hidden_``, ``coef_``, ``intercept_``); out-of-fold
calibration fits fresh classifiers. Per feature row it gives the logits, the
log-likelihood ratio ``log P(some limb lost) - log P(N)`` and the isolation posterior
(softmax of the lost-limb logits).
"""

from __future__ import annotations

import numpy as np

from limbwatch.limbs import Limb
from limbwatch.verdict import Verdict


def logsumexp(x: np.ndarray, axis=-1) -> np.ndarray:
    m = np.max(x, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return (m + np.log(np.sum(np.exp(x - m), axis=axis, keepdims=True))).squeeze(axis)


class EvidenceClassifier:
    """``kind`` "linear" or "mlp"; the settings of :class:`~limbwatch.diagnose.config.DiagnoserConfig`."""

    def __init__(self, kind: str = "linear", *, c: float = 1.0, mlp_hidden: int = 16, mlp_alpha: float = 1e-3,
                 mlp_epochs: int = 60, max_ticks: int = 40_000, seed: int = 0):
        if kind not in ("linear", "mlp"):
            raise ValueError("kind must be 'linear' or 'mlp'")
        self.kind = kind
        self.c = c
        self.mlp_hidden = mlp_hidden
        self.mlp_alpha = mlp_alpha
        self.mlp_epochs = mlp_epochs
        self.max_ticks = max_ticks
        self.seed = seed

    @classmethod
    def from_config(cls, config, kind: str) -> EvidenceClassifier:
        return cls(kind, c=config.classifier_c, mlp_hidden=config.mlp_hidden, mlp_alpha=config.mlp_alpha,
                   mlp_epochs=config.mlp_epochs, max_ticks=config.max_classifier_ticks, seed=config.seed)

    # ------------------------------------------------------------------ fit
    def fit(self, X: np.ndarray, y: np.ndarray, weights: np.ndarray | None = None) -> EvidenceClassifier:
        """``y``: 0 for N, 1 + limb code for a lost limb; ``weights`` None: balanced classes."""
        from threadpoolctl import threadpool_limits

        idx = np.sort(np.random.default_rng(self.seed).permutation(len(y))[:self.max_ticks])
        Xs, ys = X[idx], y[idx]
        if weights is None:
            vals, counts = np.unique(ys, return_counts=True)
            cw = {int(v): len(ys) / (len(vals) * c) for v, c in zip(vals, counts, strict=True)}
            ws = np.array([cw[int(v)] for v in ys])
        else:
            ws = weights[idx] * (len(idx) / max(weights[idx].sum(), 1e-12))
        self.feat_mean_ = Xs.mean(axis=0)
        sd = Xs.std(axis=0)
        self.feat_scale_ = np.where(sd > 1e-9, 1.0 / np.where(sd > 1e-9, sd, 1.0), 0.0)
        xs = (Xs - self.feat_mean_) * self.feat_scale_
        self.hidden_ = None
        with threadpool_limits(1):  # tiny problem: BLAS threads only contend
            classes, out_w, out_b = self._fit_mlp(xs, ys, ws) if self.kind == "mlp" else self._fit_linear(xs, ys, ws)
        if len(classes) == 2:
            coef = np.vstack([np.zeros(out_w.shape[1]), out_w[0]])
            inter = np.array([0.0, float(out_b[0])])
        else:
            coef, inter = out_w, out_b
        self.classes_ = [Verdict.N if c == 0 else Verdict.of(Limb.from_code(c - 1)) for c in classes]
        self.coef_, self.intercept_ = coef, inter
        self._derive()
        return self

    def _fit_linear(self, xs, ys, ws):
        from sklearn.linear_model import LogisticRegression

        clf = LogisticRegression(C=self.c, max_iter=500)
        clf.fit(xs, ys, sample_weight=ws)
        return [int(c) for c in clf.classes_], np.asarray(clf.coef_, float), np.asarray(clf.intercept_, float)

    def _fit_mlp(self, xs, ys, ws):
        import warnings

        from sklearn.exceptions import ConvergenceWarning
        from sklearn.neural_network import MLPClassifier

        clf = MLPClassifier(hidden_layer_sizes=(self.mlp_hidden,), alpha=self.mlp_alpha, max_iter=self.mlp_epochs,
                            batch_size=256, random_state=self.seed, tol=1e-4, n_iter_no_change=8)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            clf.fit(xs, ys, sample_weight=ws)
        self.hidden_ = (np.asarray(clf.coefs_[0], float).T.copy(), np.asarray(clf.intercepts_[0], float))
        return ([int(c) for c in clf.classes_], np.asarray(clf.coefs_[1], float).T,
                np.asarray(clf.intercepts_[1], float))

    @classmethod
    def from_state(cls, classes: list[Verdict], coef: np.ndarray, intercept: np.ndarray, feat_mean: np.ndarray,
                   feat_scale: np.ndarray, hidden: tuple[np.ndarray, np.ndarray] | None) -> EvidenceClassifier:
        """A fitted classifier from saved arrays (``hidden`` None: linear)."""
        clf = cls("linear" if hidden is None else "mlp")
        clf.classes_, clf.coef_, clf.intercept_ = list(classes), coef, intercept
        clf.feat_mean_, clf.feat_scale_, clf.hidden_ = feat_mean, feat_scale, hidden
        clf._derive()
        return clf

    def _derive(self) -> None:
        """The rows of the lost-limb classes and of N, and the compiled step's contiguous constants."""
        self.fault_rows = np.array([i for i, v in enumerate(self.classes_) if v is not Verdict.N], dtype=int)
        self.n_row = next((i for i, v in enumerate(self.classes_) if v is Verdict.N), None)
        self.fault_codes = np.array([self.classes_[i].limb.code for i in self.fault_rows], dtype=int)
        nf = len(self.feat_mean_)
        if self.hidden_ is not None:
            hw = np.ascontiguousarray(self.hidden_[0], dtype=np.float64)
            hb = np.ascontiguousarray(self.hidden_[1], dtype=np.float64)
        else:
            hw, hb = np.zeros((0, nf)), np.zeros(0)
        coef = np.ascontiguousarray(self.coef_, dtype=np.float64)
        #: the compiled step's arguments: feat_mean, feat_scale, hidden_w, hidden_b, coef, intercept,
        #: fault_rows, n_row, fault_codes (see :func:`limbwatch.diagnose._kernels.learned_step`)
        self.kernel_args = (np.ascontiguousarray(self.feat_mean_, dtype=np.float64),
                            np.ascontiguousarray(self.feat_scale_, dtype=np.float64), hw, hb, coef,
                            np.ascontiguousarray(self.intercept_, dtype=np.float64),
                            np.ascontiguousarray(self.fault_rows, dtype=np.int64), self.n_row,
                            np.ascontiguousarray(self.fault_codes, dtype=np.int64))
        self.work = np.zeros(nf + hw.shape[0] + coef.shape[0])  # the compiled step's scratch

    # ------------------------------------------------------------------ use
    def logits(self, feats: np.ndarray) -> np.ndarray:
        """Class logits for feature rows (..., n_features)."""
        x = (feats - self.feat_mean_) * self.feat_scale_
        if self.hidden_ is not None:
            x = np.maximum(x @ self.hidden_[0].T + self.hidden_[1], 0.0)
        return x @ self.coef_.T + self.intercept_

    def llr(self, feats: np.ndarray, clip: float) -> np.ndarray:
        """Per feature row: log P(some limb lost) - log P(N), clipped to +-clip."""
        lg = self.logits(feats)
        llr = logsumexp(lg[..., self.fault_rows]) - lg[..., self.n_row]
        return np.clip(llr, -clip, clip)

    def isolated_limbs(self, feats: np.ndarray) -> np.ndarray:
        """Per feature row the code of the most likely lost limb."""
        fl = self.logits(feats)[:, self.fault_rows]
        return self.fault_codes[np.argmax(fl, axis=1)]


__all__ = ["EvidenceClassifier", "logsumexp"]
