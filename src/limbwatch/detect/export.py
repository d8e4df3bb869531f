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
  not kept: no pickle), one target per tree whose value is the leaf a sample reaches; each leaf's
  path length ``depth + c(samples at the leaf)`` (float64) is gathered and summed tree after tree
  (``CumSum``), and the score is ``2 ** (-(sum / n_trees) / c(max_samples))``: limbwatch's own
  operations in its order, so the extra output ``score64`` (N, L) float64 is limbwatch's score
  (``Pow`` against the compiled walk's ``exp2``: at most the last bit). Thresholds are stored as
  the largest float32 at or below scikit-learn's float64 split, so a float32 sample takes the
  same branch.

Every export is checked against limbwatch's own scores with onnxruntime before it is written.
The Diagnoser (the verdict over time) is not part of the graph: ``limbwatch export --robot``
writes it beside the graph, for :mod:`limbwatch.diagnose.onboard`.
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


def _tree_ensemble(forest, prefix: str, x_name: str, helper) -> tuple[list, str, np.ndarray]:
    """(nodes, output name, leaf values): the leaf each sample of ``x_name`` (N, C) reaches in each tree of
    ``forest``, as one multi-target ``TreeEnsembleRegressor`` (N, n_trees) whose target ``t`` is tree ``t``'s
    leaf's node number (exact in a float32), and the table (n_trees * n_nodes,) float64 of each node's path
    length ``depth + c(samples at the leaf)`` (limbwatch's own arithmetic: depth as a float64 plus the leaf's
    ``c``)."""
    feature, threshold, left, right, leaf_adj = (forest.feature, forest.threshold, forest.left, forest.right,
                                                 forest.leaf_adj)
    nt, nn = feature.shape
    a = {k: [] for k in ("treeids", "nodeids", "featureids", "values", "modes", "true", "false")}
    t_tree, t_node, t_id, t_w = [], [], [], []
    path = np.zeros((nt, nn), dtype=np.float64)
    for t in range(nt):
        depth = np.zeros(nn)
        order = [0]
        for node in order:  # breadth first from the root: each node's depth
            if feature[t, node] >= 0:
                for child in (left[t, node], right[t, node]):
                    depth[child] = depth[node] + 1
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
                t_id.append(t)
                t_w.append(float(node))
                path[t, node] = depth[node] + leaf_adj[t, node]
    if nn >= 1 << 24:
        raise ModelError(f"iforest: trees of {nn} nodes: more than a float32 leaf number holds")
    out = f"{prefix}_leaf"
    node = helper.make_node(
        "TreeEnsembleRegressor", [x_name], [out], domain="ai.onnx.ml", n_targets=nt, aggregate_function="SUM",
        post_transform="NONE", nodes_treeids=a["treeids"], nodes_nodeids=a["nodeids"],
        nodes_featureids=a["featureids"], nodes_values=a["values"], nodes_modes=a["modes"],
        nodes_truenodeids=a["true"], nodes_falsenodeids=a["false"],
        nodes_hitrates=[1.0] * len(a["nodeids"]), nodes_missing_value_tracks_true=[0] * len(a["nodeids"]),
        target_treeids=t_tree, target_nodeids=t_node, target_ids=t_id, target_weights=t_w)
    return [node], out, path.ravel()


def _graph_tail(detector: Detector, nodes: list, inits: list, scores: list[str], *, ml: bool,
                double: bool = False):
    """The graph's tail, the same for every model: the limbs' ``scores`` (N, 1) each concatenated into ``score``,
    ``flag`` = score > the limb's threshold, the inputs and outputs, the checked ``ModelProto`` (``ml``: the
    ``ai.onnx.ml`` opset, and the model's name in the properties, for the forests; ``double``: the scores are
    float64, given as output ``score64`` too and compared with the threshold in float64, ``score`` their float32)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    limbs = list(detector.limbs_)
    L = len(limbs)
    thr = np.array([detector.thresholds_[lb].threshold for lb in limbs], dtype=np.float64 if double else np.float32)
    inits.append(numpy_helper.from_array(np.array(thr[None, :], order="C"), "threshold"))
    outputs = [helper.make_tensor_value_info("score", TensorProto.FLOAT, ["N", L]),
               helper.make_tensor_value_info("flag", TensorProto.BOOL, ["N", L])]
    if double:
        nodes.append(helper.make_node("Concat", scores, ["score64"], axis=1))
        nodes.append(helper.make_node("Cast", ["score64"], ["score"], to=TensorProto.FLOAT))
        nodes.append(helper.make_node("Greater", ["score64", "threshold"], ["flag"]))
        outputs.append(helper.make_tensor_value_info("score64", TensorProto.DOUBLE, ["N", L]))
    else:
        nodes.append(helper.make_node("Concat", scores, ["score"], axis=1))
        nodes.append(helper.make_node("Greater", ["score", "threshold"], ["flag"]))
    graph = helper.make_graph(
        nodes, f"limbwatch_{detector.name}",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", L, len(detector.channels_)])],
        outputs, inits)
    opsets = [helper.make_opsetid("", OPSET)] + ([helper.make_opsetid("ai.onnx.ml", 3)] if ml else [])
    model = helper.make_model(graph, opset_imports=opsets, producer_name="limbwatch")
    model.ir_version = min(model.ir_version, 9)
    props = {"limbs": ",".join(lb.name for lb in limbs), "channels": ",".join(detector.channels_)}
    if ml:
        props["model"] = detector.name
    helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    return model


def build_onnx_forest(detector: Detector):
    """The ONNX ``ModelProto`` of a fitted per-limb isolation-forest detector (``iforest``).

    Each limb's score is computed in float64 exactly as limbwatch computes it (the leaf of each tree, its path
    length from a float64 table, summed tree after tree by ``CumSum``, then ``2 ** (-(sum / n_trees) / c)``), so
    ``score64`` is limbwatch's score bit for bit; ``score`` is it as float32."""
    _onnx()
    from onnx import TensorProto, helper, numpy_helper

    limbs = list(detector.limbs_)
    nodes, inits = [], []

    def const(name: str, arr) -> str:
        inits.append(numpy_helper.from_array(np.array(arr, order="C"), name))
        return name

    const("two", np.array(2.0))
    const("axis1", np.array(1, dtype=np.int64))
    scores = []
    for j, lb in enumerate(limbs):
        fo = detector.estimators_[lb].forest_
        p = lb.name
        nt, nn = fo.feature.shape
        nodes.append(helper.make_node("Gather", ["x", const(f"{p}_idx", np.array(j, dtype=np.int64))],
                                      [f"{p}_x"], axis=1))
        tree_nodes, leaf, path = _tree_ensemble(fo, p, f"{p}_x", helper)
        nodes.extend(tree_nodes)
        nodes.append(helper.make_node("Cast", [leaf], [f"{p}_leafi"], to=TensorProto.INT64))
        nodes.append(helper.make_node("Add", [f"{p}_leafi", const(f"{p}_row", np.arange(nt, dtype=np.int64) * nn)],
                                      [f"{p}_flat"]))
        nodes.append(helper.make_node("Gather", [const(f"{p}_path", path), f"{p}_flat"], [f"{p}_h"], axis=0))
        nodes.append(helper.make_node("CumSum", [f"{p}_h", "axis1"], [f"{p}_cum"]))  # tree after tree
        nodes.append(helper.make_node("Slice", [f"{p}_cum", const(f"{p}_last", np.array([nt - 1])),
                                                const(f"{p}_end", np.array([nt])), const(f"{p}_ax", np.array([1]))],
                                      [f"{p}_sum"]))
        # 2 ** (-(sum / n_trees) / c), the operations of limbwatch's walk
        nodes.append(helper.make_node("Div", [f"{p}_sum", const(f"{p}_nt", np.array(float(nt)))], [f"{p}_mean"]))
        nodes.append(helper.make_node("Neg", [f"{p}_mean"], [f"{p}_neg"]))
        nodes.append(helper.make_node("Div", [f"{p}_neg", const(f"{p}_c", np.array(float(fo.denom)))], [f"{p}_e"]))
        nodes.append(helper.make_node("Pow", ["two", f"{p}_e"], [f"{p}_s"]))
        scores.append(f"{p}_s")
    return _graph_tail(detector, nodes, inits, scores, ml=True, double=True)


def build_onnx(detector: Detector):
    """The ONNX ``ModelProto`` of a fitted autoencoder or isolation-forest detector."""
    if _is_forest(detector):
        return build_onnx_forest(detector)
    _onnx()
    from onnx import helper, numpy_helper

    models = getattr(detector, "models_", None)
    if not models or not all(hasattr(m, "weights_") for m in models.values()):
        raise ModelError(f"model {detector.name!r}: ONNX export is for the per-limb autoencoders (paper) and "
                         f"isolation forests (iforest, the default), not this model")
    limbs = list(detector.limbs_)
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
    return _graph_tail(detector, nodes, inits, scores, ml=False)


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
