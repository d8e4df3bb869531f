"""The study's detector (``--model paper``): one small autoencoder per limb.

Per limb, input: that limb's channels (extension, velocity, current alpha, current
beta in log format v1) at each in-motion tick, scaled to [0, 1] by limbwatch's
``MinMaxScaler`` (in scikit-learn's arithmetic) fitted on the training samples only. Encoder C -> 8 -> 4 -> 2,
decoder 2 -> 4 -> 8 -> C, ReLU after every layer (the published text puts one on
the last layer too; ``final_activation="none"`` drops it). Loss: MSE. Adam, seeded,
mini-batches in plain tensors; early stopping on the validation loss (intact
validation samples) with the best epoch's weights kept, when ``early_stopping_patience_epochs > 0``.

The score of a sample is its reconstruction error: the mean over channels of the
squared difference between the scaled input and its reconstruction. Scoring runs
on NumPy (float32, as the weights): torch is only needed to train.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.detect.estimator import MinMaxScaler, OutlierScorer
from limbwatch.detect.features import TrialFeatures, channel_indices
from limbwatch.detect.nn import numpy_forward, torch_deterministic, train_epochs
from limbwatch.detect.perlimb import LimbDetector
from limbwatch.detect.threshold import ThresholdRule
from limbwatch.detect.registry import register
from limbwatch.errors import ModelError
from limbwatch.limbs import Limb
from limbwatch.seeding import derive_seed


@dataclass(frozen=True)
class PaperConfig:
    hidden_sizes: tuple[int, ...] = (8, 4, 2)
    final_activation: str = "relu"  # "relu" (as published) or "none"
    epochs: int = 30
    batch_size: int = 512  # at most; smaller data get ceil(n / min_steps_per_epoch)
    min_steps_per_epoch: int = 50
    learning_rate: float = 3e-3
    early_stopping_patience_epochs: int = 4  # 0: train all epochs
    init: str = "he"  # "he" (see _init_weights) or "torch_default" (nn.Linear's)
    n_init: int = 8  # candidate initialisations per limb; the best after init_steps goes on
    init_steps: int = 300  # Adam steps of each candidate (whole epochs, at least this many steps)
    init_samples: int = 20_000
    seed: int = 0
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if self.init not in ("he", "torch_default"):
            raise ValueError("init must be 'he' or 'torch_default'")
        if self.final_activation not in ("relu", "none"):
            raise ValueError("final_activation must be 'relu' or 'none'")
        if self.epochs < 1 or self.batch_size < 1 or self.learning_rate <= 0:
            raise ValueError("epochs and batch_size must be >= 1 and learning_rate > 0")
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ValueError("hidden_sizes must be positive")

    def layer_sizes(self, n_channels: int) -> list[int]:
        """Widths from input to output: C, 8, 4, 2, 4, 8, C."""
        h = list(self.hidden_sizes)
        return [n_channels, *h, *h[-2::-1], n_channels]


class LimbAutoencoder(OutlierScorer):
    """One limb's scaler + autoencoder, a scikit-learn outlier estimator (:mod:`limbwatch.detect.estimator`).

    ``config``: the :class:`PaperConfig` (``None``: the default); ``seed``: this model's own seed
    (its initialisations; the run's seed ``config.seed`` drives the shuffles). ``fit(X, X_val=None)``
    -> self (``X_val``: validation samples for early stopping and the choice of initialisation);
    ``anomaly_score(X)`` (n,) reconstruction errors; ``score_samples`` their negation.
    """

    def __init__(self, config: PaperConfig | None = None, seed: int = 0, contamination: float | None = 0.1):
        self.config = config
        self.seed = seed
        self.contamination = contamination

    def _cfg(self) -> PaperConfig:
        return self.config if self.config is not None else PaperConfig()

    # ------------------------------------------------------------------ scaling
    def scale(self, x: np.ndarray) -> np.ndarray:
        """MinMax-scaled samples, float32 (``x * scale_ + min_``, scikit-learn's arithmetic)."""
        return self.scaler_._transform(x)

    @property
    def scaler_min_(self) -> np.ndarray:
        return self.scaler_.min_

    @property
    def scaler_scale_(self) -> np.ndarray:
        return self.scaler_.scale_

    @property
    def data_min_(self) -> np.ndarray:
        return self.scaler_.data_min_

    @property
    def data_max_(self) -> np.ndarray:
        return self.scaler_.data_max_

    def reconstruct(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(scaled input, reconstruction), both float32."""
        xs = self.scale(x)
        return xs, numpy_forward(self.weights_, xs, self._cfg().final_activation == "relu")

    def _anomaly(self, x: np.ndarray) -> np.ndarray:
        """Reconstruction error per sample: mean over channels of the squared error (float64)."""
        xs, r = self.reconstruct(x)
        d = r - xs
        return np.mean(d * d, axis=1, dtype=np.float32).astype(np.float64)

    def score_one(self, x: np.ndarray) -> float:
        """The anomaly score of one sample (streaming use)."""
        return float(self._anomaly(np.asarray(x, dtype=np.float64).reshape(1, -1))[0])

    # ------------------------------------------------------------------ torch
    def _torch_module(self):
        import torch
        from torch import nn

        cfg = self._cfg()
        sizes = cfg.layer_sizes(self.n_channels_)
        layers: list = []
        for k in range(len(sizes) - 1):
            layers.append(nn.Linear(sizes[k], sizes[k + 1]))
            if k < len(sizes) - 2 or cfg.final_activation == "relu":
                layers.append(nn.ReLU())
        return nn.Sequential(*layers), torch

    def to_torch(self):
        """A torch ``nn.Sequential`` holding the fitted weights (for checks and export)."""
        import torch

        module, _ = self._torch_module()
        linears = [m for m in module if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            for lin, (w, b) in zip(linears, self.weights_, strict=True):
                lin.weight.copy_(torch.from_numpy(w))
                lin.bias.copy_(torch.from_numpy(b))
        return module

    def torch_score(self, x: np.ndarray) -> np.ndarray:
        import torch

        module = self.to_torch()
        with torch.no_grad():
            xs = torch.from_numpy(self.scale(x))
            return ((module(xs) - xs) ** 2).mean(dim=1).double().numpy()

    def _fit(self, X: np.ndarray, X_val: np.ndarray | None = None) -> None:
        """Fit the scaler and the autoencoder of one limb (see :func:`fit_autoencoders`)."""
        fit_autoencoders([self], [X], [X_val])

    def _set_scaler(self, x_train: np.ndarray) -> None:
        self.scaler_ = MinMaxScaler(centre_first=False, min_range=_SKLEARN_MIN_RANGE).fit(x_train)
        self.n_channels_ = int(x_train.shape[1])
        self.n_features_in_ = self.n_channels_

    def _load_scaler(self, data_min, data_max, scaler_min, scaler_scale) -> None:
        """A loaded model's scaler: the saved ``min_`` and ``scale_`` as they are."""
        sc = MinMaxScaler(centre_first=False, min_range=_SKLEARN_MIN_RANGE)
        sc.data_min_, sc.data_max_ = np.asarray(data_min, np.float64), np.asarray(data_max, np.float64)
        sc.min_, sc.scale_ = scaler_min, scaler_scale
        sc.n_features_in_ = self.n_features_in_ = int(np.size(scaler_min))
        self.scaler_ = sc


#: scikit-learn's ``MinMaxScaler`` treats a range below 10 machine epsilons as constant (scale 1)
_SKLEARN_MIN_RANGE = 10 * np.finfo(np.float64).eps


def _init_weights(sizes: list[int], init: str, seed: int,
                  out_bias: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Initial weights of one autoencoder, torch layout ``(out, in)``, from its own seeded generator.

    ``he``: He-normal weights, hidden biases 0.1 (inputs are in [0, 1], so a small
    positive bias keeps ReLU units alive at the start), and the last layer's bias set to
    ``out_bias`` (the mean of the scaled training data): the network starts by predicting
    the mean, and the final ReLU starts alive.
    """
    import torch

    g = torch.Generator().manual_seed(int(seed))
    out = []
    for k in range(len(sizes) - 1):
        fan_in, fan_out = sizes[k], sizes[k + 1]
        if init == "he":
            w = torch.randn(fan_out, fan_in, generator=g, dtype=torch.float32) * float(np.sqrt(2.0 / fan_in))
            b = torch.full((fan_out,), 0.1, dtype=torch.float32)
            if k == len(sizes) - 2 and out_bias is not None:
                b = torch.from_numpy(np.asarray(out_bias, dtype=np.float32).copy())
        else:  # torch_default: what nn.Linear does, U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for both
            bound = 1.0 / float(np.sqrt(fan_in))
            w = (torch.rand(fan_out, fan_in, generator=g, dtype=torch.float32) * 2 - 1) * bound
            b = (torch.rand(fan_out, generator=g, dtype=torch.float32) * 2 - 1) * bound
        out.append((w.numpy().copy(), b.numpy().copy()))
    return out


def steps_per_epoch(n_max: int, batch_size: int, min_steps: int) -> int:
    return max(1, min_steps, -(-n_max // batch_size))


def _stacked_forward(Ws: list, bs: list, x, final_relu: bool, sel=None):
    """The stacked autoencoders on ``x`` (M, n, C) (``torch.baddbmm``); ``sel``: only those models."""
    import torch

    h = x
    last = len(Ws) - 1
    for k in range(len(Ws)):
        h = torch.baddbmm(bs[k] if sel is None else bs[k][sel], h, Ws[k] if sel is None else Ws[k][sel])
        if k < last or final_relu:
            h = torch.relu(h)
    return h


def _epoch_batches(torch, xt: list, n: list[int], bsz: list[int], steps: int, owner_t, gen):
    """One gather per data set and epoch: (M, steps, bmax, C) shuffled batches and their (M, steps, bmax) masks."""
    D, C, bmax = len(xt), int(xt[0].shape[1]), max(bsz)
    xe = torch.zeros(D, steps * bmax, C)
    me = torch.zeros(D, steps * bmax)
    for d in range(D):
        perm = torch.randperm(n[d], generator=gen)
        rows = torch.arange(n[d])
        slot = (rows // bsz[d]) * bmax + rows % bsz[d]
        xe[d, slot] = xt[d][perm]
        me[d, slot] = 1.0
    return xe.view(D, steps, bmax, C)[owner_t], me.view(D, steps, bmax)[owner_t]


def _train_batched(xs_train: list, xs_val: list, owner: list[int], inits: list, *, epochs: int,
                   batch_size: int, min_steps: int, learning_rate: float, patience: int, final_relu: bool, seed: int):
    """Train ``len(owner)`` independent autoencoders at once, model ``m`` on the data ``owner[m]``.

    The models are stacked along a batch axis (``torch.baddbmm``); the loss is the sum
    of their per-model means, so each gets exactly the gradient of its own loss, and
    Adam (element-wise) updates each independently of the others (the shuffles come from
    one seeded generator, so a model's batches depend on the seed, not on the other models). Every data set gets
    the same number of steps per epoch, ``S = max(min_steps, ceil(max n / batch_size))``, its batch
    size ``ceil(n / S)`` (at most ``batch_size``). The epochs, best-epoch keeping and early stopping
    are :func:`limbwatch.detect.nn.train_epochs`'. Returns per model: the weights of
    its best epoch (lowest validation loss, or training loss without validation data),
    per-epoch losses, the best epoch, the epochs run, and the batch size of its data.
    """
    import torch

    M = len(owner)
    n = [int(x.shape[0]) for x in xs_train]
    steps = steps_per_epoch(max(n), batch_size, min_steps)
    bsz = [max(1, -(-ni // steps)) for ni in n]
    owner_t = torch.tensor(owner, dtype=torch.long)
    n_layers = len(inits[0])
    Ws = [torch.nn.Parameter(torch.from_numpy(np.stack([inits[m][k][0].T for m in range(M)])).contiguous())
          for k in range(n_layers)]
    bs = [torch.nn.Parameter(torch.from_numpy(np.stack([inits[m][k][1][None, :] for m in range(M)])).contiguous())
          for k in range(n_layers)]
    opt = torch.optim.Adam([*Ws, *bs], lr=learning_rate)
    gen = torch.Generator().manual_seed(int(seed))
    xt = [torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)) for x in xs_train]
    xv = [None if x is None or len(x) == 0 else torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
          for x in xs_val]
    n_m = torch.tensor([n[owner[m]] for m in range(M)], dtype=torch.float64)

    def run_epoch() -> list[float]:
        xe, me = _epoch_batches(torch, xt, n, bsz, steps, owner_t, gen)
        cnt_all = me.sum(dim=2).clamp_min(1.0)  # (M, steps)
        total = torch.zeros(M, dtype=torch.float64)
        for s in range(steps):
            xm = xe[:, s]
            cnt = cnt_all[:, s]
            err = ((_stacked_forward(Ws, bs, xm, final_relu) - xm) ** 2).mean(dim=2) * me[:, s]
            per_model = err.sum(dim=1) / cnt
            opt.zero_grad(set_to_none=True)
            per_model.sum().backward()
            opt.step()
            total += per_model.detach().double() * cnt.double()
        return (total / n_m).tolist()

    def val_losses() -> list[float | None]:
        out: list[float | None] = [None] * M
        with torch.no_grad():
            for d in range(len(xt)):
                models = [m for m in range(M) if owner[m] == d]
                if xv[d] is None:
                    continue
                sel = torch.tensor(models, dtype=torch.long)
                h = _stacked_forward(Ws, bs, xv[d].unsqueeze(0).expand(len(models), -1, -1), final_relu, sel)
                vl = ((h - xv[d].unsqueeze(0)) ** 2).mean(dim=(1, 2))
                for j, m in enumerate(models):
                    out[m] = float(vl[j])
        return out

    def snapshot(m: int) -> list:
        return [(Ws[k][m].detach().T.contiguous().numpy().copy(), bs[k][m, 0].detach().numpy().copy())
                for k in range(n_layers)]

    res = train_epochs(run_epoch, val_losses, snapshot, n_models=M, epochs=epochs, patience=patience)
    for m, r in enumerate(res):
        r["weights"] = r.pop("state")
        r["batch_size"], r["steps_per_epoch"] = bsz[owner[m]], steps
    return res


def _scale_inputs(models: list[LimbAutoencoder], xs_train: list, xs_val: list) -> tuple[list, list]:
    """Fit each model's scaler on its training samples; the scaled training and validation samples."""
    scaled_t, scaled_v = [], []
    for model, x, v in zip(models, xs_train, xs_val, strict=True):
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] < 2:
            raise ValueError(f"need at least 2 training samples, got shape {x.shape}")
        model._set_scaler(x)
        model.n_train_ = int(x.shape[0])
        model.n_val_ = 0 if v is None else int(len(v))
        scaled_t.append(model.scale(x))
        scaled_v.append(None if v is None or len(v) == 0 else model.scale(v))
    return scaled_t, scaled_v


def _choose_candidates(cfg: PaperConfig, models: list[LimbAutoencoder], sizes: list[int],
                       scaled_t: list, scaled_v: list) -> tuple[list, list]:
    """Step 2 of :func:`fit_autoencoders`: per model, the initial weights that go on, and
    (index of the chosen candidate, every candidate's loss)."""
    K = max(1, cfg.n_init)
    rng = np.random.default_rng(cfg.seed)
    sub_t, sub_v = [], []
    for x, v in zip(scaled_t, scaled_v, strict=True):
        k = min(len(x), cfg.init_samples)
        sub_t.append(x[np.sort(rng.choice(len(x), k, replace=False))] if k < len(x) else x)
        if v is None:
            sub_v.append(None)
        else:
            k = min(len(v), cfg.init_samples)
            sub_v.append(v[np.sort(rng.choice(len(v), k, replace=False))] if k < len(v) else v)
    owner = [d for d in range(len(models)) for _ in range(K)]
    inits = [_init_weights(sizes, cfg.init, derive_seed(models[d].seed, c), scaled_t[d].mean(axis=0))
             for d in range(len(models)) for c in range(K)]
    if not (K > 1 and cfg.init_steps > 0):
        return [inits[d * K] for d in range(len(models))], [(0, []) for _ in models]
    steps = steps_per_epoch(max(len(x) for x in sub_t), cfg.batch_size, cfg.min_steps_per_epoch)
    init_epochs = max(1, -(-cfg.init_steps // steps))
    res = _train_batched(sub_t, sub_v, owner, inits, epochs=init_epochs, batch_size=cfg.batch_size,
                         min_steps=cfg.min_steps_per_epoch, learning_rate=cfg.learning_rate, patience=0,
                         final_relu=cfg.final_activation == "relu", seed=cfg.seed + 1)
    chosen, cand_losses = [], []
    for d in range(len(models)):
        losses = [res[d * K + c]["best_loss"] for c in range(K)]
        c = int(np.argmin(losses))
        chosen.append(res[d * K + c]["weights"])
        cand_losses.append((c, losses))
    return chosen, cand_losses


def fit_autoencoders(models: list[LimbAutoencoder], xs_train: list[np.ndarray],
                     xs_val: list[np.ndarray | None]) -> None:
    """Fit several limb autoencoders (one per data set) together; each as if alone. Deterministic.

    1. Scale each data set with its own MinMax scaler (training samples only).
    2. *Candidates*: ``n_init`` initialisations per model, each trained ``init_steps`` Adam steps on at
       most ``init_samples`` training samples; the one with the lowest validation loss
       (on at most ``init_samples`` validation samples) goes on. This guards the 2-unit
       ReLU bottleneck against dead starts; it changes neither the architecture nor the loss.
    3. *Training*: the chosen candidate, a fresh Adam, up to ``epochs`` epochs, early stopping.
    """
    if not models:
        return
    cfg = models[0]._cfg()
    with torch_deterministic(cfg.torch_threads):
        scaled_t, scaled_v = _scale_inputs(models, xs_train, xs_val)
        sizes = [cfg.layer_sizes(m.n_channels_) for m in models]
        if any(s != sizes[0] for s in sizes):
            raise ValueError("the limb models of one fit must have the same channels")
        chosen, cand_losses = _choose_candidates(cfg, models, sizes[0], scaled_t, scaled_v)
        res = _train_batched(scaled_t, scaled_v, list(range(len(models))), chosen, epochs=cfg.epochs,
                             batch_size=cfg.batch_size, min_steps=cfg.min_steps_per_epoch,
                             learning_rate=cfg.learning_rate, patience=cfg.early_stopping_patience_epochs,
                             final_relu=cfg.final_activation == "relu", seed=cfg.seed)
        for model, r, (c, losses) in zip(models, res, cand_losses, strict=True):
            model.weights_ = [(w.astype(np.float32), b.astype(np.float32)) for w, b in r["weights"]]
            model.train_loss_ = r["train_loss"]
            model.val_loss_ = r["val_loss"]
            model.best_epoch_ = int(r["best_epoch"])
            model.epochs_run_ = int(r["epochs_run"])
            model.batch_size_ = int(r["batch_size"])
            model.candidate_ = c
            model.candidate_losses_ = [float(v) for v in losses]


@register
class PaperDetector(LimbDetector):
    """The published method: four independent per-limb autoencoders (:class:`LimbAutoencoder`)."""

    name = "paper"
    config_class = PaperConfig
    reconstructs = True
    score_name = "reconstruction loss"
    score_unit = "MSE of the limb's MinMax-scaled channels"
    fit_uses_val = True

    def __init__(self, config: PaperConfig | None = None, threshold_rule: ThresholdRule | None = None):
        super().__init__(config, threshold_rule)

    @classmethod
    def quick_config(cls, seed: int = 0) -> PaperConfig:
        return PaperConfig(epochs=8, n_init=4, init_steps=100, seed=seed)

    def _limb_estimator(self, limb: Limb) -> LimbAutoencoder:
        return LimbAutoencoder(self.config, derive_seed(self.config.seed, limb.code), contamination=None)

    def _check_samples(self, limb: Limb, x: np.ndarray | None) -> np.ndarray:
        return x if x is not None else np.zeros((0, len(self.channels_)))  # fit_autoencoders says what is wrong

    def _fit_estimators(self, estimators: dict, xs: dict, xvs: dict) -> None:
        fit_autoencoders(list(estimators.values()), [xs[lb] for lb in estimators], [xvs[lb] for lb in estimators])

    def _channel_idx(self, f: TrialFeatures) -> list[int]:
        return channel_indices(f.grid, self.channels_, where=f.name)

    def limb_scores(self, limb: Limb, x: np.ndarray) -> np.ndarray:
        """Batch scores of raw samples ``x`` (n, C) of ``limb``."""
        return self.estimators_[limb]._anomaly(x)

    def score_one(self, limb: Limb, x: np.ndarray) -> float:
        return self.estimators_[limb].score_one(x)

    def reconstruct_trial(self, features: TrialFeatures, limb: Limb):
        """(ticks, scaled input (n, C), reconstruction (n, C)) of ``limb``'s samples in a trial."""
        m = features.limb_mask(limb)
        ticks = np.flatnonzero(m)
        x = features.grid.values[ticks, features.grid.limb_index(limb)][:, self._channel_idx(features)]
        xs, r = self.estimators_[limb].reconstruct(x)
        return ticks, xs, r

    def training_history(self) -> dict[Limb, dict[str, list[float]]]:
        return {lb: {"train": list(m.train_loss_), "val": list(m.val_loss_)} for lb, m in self.models_.items()}

    # ------------------------------------------------------------------ state
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta: dict = {}
        arrays: dict[str, np.ndarray] = {}
        for limb, m in self.estimators_.items():
            meta[limb.name] = {
                "seed": m.seed, "n_channels": m.n_channels_, "n_train": m.n_train_, "n_val": m.n_val_,
                "epochs_run": m.epochs_run_, "best_epoch": m.best_epoch_, "batch_size": m.batch_size_,
                "candidate": m.candidate_, "candidate_losses": m.candidate_losses_,
                "train_loss": m.train_loss_, "val_loss": m.val_loss_,
                "scaler_data_min": m.data_min_.tolist(), "scaler_data_max": m.data_max_.tolist(),
            }
            for k, (w, b) in enumerate(m.weights_):
                arrays[f"{limb.name}.layer{k}.weight"] = w
                arrays[f"{limb.name}.layer{k}.bias"] = b
            arrays[f"{limb.name}.scaler.min"] = m.scaler_min_
            arrays[f"{limb.name}.scaler.scale"] = m.scaler_scale_
        return meta, arrays

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        self.estimators_ = {}
        n_layers = len(self.config.layer_sizes(len(self.channels_))) - 1
        for limb in self.limbs_:
            try:
                lm = meta[limb.name]
                m = LimbAutoencoder(self.config, int(lm["seed"]), contamination=None)
                m.n_channels_ = int(lm["n_channels"])
                m.n_train_, m.n_val_ = int(lm["n_train"]), int(lm["n_val"])
                m.epochs_run_, m.best_epoch_ = int(lm["epochs_run"]), int(lm["best_epoch"])
                m.batch_size_ = int(lm["batch_size"])
                m.candidate_ = int(lm["candidate"])
                m.candidate_losses_ = [float(v) for v in lm["candidate_losses"]]
                m.train_loss_ = [float(v) for v in lm["train_loss"]]
                m.val_loss_ = [float(v) for v in lm["val_loss"]]
                data_min = np.asarray(lm["scaler_data_min"], dtype=np.float64)
                data_max = np.asarray(lm["scaler_data_max"], dtype=np.float64)
            except (KeyError, TypeError, ValueError) as exc:
                raise ModelError(f"bundle.json: the {limb.name} model's metadata is incomplete ({exc!r})") from None
            sizes = self.config.layer_sizes(m.n_channels_)
            if m.n_channels_ != len(self.channels_):
                raise ModelError(f"bundle.json: {limb.name} has {m.n_channels_} channels, the bundle lists "
                                 f"{len(self.channels_)}")
            weights = []
            for k in range(n_layers):
                w = _array(arrays, f"{limb.name}.layer{k}.weight", (sizes[k + 1], sizes[k]), np.float32)
                b = _array(arrays, f"{limb.name}.layer{k}.bias", (sizes[k + 1],), np.float32)
                weights.append((w, b))
            m.weights_ = weights
            m._load_scaler(data_min, data_max,
                           _array(arrays, f"{limb.name}.scaler.min", (m.n_channels_,), np.float64),
                           _array(arrays, f"{limb.name}.scaler.scale", (m.n_channels_,), np.float64))
            self.estimators_[limb] = m


def _array(arrays: Mapping[str, np.ndarray], key: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    if key not in arrays:
        raise ModelError(f"weights: the tensor {key!r} is missing")
    a = arrays[key]
    if tuple(a.shape) != shape or a.dtype != dtype:
        raise ModelError(f"weights: the tensor {key!r} is {a.dtype}{tuple(a.shape)}, expected "
                         f"{np.dtype(dtype)}{shape}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"weights: the tensor {key!r} holds non-finite values")
    return np.ascontiguousarray(a)
