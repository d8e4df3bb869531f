"""ONNX export of the per-limb autoencoders, for the robot's computer.

One graph for all limbs of a bundle: input ``x`` float32 ``(N, L, C)`` raw samples (limb
axis: the bundle's limbs in :data:`limbwatch.limbs.ARRAY_ORDER`, channels as in
``bundle.json``), outputs ``score`` ``(N, L)`` (reconstruction error, as NumPy computes it)
and ``flag`` ``(N, L)`` bool (score > threshold). The MinMax scaler is inside the graph.
Built node by node with ``onnx.helper`` (no torch needed); every export is checked
against the NumPy scores with onnxruntime before it is written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.errors import ModelError
from limbwatch.fsutil import atomic_write_bytes

OPSET = 18
#: Largest |onnxruntime - numpy| score difference accepted, relative to the score's scale (float32 math).
TOLERANCE = 1e-5


def build_onnx(detector: Detector):
    """The ONNX ``ModelProto`` of a fitted autoencoder detector."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    models = getattr(detector, "models_", None)
    if not models or not all(hasattr(m, "weights_") for m in models.values()):
        raise ModelError(f"model {detector.name!r} has no per-limb autoencoders to export to ONNX")
    limbs = list(detector.limbs_)
    C = len(detector.channels_)
    final_relu = detector.config.final_activation == "relu"
    nodes, inits = [], []

    def const(name: str, arr: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.array(arr, order="C"), name))
        return name

    scores = []
    for j, lb in enumerate(limbs):
        m = models[lb]
        p = lb.name
        nodes.append(helper.make_node("Gather", ["x", const(f"{p}_idx", np.array(j, dtype=np.int64))],
                                      [f"{p}_x"], axis=1))
        nodes.append(helper.make_node("Mul", [f"{p}_x", const(f"{p}_scale", m.scaler_scale_.astype(np.float32))],
                                      [f"{p}_xm"]))
        nodes.append(helper.make_node("Add", [f"{p}_xm", const(f"{p}_min", m.scaler_min_.astype(np.float32))],
                                      [f"{p}_xs"]))
        h = f"{p}_xs"
        last = len(m.weights_) - 1
        for k, (w, b) in enumerate(m.weights_):
            nodes.append(helper.make_node("Gemm", [h, const(f"{p}_w{k}", w), const(f"{p}_b{k}", b)],
                                          [f"{p}_g{k}"], transB=1))
            h = f"{p}_g{k}"
            if k < last or final_relu:
                nodes.append(helper.make_node("Relu", [h], [f"{p}_r{k}"]))
                h = f"{p}_r{k}"
        nodes.append(helper.make_node("Sub", [h, f"{p}_xs"], [f"{p}_d"]))
        nodes.append(helper.make_node("Mul", [f"{p}_d", f"{p}_d"], [f"{p}_d2"]))
        nodes.append(helper.make_node("ReduceMean", [f"{p}_d2", const(f"{p}_axes", np.array([1], dtype=np.int64))],
                                      [f"{p}_s"], keepdims=1))
        scores.append(f"{p}_s")
    nodes.append(helper.make_node("Concat", scores, ["score"], axis=1))
    thr = np.array([detector.thresholds_[lb].threshold for lb in limbs], dtype=np.float32)
    nodes.append(helper.make_node("Greater", ["score", const("threshold", thr[None, :])], ["flag"]))
    graph = helper.make_graph(
        nodes, f"limbwatch_{detector.name}",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", len(limbs), C])],
        [helper.make_tensor_value_info("score", TensorProto.FLOAT, ["N", len(limbs)]),
         helper.make_tensor_value_info("flag", TensorProto.BOOL, ["N", len(limbs)])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="limbwatch")
    model.ir_version = min(model.ir_version, 9)
    helper.set_model_props(model, {"limbs": ",".join(lb.name for lb in limbs),
                                   "channels": ",".join(detector.channels_)})
    onnx.checker.check_model(model)
    return model


def onnx_scores(model_bytes: bytes, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(score, flag) of raw samples ``x`` (N, L, C) by onnxruntime on one thread."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(model_bytes, so, providers=["CPUExecutionProvider"])
    score, flag = sess.run(["score", "flag"], {"x": np.ascontiguousarray(x, dtype=np.float32)})
    return score, flag


def check_samples(detector: Detector, n: int = 2048, seed: int = 0) -> np.ndarray:
    """Random raw samples over (a bit beyond) each limb's training range: (n, L, C)."""
    rng = np.random.default_rng(seed)
    out = []
    for lb in detector.limbs_:
        m = detector.models_[lb]
        lo, hi = m.data_min_, m.data_max_
        span = np.where(hi > lo, hi - lo, 1.0)
        out.append(lo - 0.1 * span + rng.random((n, lo.size)) * 1.2 * span)
    return np.stack(out, axis=1)


def export_onnx(detector: Detector, out: str | Path, *, n_check: int = 2048) -> float:
    """Write the ONNX graph to ``out`` after checking it against NumPy; returns the max score difference."""
    model = build_onnx(detector)
    raw = model.SerializeToString()
    x = check_samples(detector, n_check)
    score, _ = onnx_scores(raw, x)
    ref = np.stack([detector.models_[lb].anomaly_score(x[:, j]) for j, lb in enumerate(detector.limbs_)], axis=1)
    err = float(np.max(np.abs(score - ref)))
    scale = float(max(1e-12, np.max(np.abs(ref))))
    if not err <= TOLERANCE * max(1.0, scale):
        raise ModelError(f"{out}: the ONNX export disagrees with NumPy (max score difference {err:.3g}); "
                         f"not written")
    atomic_write_bytes(Path(out), raw)
    return err
