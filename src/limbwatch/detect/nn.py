"""The neural-network pieces every autoencoder of limbwatch shares: one NumPy forward pass, one
torch training loop (epochs, validation, best-epoch keeping, early stopping) and the torch
settings that make training deterministic on CPU.

What differs between models is only how one epoch of Adam steps runs (a plain module over
mini-batches, or several stacked models trained at once) and how the best state is copied
out: the caller passes those as functions to :func:`train_epochs`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import numpy as np

#: An epoch improves on the best so far when its loss is below ``best * (1 - MIN_REL_IMPROVEMENT)``.
MIN_REL_IMPROVEMENT = 1e-4


def numpy_forward(layers: Sequence[tuple[np.ndarray, np.ndarray]], x: np.ndarray,
                  final_relu: bool = False) -> np.ndarray:
    """An MLP on NumPy: ``h @ W.T + b`` per layer (torch layout ``W (out, in)``), ReLU after every
    layer but the last (after the last too when ``final_relu``)."""
    h = x
    last = len(layers) - 1
    for k, (w, b) in enumerate(layers):
        h = h @ w.T + b
        if k < last or final_relu:
            np.maximum(h, 0, out=h)
    return h


@contextmanager
def torch_deterministic(threads: int = 1) -> Iterator[object]:
    """``torch`` with ``threads`` CPU threads and deterministic algorithms; both restored on exit."""
    import torch

    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(int(threads))
    torch.use_deterministic_algorithms(True)
    try:
        yield torch
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)


def train_epochs(run_epoch: Callable[[], Sequence[float]], val_losses: Callable[[], Sequence[float | None]],
                 snapshot: Callable[[int], object], *, n_models: int, epochs: int, patience: int) -> list[dict]:
    """The training loop of ``n_models`` models trained side by side (often one).

    Per epoch: ``run_epoch()`` runs the Adam steps and returns each model's mean training loss;
    ``val_losses()`` each model's validation loss (``None``: the model has no validation data, its
    training loss is monitored instead). A model's state is copied (``snapshot(m)``) when its
    monitored loss improves on its best by more than :data:`MIN_REL_IMPROVEMENT`; training stops
    when every model has gone ``patience`` epochs without improving (``patience`` 0: all epochs).

    Returns per model ``{"state", "train_loss", "val_loss", "best_epoch", "best_loss", "epochs_run"}``.
    """
    M = int(n_models)
    train_loss: list[list[float]] = [[] for _ in range(M)]
    val_loss: list[list[float]] = [[] for _ in range(M)]
    best = [float("inf")] * M
    best_epoch = [-1] * M
    best_state: list = [None] * M
    bad = [0] * M
    for epoch in range(epochs):
        tl = run_epoch()
        vl = val_losses()
        for m in range(M):
            train_loss[m].append(float(tl[m]))
            if vl[m] is not None:
                val_loss[m].append(float(vl[m]))
        for m in range(M):
            monitor = val_loss[m][-1] if val_loss[m] else train_loss[m][-1]
            if best_state[m] is None or monitor < best[m] * (1 - MIN_REL_IMPROVEMENT):
                best[m], best_epoch[m], bad[m] = monitor, epoch, 0
                best_state[m] = snapshot(m)
            else:
                bad[m] += 1
        if patience and all(b >= patience for b in bad):
            break
    return [{"state": best_state[m], "train_loss": train_loss[m], "val_loss": val_loss[m],
             "best_epoch": best_epoch[m], "best_loss": best[m], "epochs_run": len(train_loss[m])}
            for m in range(M)]


def train_module(module, x_train: np.ndarray, x_val: np.ndarray | None, *, epochs: int, batch_size: int,
                 learning_rate: float, patience: int, seed: int, threads: int = 1,
                 loss_weight: np.ndarray | None = None) -> dict:
    """Train an autoencoder ``module`` (target = input) with Adam over shuffled mini-batches
    (:func:`train_epochs`); deterministic for a seed on CPU.

    Returns ``{"state": {name: ndarray}, "train_loss": [...], "val_loss": [...], "best_epoch": int}``
    with the state of the best epoch (lowest validation loss, else training loss).
    """
    with torch_deterministic(threads) as torch:
        gen = torch.Generator().manual_seed(int(seed) + 1)
        xt = torch.from_numpy(np.ascontiguousarray(x_train, dtype=np.float32))
        xv = None if x_val is None or len(x_val) == 0 else torch.from_numpy(
            np.ascontiguousarray(x_val, dtype=np.float32))
        wt = None if loss_weight is None else torch.from_numpy(np.asarray(loss_weight, dtype=np.float32))
        opt = torch.optim.Adam(module.parameters(), lr=learning_rate)
        n = xt.shape[0]

        def loss_of(x):
            d = (module(x) - x) ** 2
            if wt is not None:
                d = d * wt
            return d.mean()

        def run_epoch() -> list[float]:
            module.train()
            perm = torch.randperm(n, generator=gen)
            total = 0.0
            for s in range(0, n, batch_size):
                xb = xt[perm[s:s + batch_size]]
                loss = loss_of(xb)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * xb.shape[0]
            return [total / max(n, 1)]

        def val_losses() -> list[float | None]:
            module.eval()
            with torch.no_grad():
                if xv is None:
                    return [None]
                vl = 0.0
                for s in range(0, xv.shape[0], 8192):
                    xb = xv[s:s + 8192]
                    vl += float(loss_of(xb)) * xb.shape[0]
                return [vl / xv.shape[0]]

        def snapshot(_m: int) -> dict:
            return {k: v.detach().clone().numpy().copy() for k, v in module.state_dict().items()}

        r = train_epochs(run_epoch, val_losses, snapshot, n_models=1, epochs=epochs, patience=patience)[0]
        return {"state": r["state"], "train_loss": r["train_loss"], "val_loss": r["val_loss"],
                "best_epoch": r["best_epoch"]}


def seeded_module(factory, seed: int):
    """Build a torch module with a fixed seed for its initialisation (restoring the global RNG)."""
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        return factory()
