"""Which kind of fault a limb has, once the verdict has named the limb: :class:`FaultKindClassifier`.

The verdict (the Diagnoser) says *which* limb is faulty; this stage says *what* is wrong with it
(:class:`~limbwatch.limbs.FaultKind`: ``lost``, ``lower``, ``locked``, ``weak``), from the raw channels
of that limb over the in-motion ticks since the alarm (or the whole trial). ``docs/diagnosis.md``
("The fault kind") gives the why.

**Features (physics, per channel of the named limb).** Each channel ``c`` (a joint's position,
velocity, effort and current on the A1; extension, its velocity and the two hip currents on the
Minitaur) is compared with its intact statistics, learned per limb from the intact in-motion ticks
of the training trials: the mean shift ``(mean - mu0) / sd0`` (a weak motor lets the leg sag; a lost
leg swings to another posture), the log spread ratio ``log(sd / sd0)`` (a locked joint's velocity
spread collapses to the sensor noise; a lost or lower leg's efforts lose the stance load), and the
log ratio of the 98th percentile of ``|x|`` (a weak motor's current is clipped at a lower level
while its spread may stay). Each is given twice: against the limb's own intact statistics, and
relative to the median of the other limbs over the same ticks (the gait, speed and terrain move
every limb; a fault moves one). Per unit (``rad/s``, ``A``, ...) the smallest and the largest
relative spread and percentile ratio over the limb's channels follow, so a locked joint is seen
whichever of its joints seized.

**Classifier.** A multinomial logistic regression (balanced classes, standardised features) on one
feature vector per labelled fault trial (the ticks where the fault was active), the kind from the
trial's manifest ``fault`` column (a fault trial without one is ``lost``: the Minitaur's older
data). With one kind in the data there is nothing to learn: every fault is that kind.

**Separability, measured.** Out of fold (``folds`` stratified folds of trials, seeded), each fault
trial is judged by a classifier fitted without it. When the classifier picks kind ``k``, the stage
reports ``k`` together with the kinds ``k`` was confused with out of fold, most frequent first, until
at most ``max_confusion`` of the out-of-fold trials judged ``k`` lie outside the reported set (the
kinds ``k`` is *not* told apart from, measured as "when it says ``k``, what was it?"), e.g.
``lost|lower``; a kind never picked out of fold reports every kind. Within a kind the mid-run
trials weigh as much together as the whole-trial ones (``balance_midrun``: they are few, and after
a mid-run loss the robot may fall, which looks different). A kind whose
posterior is at least ``set_posterior`` joins the reported set too (with its own set). So the stage
says "one of these" rather than name a kind the out-of-fold trials show it confuses. Deterministic:
the same trials and settings give the same state.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.errors import DatasetError, ModelError
from limbwatch.limbs import ARRAY_ORDER, Condition, FaultKind, Limb

KIND_ORDER: tuple[FaultKind, ...] = tuple(FaultKind)
_N_IDX = STATE_INDEX[Condition.N]
_EPS_REL = 1e-3  # floors of the ratios: this share of the intact statistic (plus 1e-9)


def fault_text(kinds: Sequence[FaultKind] | None) -> str | None:
    """``"lost"``, ``"lost|lower"`` (kinds in :class:`FaultKind` order), or None."""
    if not kinds:
        return None
    return "|".join(k.value for k in sort_kinds(kinds))


def parse_fault(text: str | None) -> tuple[FaultKind, ...] | None:
    """The inverse of :func:`fault_text`."""
    if text is None or not str(text).strip():
        return None
    return sort_kinds(FaultKind.parse(t) for t in str(text).split("|"))


def sort_kinds(kinds) -> tuple[FaultKind, ...]:
    s = set(kinds)
    return tuple(k for k in KIND_ORDER if k in s)


def trial_kind(features: TrialFeatures) -> FaultKind | None:
    """The labelled kind of a fault trial: its manifest's ``fault`` (``lost`` when the column is absent or
    empty); None for an intact or unlabelled trial. A ``fault`` that is no kind is a
    :class:`~limbwatch.errors.DatasetError` naming the manifest and its row."""
    c = features.condition
    if c is None or c.is_intact:
        return None
    info = features.info
    meta = info.meta if info is not None else {}
    text = (meta.get("fault") or "").strip()
    if not text:
        return FaultKind.LOST
    try:
        return FaultKind.parse(text)
    except ValueError as exc:
        row = f"its manifest.csv row {info.row}: " if info is not None and info.row is not None else ""
        raise DatasetError(f"{row}fault: {exc}", path=info.path if info is not None else None) from None


def _unit_groups(units: Sequence[str]) -> list[np.ndarray]:
    """The channel indices sharing a unit, in first-seen order."""
    seen: dict[str, list[int]] = {}
    for i, u in enumerate(units):
        seen.setdefault(u, []).append(i)
    return [np.asarray(v, dtype=np.int64) for v in seen.values()]


class FaultKindClassifier:
    """The fault kind of a named limb from its channels (see the module doc).

    ``fit(trials)`` learns, from labelled trials (intact and faulty; the kinds from their ``fault``
    meta): ``channels_``/``units_`` (the channels used, by name), ``intact_`` (per limb and channel the
    intact mean, spread and 98th percentile of ``|x|``), ``kinds_`` (the kinds seen, in
    :class:`FaultKind` order), the classifier (``coef_``, ``intercept_``, ``feat_mean_``,
    ``feat_scale_``; None with fewer than two kinds), the out-of-fold ``oof_confusion_`` (rows true
    kind, columns judged kind, counts of trials) and ``sets_`` (per judged kind, the kinds reported then).
    ``predict(features, limb, start_tick)`` gives the kind, or the set of kinds, as a tuple.
    """

    def __init__(self, *, c: float = 1.0, folds: int = 4, max_confusion: float = 0.05, set_posterior: float = 0.3,
                 clip: float = 8.0, min_ticks: int = 20, balance_midrun: bool = True, seed: int = 0):
        self.c = c
        self.folds = folds
        self.max_confusion = max_confusion
        self.set_posterior = set_posterior
        self.clip = clip
        self.min_ticks = min_ticks
        self.balance_midrun = balance_midrun
        self.seed = seed

    def get_params(self, deep: bool = True) -> dict:
        return {k: getattr(self, k) for k in ("c", "folds", "max_confusion", "set_posterior", "clip", "min_ticks",
                                              "balance_midrun", "seed")}

    # ------------------------------------------------------------------ features
    def _stats(self, x: np.ndarray) -> np.ndarray:
        """(3, C): mean, std and the 98th percentile of |x| of samples (n, C)."""
        return np.stack([x.mean(axis=0), x.std(axis=0), np.quantile(np.abs(x), 0.98, axis=0)])

    def _ticks(self, features: TrialFeatures, start_tick: int = 0, mask: np.ndarray | None = None) -> np.ndarray:
        """The in-motion ticks from ``start_tick`` (in ``mask``); too few: every tick from there (in ``mask``)."""
        since = np.zeros(features.grid.n_ticks, dtype=bool)
        since[max(int(start_tick), 0):] = True
        if mask is not None:
            since &= mask
        m = since & features.motion
        return m if m.sum() >= self.min_ticks else since

    def _channel_idx(self, features: TrialFeatures) -> np.ndarray:
        have = [ch.name for ch in features.grid.channels]
        try:
            return np.asarray([have.index(n) for n in self.channels_], dtype=np.int64)
        except ValueError:
            raise ModelError(f"the fault-kind stage needs the channels {list(self.channels_)}; the data has "
                             f"{have}") from None

    def _limb_stats(self, features: TrialFeatures, ticks: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(4, 3, C) per limb (array order) the statistics over ``ticks`` where it has records (NaN: none)."""
        g = features.grid
        return self._array_stats(g.values[:, :, idx], g.present, [lb.code for lb in g.limbs], ticks)

    def _array_stats(self, values: np.ndarray, present: np.ndarray, codes, ticks: np.ndarray) -> np.ndarray:
        """:meth:`_limb_stats` of arrays: ``values`` (T, L, C) in the stage's channel order, ``present``
        (T, L), ``codes`` the array-order code of each row."""
        out = np.full((4, 3, values.shape[2]), np.nan)
        for j, code in enumerate(codes):
            m = ticks & present[:, j]
            if m.sum() < 2:
                continue
            x = values[m, j, :]
            x = x[np.isfinite(x).all(axis=1)]
            if len(x) >= 2:
                out[code] = self._stats(x)
        return out

    def _vector(self, st: np.ndarray, limb: Limb) -> np.ndarray:
        """The feature vector of ``limb`` from every limb's statistics ``st`` (4, 3, C)."""
        i0 = self.intact_  # (4, 3, C)
        sd0, q0 = i0[:, 1], i0[:, 2]
        e_sd, e_q = _EPS_REL * sd0 + 1e-9, _EPS_REL * q0 + 1e-9
        shift = (st[:, 0] - i0[:, 0]) / (sd0 + 1e-9)
        spread = np.log((st[:, 1] + e_sd) / (sd0 + e_sd))
        peak = np.log((st[:, 2] + e_q) / (q0 + e_q))
        a = limb.code
        others = [lb.code for lb in ARRAY_ORDER if lb.code != a and np.isfinite(st[lb.code]).all()]

        def rel(v):
            return v[a] - (np.median(v[others], axis=0) if others else 0.0)

        own = [shift[a], spread[a], peak[a]]
        relative = [rel(shift), rel(spread), rel(peak)]
        summary = []
        for grp in self.groups_by_unit_:
            for v in (relative[1], relative[2]):
                summary += [v[grp].min(), v[grp].max()]
        f = np.concatenate([*own, *relative, np.asarray(summary)])
        f = np.where(np.isfinite(f), f, 0.0)
        return np.clip(f, -self.clip, self.clip)

    def features(self, features: TrialFeatures, limb: Limb, start_tick: int = 0,
                 mask: np.ndarray | None = None) -> np.ndarray:
        """The feature vector of ``limb`` over the in-motion ticks from ``start_tick`` (and in ``mask``)."""
        self._check()
        idx = self._channel_idx(features)
        ticks = self._ticks(features, start_tick, mask)
        return self._vector(self._limb_stats(features, ticks, idx), limb)

    # ------------------------------------------------------------------ fit
    def fit(self, trials: Sequence[TrialFeatures]) -> FaultKindClassifier:
        """Learn from labelled trials (intact ones give the intact statistics; fault ones the kinds)."""
        trials = [t for t in trials if t.condition is not None]
        if not trials:
            raise ValueError("the fault-kind stage needs labelled trials")
        g0 = trials[0].grid
        self.channels_ = tuple(ch.name for ch in g0.channels)
        self.units_ = tuple(ch.unit for ch in g0.channels)
        self.groups_by_unit_ = _unit_groups(self.units_)
        idx = np.arange(len(self.channels_))
        # intact statistics per limb: every intact in-motion tick of the trials, pooled
        self.intact_ = np.full((4, 3, len(idx)), np.nan)
        for lb in ARRAY_ORDER:
            xs = []
            for t in trials:
                if lb not in t.grid.limbs:
                    continue
                j = t.grid.limb_index(lb)
                m = t.motion & (t.state == _N_IDX) & t.grid.present[:, j]
                x = t.grid.values[m][:, j][:, self._channel_idx(t)]
                xs.append(x[np.isfinite(x).all(axis=1)])
            x = np.concatenate(xs) if xs else np.zeros((0, len(idx)))
            if len(x) >= 2:
                self.intact_[lb.code] = self._stats(x)
        bad = ~np.isfinite(self.intact_).all(axis=(1, 2))
        if bad.all():
            raise ValueError("the fault-kind stage needs intact in-motion ticks")
        fill = np.nanmedian(self.intact_[~bad], axis=0)
        self.intact_[bad] = fill  # a limb never seen intact: the other limbs' typical statistics
        faults = [(t, trial_kind(t)) for t in trials if trial_kind(t) is not None]
        self.kinds_ = sort_kinds(k for _, k in faults) or (FaultKind.LOST,)
        self.n_trials_ = {k.value: sum(1 for _, kk in faults if kk is k) for k in self.kinds_}
        self.coef_ = self.intercept_ = self.feat_mean_ = self.feat_scale_ = None
        K = len(self.kinds_)
        self.oof_confusion_ = np.zeros((K, K), dtype=np.int64)
        if K < 2:
            self.sets_ = {self.kinds_[0]: self.kinds_}
            return self
        X = np.stack([self.features(t, t.condition.limb, 0, t.damaged) for t, _ in faults])
        y = np.asarray([self.kinds_.index(k) for _, k in faults])
        mid = np.asarray([t.info is not None and t.info.is_midrun for t, _ in faults])
        w = self._weights(y, mid)
        fold = self._folds(y)
        for f in range(int(fold.max()) + 1):
            tr, te = fold != f, fold == f
            if not te.any():
                continue
            p = self._fit_predict(X[tr], y[tr], X[te], self._weights(y[tr], mid[tr]))
            for yt, yp in zip(y[te], p.argmax(axis=1), strict=True):
                self.oof_confusion_[yt, yp] += 1
        self.coef_, self.intercept_, self.feat_mean_, self.feat_scale_ = self._fit_lr(X, y, w)
        self.sets_ = self._sets(self.oof_confusion_)
        return self

    def _folds(self, y: np.ndarray) -> np.ndarray:
        """Stratified fold of each trial (seeded): each kind's trials dealt round the folds."""
        rng = np.random.default_rng(self.seed)
        k = max(2, min(self.folds, int(np.bincount(y).max())))
        fold = np.zeros(len(y), dtype=np.int64)
        start = 0
        for c in range(int(y.max()) + 1):
            members = np.flatnonzero(y == c)
            members = members[rng.permutation(len(members))]
            fold[members] = (start + np.arange(len(members))) % k
            start += len(members)
        return fold

    def _weights(self, y: np.ndarray, mid: np.ndarray) -> np.ndarray:
        """Per trial: within a kind, the mid-run trials weigh as much together as the whole-trial ones
        (``balance_midrun``; the classes are balanced by the regression itself)."""
        w = np.ones(len(y))
        if not self.balance_midrun:
            return w
        for c in np.unique(y):
            m = y == c
            n_m, n_w = int((m & mid).sum()), int((m & ~mid).sum())
            if n_m and n_w:
                w[m & mid] = m.sum() / (2.0 * n_m)
                w[m & ~mid] = m.sum() / (2.0 * n_w)
        return w

    def _fit_lr(self, X: np.ndarray, y: np.ndarray, w: np.ndarray | None = None):
        from sklearn.linear_model import LogisticRegression

        mean = X.mean(axis=0)
        scale = X.std(axis=0)
        scale[scale < 1e-9] = 1.0
        classes = np.unique(y)
        K = len(self.kinds_)
        coef = np.zeros((K, X.shape[1]))
        icpt = np.full(K, -1e3)  # a kind absent from the fit is never the answer
        if len(classes) == 1:
            icpt[classes[0]] = 0.0
            return coef, icpt, mean, scale
        lr = LogisticRegression(C=self.c, class_weight="balanced", max_iter=2000)
        lr.fit((X - mean) / scale, y, sample_weight=w)
        if len(classes) == 2:  # sklearn's binary form: one row for the second class
            coef[classes[1]], icpt[classes[1]] = lr.coef_[0], lr.intercept_[0]
            icpt[classes[0]] = 0.0
        else:
            coef[classes], icpt[classes] = lr.coef_, lr.intercept_
        return coef, icpt, mean, scale

    def _fit_predict(self, Xtr, ytr, Xte, w=None) -> np.ndarray:
        coef, icpt, mean, scale = self._fit_lr(Xtr, ytr, w)
        return _softmax(((Xte - mean) / scale) @ coef.T + icpt)

    def _sets(self, conf: np.ndarray) -> dict[FaultKind, tuple[FaultKind, ...]]:
        """Per judged kind ``k``, the kinds reported when the classifier picks ``k``: the smallest set holding
        ``k`` and the kinds of most of ``k``'s out-of-fold picks (tied counts join together) such that at most
        ``max_confusion`` of the out-of-fold trials judged ``k`` were of a kind outside it. A kind never judged
        out of fold reports every kind: nothing says what it means."""
        out = {}
        for j, k in enumerate(self.kinds_):
            col = conf[:, j].astype(float)
            n = col.sum()
            if n == 0:
                out[k] = self.kinds_
                continue
            keep = {j}
            others = sorted({int(c) for i, c in enumerate(col) if i != j and c > 0}, reverse=True)
            for count in others:
                if sum(col[i] for i in range(len(col)) if i not in keep) / n <= self.max_confusion:
                    break
                keep |= {i for i in range(len(col)) if i != j and col[i] == count}
            out[k] = sort_kinds(self.kinds_[i] for i in keep)
        return out

    # ------------------------------------------------------------------ judge
    def _check(self) -> None:
        if not hasattr(self, "intact_"):
            from sklearn.exceptions import NotFittedError

            raise NotFittedError("this FaultKindClassifier is not fitted: call fit(trials) first")

    @property
    def separable_(self) -> bool:
        """Every kind, when picked, was right out of fold (up to ``max_confusion``)."""
        return all(len(v) == 1 for v in self.sets_.values())

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(n, K) posteriors over ``kinds_`` of feature vectors (n, F)."""
        self._check()
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if self.coef_ is None:
            return np.ones((len(X), 1))
        return _softmax(((X - self.feat_mean_) / self.feat_scale_) @ self.coef_.T + self.intercept_)

    def kinds_of(self, proba: np.ndarray) -> tuple[FaultKind, ...]:
        """The reported kinds for one posterior (K,): the set of the most likely kind (:meth:`_sets`), with the
        sets of every kind at ``set_posterior`` or above."""
        proba = np.asarray(proba, dtype=np.float64).reshape(-1)
        pick = {self.kinds_[int(np.argmax(proba))]}
        pick |= {k for k, p in zip(self.kinds_, proba, strict=True) if p >= self.set_posterior}
        return sort_kinds(kk for k in pick for kk in self.sets_[k])

    def predict(self, features: TrialFeatures, limb: Limb, start_tick: int = 0) -> tuple[FaultKind, ...]:
        """The kind (or the set of kinds that cannot be told apart) of ``limb``'s fault, judged on the in-motion
        ticks from ``start_tick`` (the alarm) on."""
        self._check()
        if self.coef_ is None:
            return self.kinds_
        return self.kinds_of(self.predict_proba(self.features(features, limb, start_tick))[0])

    # ------------------------------------------------------------------ persistence
    def to_state(self) -> dict:
        self._check()

        def arr(a):
            return None if a is None else np.asarray(a).tolist()

        return {"params": self.get_params(), "channels": list(self.channels_), "units": list(self.units_),
                "intact": arr(self.intact_), "kinds": [k.value for k in self.kinds_], "n_trials": dict(self.n_trials_),
                "coef": arr(self.coef_), "intercept": arr(self.intercept_), "feat_mean": arr(self.feat_mean_),
                "feat_scale": arr(self.feat_scale_), "oof_confusion": arr(self.oof_confusion_),
                "sets": {k.value: [kk.value for kk in v] for k, v in self.sets_.items()}}

    @classmethod
    def from_state(cls, d: Mapping, *, where: str = "diagnoser.json") -> FaultKindClassifier:
        try:
            self = cls(**dict(d["params"]))
            self.channels_ = tuple(str(c) for c in d["channels"])
            self.units_ = tuple(str(u) for u in d["units"])
            self.groups_by_unit_ = _unit_groups(self.units_)
            C = len(self.channels_)
            self.intact_ = _finite(d["intact"], (4, 3, C))
            self.kinds_ = tuple(FaultKind.parse(k) for k in d["kinds"])
            K = len(self.kinds_)
            if K < 1 or sort_kinds(self.kinds_) != self.kinds_:
                raise ValueError("kinds out of order or empty")
            self.n_trials_ = {str(k): int(v) for k, v in dict(d.get("n_trials", {})).items()}
            self.oof_confusion_ = np.asarray(d["oof_confusion"], dtype=np.int64).reshape(K, K)
            self.sets_ = {FaultKind.parse(k): sort_kinds(FaultKind.parse(x) for x in v) for k, v in d["sets"].items()}
            if set(self.sets_) != set(self.kinds_) or any(k not in v or not set(v) <= set(self.kinds_)
                                                          for k, v in self.sets_.items()):
                raise ValueError("the reported sets do not match the kinds")
            if d["coef"] is None:
                if K != 1:
                    raise ValueError("several kinds but no classifier")
                self.coef_ = self.intercept_ = self.feat_mean_ = self.feat_scale_ = None
            else:
                coef = np.asarray(d["coef"], dtype=np.float64)
                F = coef.shape[1]
                self.coef_ = _finite(coef, (K, F))
                self.intercept_ = _finite(d["intercept"], (K,))
                self.feat_mean_ = _finite(d["feat_mean"], (F,))
                self.feat_scale_ = _finite(d["feat_scale"], (F,))
                expect = 6 * C + 4 * len(self.groups_by_unit_)
                if F != expect:
                    raise ValueError(f"{F} features, expected {expect}")
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ModelError(f"{where}: the fault-kind state is incomplete or malformed ({exc!r})") from None
        return self

    @classmethod
    def only(cls, kind: FaultKind = FaultKind.LOST) -> FaultKindClassifier:
        """The stage of a model that knows one kind (a model folder saved before the stage: ``lost``)."""
        self = cls()
        self.channels_, self.units_, self.groups_by_unit_ = (), (), []
        self.intact_ = np.zeros((4, 3, 0))
        self.kinds_, self.n_trials_ = (kind,), {}
        self.coef_ = self.intercept_ = self.feat_mean_ = self.feat_scale_ = None
        self.oof_confusion_ = np.zeros((1, 1), dtype=np.int64)
        self.sets_ = {kind: (kind,)}
        return self

    def report(self) -> dict:
        """What the fit measured: the kinds, trials per kind, the out-of-fold confusion and the groups."""
        self._check()
        names = [k.value for k in self.kinds_]
        return {"kinds": names, "n_trials": dict(self.n_trials_),
                "oof_confusion": {a: {b: int(self.oof_confusion_[i, j]) for j, b in enumerate(names)}
                                  for i, a in enumerate(names)},
                "reported_as": {k.value: fault_text(v) for k, v in self.sets_.items()},
                "max_confusion": self.max_confusion}


class StreamKind:
    """The fault kind tick by tick, for the Diagnoser's stream (:meth:`Diagnoser.update_one`).

    From the first tick whose verdict names a limb, the ticks (every limb's channels, as the stream
    delivers them) are kept for up to ``max_s`` seconds (a bounded buffer: nothing grows with the
    stream), with the motion gate of each tick. The kind is judged as in batch
    (:meth:`FaultKindClassifier.predict`, on the gated ticks kept) once ``first_s`` seconds of ticks
    are in, again each time their count doubles and when the buffer is full (then it stays), and
    when the limb named changes. Until the first judgement every kind the stage knows is reported
    (not known yet: the recovery gait takes the tripod). Per tick, while a limb is named, one row
    copy; a handful of judgements per stream; nothing while the verdict is ``N``.
    """

    def __init__(self, stage: FaultKindClassifier, layout: Sequence[str], rate_hz: float, *, max_s: float = 10.0,
                 first_s: float = 1.0):
        self.stage = stage
        self.cap = max(int(round(max_s * rate_hz)), 2)
        self.first = min(max(int(round(first_s * rate_hz)), stage.min_ticks), self.cap)
        have = list(layout)
        # a stream without the stage's channels cannot be judged: every kind stays reported (the tripod)
        ok = stage.coef_ is not None and all(n in have for n in stage.channels_)
        self.idx = np.asarray([have.index(n) for n in stage.channels_], dtype=np.int64) if ok else None
        self.raw: np.ndarray | None = None  # (cap, L, C of the stream), made on the first tick
        self.present: np.ndarray | None = None
        self.moving = np.zeros(self.cap, dtype=bool)
        self.codes: np.ndarray | None = None
        self.n = 0
        self.fault: tuple[FaultKind, ...] = stage.kinds_
        self._next = self.first
        self._limb: Limb | None = None

    def update(self, values: np.ndarray, present: np.ndarray, codes: np.ndarray, moving: bool,
               limb: Limb) -> tuple[FaultKind, ...]:
        """Keep one tick (``values`` (L, C) in the stream layout, ``present`` (L,), ``codes`` each row's
        array-order code) while ``limb`` is named; the kind reported now."""
        if self.idx is None:
            return self.fault
        k = self.n
        if k < self.cap:
            if self.raw is None:
                self.raw = np.full((self.cap, *np.shape(values)), np.nan)
                self.present = np.zeros((self.cap, len(present)), dtype=bool)
                self.codes = np.asarray(codes, dtype=np.int64).copy()
            self.raw[k] = values
            self.present[k] = present
            self.moving[k] = moving
            self.n = k = k + 1
            if k >= self._next:
                self._next = min(2 * k, self.cap) if k < self.cap else self.cap + 1
                self._judge(limb)
                return self.fault
        if limb is not self._limb and self._limb is not None:
            self._judge(limb)
        return self.fault

    def _judge(self, limb: Limb) -> None:
        st, n = self.stage, self.n
        m = self.moving[:n]
        ticks = m if m.sum() >= st.min_ticks else np.ones(n, dtype=bool)
        stats = st._array_stats(self.raw[:n][:, :, self.idx], self.present[:n], list(self.codes), ticks)
        self.fault = st.kinds_of(st.predict_proba(st._vector(stats, limb))[0])
        self._limb = limb


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _finite(v, shape) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(shape)
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite value")
    return a


__all__ = ["FaultKindClassifier", "KIND_ORDER", "StreamKind", "fault_text", "parse_fault", "sort_kinds", "trial_kind"]
