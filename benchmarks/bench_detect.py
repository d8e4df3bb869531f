"""The study's detector (issue 4): training time for all four limb models, scoring throughput per core.

Training: ``PaperDetector.fit`` (the four limb autoencoders with their candidate starts,
early stopping and thresholds) on the ``paper`` preset's training split when
``data/paper`` of the repository (``limbwatch simulate --preset paper --out data/paper --seed 0``;
or ``$LIMBWATCH_PAPER_DATA``) exists, else on a synthetic stand-in
of the same size (42 intact training trials of 90 s, 14 validation trials). Scoring:
limb-samples per second on one core (one limb's four channels at one tick), batch NumPy,
onnxruntime (one thread) and torch (one thread) side by side, plus NumPy one sample at a
time (the streaming path).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

try:
    from benchmarks.common import Section, pin_one_core, timeit
except ImportError:  # run as a script
    from common import Section, pin_one_core, timeit

from limbwatch.limbs import Condition

ROOT = Path(__file__).resolve().parent.parent
PAPER_DATA = Path(os.environ.get("LIMBWATCH_PAPER_DATA", ROOT / "data" / "paper"))


def _shown(path: Path) -> str:
    """The data folder as BENCHMARKS.md names it: relative to the repository (no one machine's path)."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return "$LIMBWATCH_PAPER_DATA"


def _synthetic_features(small: bool):
    from limbwatch.dataset import TrialInfo
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.detect.features import trial_features

    n_train, n_val, dur = (6, 2, 30.0) if small else (42, 14, 90.0)
    faults = [Condition.LF, Condition.RF, Condition.LB, Condition.RB]

    def feats(cond, k):
        info = TrialInfo(path=Path(f"{cond.value}_{k}.txt"), condition=cond)
        return trial_features(synthetic_trial(cond, seed=k, duration_s=dur, rest_s=10.0), info)

    train = [feats(Condition.N, i) for i in range(n_train)] + [feats(c, 500 + i) for i, c in enumerate(faults)]
    val = [feats(Condition.N, 1000 + i) for i in range(n_val)] + [feats(c, 1500 + i) for i, c in enumerate(faults)]
    return train, val, f"synthetic stand-in ({n_train} intact training trials of {dur:.0f} s)"


def _paper_features():
    from limbwatch.dataset import load_dataset
    from limbwatch.detect.features import dataset_features
    from limbwatch.splits import split_trials

    ds = load_dataset(PAPER_DATA)
    sp = split_trials(ds.labeled(), seed=0)
    return dataset_features(ds, sp.train), dataset_features(ds, sp.val), f"paper preset ({_shown(PAPER_DATA)}: limbwatch simulate --preset paper --seed 0)"


def run(small: bool = False) -> list[Section]:
    pin_one_core()
    try:  # OpenBLAS started its threads before the pin: keep NumPy's matmuls on one thread too
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            return _run(small)
    except ImportError:
        return _run(small)


def _run(small: bool) -> list[Section]:
    from limbwatch.detect.autoencoder import PaperConfig, PaperDetector

    sec = Section("Paper detector: training and scoring (one core)")
    use_paper = not small and (PAPER_DATA / "manifest.csv").is_file()
    train, val, what = _paper_features() if use_paper else _synthetic_features(small)
    n_samples = sum(int(f.limb_mask(lb).sum()) for f in train for lb in f.grid.limbs)
    cfg = PaperConfig() if not small else PaperConfig(epochs=5)
    holder = {}

    def fit():
        holder["det"] = PaperDetector(cfg).fit(train, val)

    t = timeit(fit, repeats=1 if small else 3, warmup=0)
    det = holder["det"]
    epochs = {lb.name: det.models_[lb].epochs_run_ for lb in det.limbs_}
    sec.add("train all four limb models", t.median_s, "s", t.spread,
            f"{what}; {n_samples:,} limb-samples in the training trials; epochs run {epochs}; batch {det.models_[det.limbs_[0]].batch_size_}; "
            "study: < 2 min; goal < 30 s")

    # ---- scoring throughput: the same raw samples through NumPy, onnxruntime and torch
    n = 20_000 if small else 200_000
    rng = np.random.default_rng(0)
    x = {}
    for lb in det.limbs_:
        m = det.models_[lb]
        x[lb] = m.data_min_ + rng.random((n, m.n_channels_)) * (m.data_max_ - m.data_min_)

    def numpy_all():
        for lb in det.limbs_:
            det.models_[lb].anomaly_score(x[lb])

    total = n * len(det.limbs_)
    t = timeit(numpy_all, repeats=5)
    sec.add("NumPy batch scoring", total / t.median_s, "limb-samples/s", t.spread, f"{n:,} ticks x 4 limbs")
    k = 2000
    one = {lb: x[lb][:k] for lb in det.limbs_}

    def numpy_one():
        for lb in det.limbs_:
            m = det.models_[lb]
            for row in one[lb]:
                m.score_one(row)

    t = timeit(numpy_one, repeats=3)
    sec.add("NumPy one sample at a time (streaming)", k * len(det.limbs_) / t.median_s, "limb-samples/s", t.spread)
    try:
        import onnxruntime as ort

        from limbwatch.detect.export import build_onnx

        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1
        sess = ort.InferenceSession(build_onnx(det).SerializeToString(), so, providers=["CPUExecutionProvider"])
        xo = np.stack([x[lb] for lb in det.limbs_], axis=1).astype(np.float32)
        t = timeit(lambda: sess.run(["score"], {"x": xo}), repeats=5)
        sec.add("onnxruntime batch scoring", total / t.median_s, "limb-samples/s", t.spread, "one thread")
        row = xo[:1]
        t0 = time.perf_counter()
        for _ in range(k):
            sess.run(["score"], {"x": row})
        dt = time.perf_counter() - t0
        sec.add("onnxruntime one tick at a time (4 limbs per call)", k * len(det.limbs_) / dt, "limb-samples/s")
    except ImportError:
        sec.notes.append("onnxruntime not installed: no ONNX figures")
    try:
        import torch

        torch.set_num_threads(1)
        mods = {lb: det.models_[lb].to_torch() for lb in det.limbs_}
        xt = {lb: torch.from_numpy(det.models_[lb].scale(x[lb])) for lb in det.limbs_}

        def torch_all():
            with torch.no_grad():
                for lb in det.limbs_:
                    ((mods[lb](xt[lb]) - xt[lb]) ** 2).mean(dim=1)

        t = timeit(torch_all, repeats=5)
        sec.add("torch batch scoring", total / t.median_s, "limb-samples/s", t.spread, "one thread, scaled input")
    except ImportError:
        sec.notes.append("torch not installed: no torch figure")
    return [sec]


if __name__ == "__main__":  # pragma: no cover
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true")
    run(ap.parse_args().small)
