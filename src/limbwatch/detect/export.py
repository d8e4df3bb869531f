"""ONNX export of a detector's per-limb scores, for the robot's computer.

One graph for all limbs of a bundle: input ``x`` float32 ``(N, L, C)`` raw samples (limb
axis: the bundle's limbs in :data:`limbwatch.limbs.ARRAY_ORDER`, channels as in
``bundle.json``), outputs ``score`` ``(N, L)`` (limbwatch's score of each limb's sample)
and ``flag`` ``(N, L)`` bool (score > the limb's threshold). Two kinds of model export:

* the per-limb autoencoders (``paper``): the MinMax scaler and the layers, node by node with
  ``onnx.helper`` (no torch needed); the score is the reconstruction error;
* the per-limb isolation forests (``iforest``, the default model): each limb's trees as one
  ``ai.onnx.ml`` ``TreeEnsembleRegressor`` (the operator skl2onnx converts scikit-learn's
  IsolationForest to), built from the trees limbwatch stores (the fitted scikit-learn object is
  not kept: no pickle), whose leaves hold the path length ``depth + c(samples at the leaf)``; the
  score is ``2 ** (-mean path length / c(max_samples))``. Thresholds are stored as the largest
  float32 at or below scikit-learn's float64 split, so a float32 sample takes the same branch.

Every export is checked against limbwatch's own scores with onnxruntime before it is written.
The Diagnoser (the verdict over time) is not part of the graph.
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


def _onnx():
    from limbwatch.errors import require

    require("onnx", "limbwatch export --onnx")
    require("onnxruntime", "limbwatch export --onnx")


def _is_forest(detector: Detector) -> bool:
    ests = getattr(detector, "estimators_", None)
    return bool(ests) and all(hasattr(e, "forest_") for e in ests.values())


def _tree_ensemble(forest, prefix: str, x_name: str, helper) -> tuple[list, str]:
    """(nodes, output name): the mean path length (N, 1) of the samples ``x_name`` (N, C) over ``forest``."""
    feature, threshold, left, right, leaf_adj = (forest.feature, forest.threshold, forest.left, forest.right,
                                                 forest.leaf_adj)
    nt, nn = feature.shape
    a = {k: [] for k in ("treeids", "nodeids", "featureids", "values", "modes", "true", "false")}
    t_tree, t_node, t_w = [], [], []
    for t in range(nt):
        depth = np.zeros(nn)
        reach = np.zeros(nn, bool)
        reach[0] = True
        order = [0]
        for node in order:  # breadth first from the root: each node's depth
            if feature[t, node] >= 0:
                for child in (left[t, node], right[t, node]):
                    depth[child] = depth[node] + 1
                    reach[child] = True
                    order.append(int(child))
        for node in sorted(order):
            a["treeids"].append(t)
            a["nodeids"].append(node)
            if feature[t, node] >= 0:
                th64 = float(threshold[t, node])
                th32 = np.float32(th64)
                if float(th32) > th64:  # x <= th64 for a float32 x is x <= the largest float32 at or below it
                    th32 = np.nextafter(th32, np.float32(-np.inf))
                a["featureids"].append(int(feature[t, node]))
                a["values"].append(float(th32))
                a["modes"].append("BRANCH_LEQ")
                a["true"].append(int(left[t, node]))
                a["false"].append(int(right[t, node]))
            else:
                a["featureids"].append(0)
                a["values"].append(0.0)
                a["modes"].append("LEAF")
                a["true"].append(0)
                a["false"].append(0)
                t_tree.append(t)
                t_node.append(node)
                t_w.append(float(depth[node] + leaf_adj[t, node]))
    out = f"{prefix}_pathsum"
    node = helper.make_node(
        "TreeEnsembleRegressor", [x_name], [out], domain="ai.onnx.ml", n_targets=1, aggregate_function="SUM",
        post_transform="NONE", nodes_treeids=a["treeids"], nodes_nodeids=a["nodeids"],
        nodes_featureids=a["featureids"], nodes_values=a["values"], nodes_modes=a["modes"],
        nodes_truenodeids=a["true"], nodes_falsenodeids=a["false"],
        nodes_hitrates=[1.0] * len(a["nodeids"]), nodes_missing_value_tracks_true=[0] * len(a["nodeids"]),
        target_treeids=t_tree, target_nodeids=t_node, target_ids=[0] * len(t_tree), target_weights=t_w)
    return [node], out


def build_onnx_forest(detector: Detector):
    """The ONNX ``ModelProto`` of a fitted per-limb isolation-forest detector (``iforest``)."""
    _onnx()
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    limbs = list(detector.limbs_)
    C = len(detector.channels_)
    nodes, inits = [], []

    def const(name: str, arr) -> str:
        inits.append(numpy_helper.from_array(np.array(arr, order="C"), name))
        return name

    scores = []
    for j, lb in enumerate(limbs):
        fo = detector.estimators_[lb].forest_
        p = lb.name
        nodes.append(helper.make_node("Gather", ["x", const(f"{p}_idx", np.array(j, dtype=np.int64))],
                                      [f"{p}_x"], axis=1))
        tree_nodes, pathsum = _tree_ensemble(fo, p, f"{p}_x", helper)
        nodes.extend(tree_nodes)
        # score = 2 ** (-(sum / n_trees) / c) = exp(sum * (-ln 2 / (n_trees * c)))
        k = np.array(-np.log(2.0) / (fo.feature.shape[0] * fo.denom), dtype=np.float32)
        nodes.append(helper.make_node("Mul", [pathsum, const(f"{p}_k", k)], [f"{p}_e"]))
        nodes.append(helper.make_node("Exp", [f"{p}_e"], [f"{p}_s"]))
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
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET),
                                                    helper.make_opsetid("ai.onnx.ml", 3)],
                              producer_name="limbwatch")
    model.ir_version = min(model.ir_version, 9)
    helper.set_model_props(model, {"limbs": ",".join(lb.name for lb in limbs),
                                   "channels": ",".join(detector.channels_), "model": detector.name})
    onnx.checker.check_model(model)
    return model


def build_onnx(detector: Detector):
    """The ONNX ``ModelProto`` of a fitted autoencoder or isolation-forest detector."""
    if _is_forest(detector):
        return build_onnx_forest(detector)
    _onnx()
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    models = getattr(detector, "models_", None)
    if not models or not all(hasattr(m, "weights_") for m in models.values()):
        raise ModelError(f"model {detector.name!r}: ONNX export is for the per-limb autoencoders (paper) and "
                         f"isolation forests (iforest, the default), not this model")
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


def _forest_range(forest) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) per feature over the forest's split thresholds (where its trees tell samples apart)."""
    d = int(forest.feature.max(initial=0)) + 1
    lo, hi = np.zeros(d), np.ones(d)
    for f in range(d):
        th = forest.threshold[forest.feature == f]
        if th.size:
            lo[f], hi[f] = float(th.min()), float(th.max())
    return lo, hi


def check_samples(detector: Detector, n: int = 2048, seed: int = 0) -> np.ndarray:
    """Random raw samples over (a bit beyond) each limb's training range: (n, L, C)."""
    rng = np.random.default_rng(seed)
    out = []
    C = len(detector.channels_)
    for lb in detector.limbs_:
        m = detector.models_[lb]
        if hasattr(m, "forest_"):
            lo, hi = _forest_range(m.forest_)
            lo = np.pad(lo, (0, C - lo.size), constant_values=0.0)[:C]
            hi = np.pad(hi, (0, C - hi.size), constant_values=1.0)[:C]
        else:
            lo, hi = m.data_min_, m.data_max_
        span = np.where(hi > lo, hi - lo, 1.0)
        out.append(lo - 0.1 * span + rng.random((n, lo.size)) * 1.2 * span)
    return np.stack(out, axis=1)


def reference_scores(detector: Detector, x: np.ndarray) -> np.ndarray:
    """limbwatch's own scores of raw samples ``x`` (N, L, C): each limb's estimator, as ``score_trial`` uses it."""
    return np.stack([detector.models_[lb].anomaly_score(x[:, j]) for j, lb in enumerate(detector.limbs_)], axis=1)


def export_onnx(detector: Detector, out: str | Path, *, n_check: int = 2048) -> float:
    """Write the ONNX graph to ``out`` after checking it against limbwatch's scores; returns the max difference."""
    model = build_onnx(detector)
    raw = model.SerializeToString()
    x = check_samples(detector, n_check)
    score, _ = onnx_scores(raw, x)
    ref = reference_scores(detector, x)
    err = float(np.max(np.abs(score - ref)))
    scale = float(max(1e-12, np.max(np.abs(ref))))
    if not err <= TOLERANCE * max(1.0, scale):
        raise ModelError(f"{out}: the ONNX export disagrees with limbwatch (max score difference {err:.3g}); "
                         f"not written")
    atomic_write_bytes(Path(out), raw)
    return err
