"""The model on the robot's computer: the detector as ONNX (run by onnxruntime) and the Diagnoser's own code.

``limbwatch export MODEL --robot OUT`` writes one folder a robot runs without the training stack
(scikit-learn, PyOD, torch, SciPy are not imported):

* ``detector.onnx``: the detector's graph (:mod:`limbwatch.detect.export`): raw samples ``x`` (N, limbs,
  channels) in, each limb's score (``score64``, float64, limbwatch's own score to the last bit or one) and
  flag out;
* ``diagnoser.json``: the Diagnoser's fitted state, the file of the model folder;
* ``robot.json``: what the two are (the model, its limbs, channels and thresholds) and the sha256 and size
  of each; read first, so an altered or foreign file is refused by name.

:func:`load_export` gives an :class:`OnboardModel`: the package's :class:`~limbwatch.diagnose.Diagnoser`
(the same rules, the same code as ``limbwatch diagnose``), fed by :class:`OnnxDetector`, which scores
with onnxruntime what the detector would score. Batch: :meth:`OnboardModel.diagnose` (a log file, a
:class:`~limbwatch.trial.Trial` or its features), the verdict ``limbwatch diagnose`` gives; streaming:
``model.diagnoser.update_one(tick)`` after :meth:`OnboardModel.stream` (the layout of the robot's ticks).
Needs NumPy, Numba (the Diagnoser's per-tick kernels) and onnxruntime (``pip install --no-deps limbwatch``
then ``pip install numpy numba onnxruntime``; reading log files needs pyarrow too).

Only the default model (``iforest``, the per-limb isolation forests) and the study's autoencoders
(``paper``) have a graph.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limbwatch.detect.features import TrialFeatures, channel_indices, features_of
from limbwatch.diagnose.config import DIAGNOSER_JSON
from limbwatch.diagnose.diagnoser import Diagnoser
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.trial import LOG_V1_CHANNELS, MINITAUR_MOTION, Channel, MotionSpec, Trial

FORMAT = "limbwatch-robot-export"
FORMAT_VERSION = 1
MANIFEST = "robot.json"
ONNX_FILE = "detector.onnx"


@dataclass(frozen=True)
class LimbThreshold:
    """A limb's alarm threshold on its score (what the Diagnoser reads of a detector's ``thresholds_``)."""

    threshold: float


class OnnxStream:
    """Per-tick scores by the ONNX graph: the detector's stream scorer (a ``StreamScorer``): ``score(values
    (4, C) rows by limb code, channels in the detector's order, present (4,), gate) -> (4,)``, NaN off the gate
    and where a limb has no record; a non-finite value counts as 0 (as the forests' own stream scorer)."""

    def __init__(self, session, limbs: Sequence[Limb], n_channels: int):
        self._run = session.run
        self._codes = np.asarray([lb.code for lb in limbs], dtype=np.int64)
        self._x = np.zeros((1, len(limbs), n_channels), dtype=np.float32)
        self._feed = {"x": self._x}
        self._out = ["score64"]

    def reset(self) -> None:
        pass

    def score(self, values: np.ndarray, present: np.ndarray, gate: bool) -> np.ndarray:
        out = np.full(len(ARRAY_ORDER), np.nan)
        codes = self._codes
        if not gate or not present[codes].any():
            return out
        x = self._x
        x[0] = values[codes]
        np.nan_to_num(x, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
        s = self._run(self._out, self._feed)[0][0]
        for j, c in enumerate(codes):
            if present[c]:
                out[c] = s[j]
        return out


class OnnxDetector:
    """A detector's scores by its ONNX graph: the part of the detector interface the Diagnoser reads
    (``name``, ``limbs_``, ``channels_``, ``thresholds_``, ``score_trial``, ``stream_scorer``)."""

    def __init__(self, model_bytes: bytes, name: str, limbs: Sequence[Limb], channels: Sequence[str],
                 thresholds: Mapping[Limb, float], *, threads: int = 1):
        from limbwatch.errors import require

        require("onnxruntime", "the exported model (limbwatch.diagnose.onboard)")
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(model_bytes, so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's own errors for a graph it cannot load
            raise ModelError(f"{ONNX_FILE}: onnxruntime cannot load the graph ({exc})") from None
        self.name = name
        self.limbs_ = tuple(limbs)
        self.channels_ = list(channels)
        self.thresholds_ = {lb: LimbThreshold(float(thresholds[lb])) for lb in self.limbs_}
        outs = {o.name for o in self.session.get_outputs()}
        if "score64" not in outs:
            raise ModelError(f"{ONNX_FILE}: the graph has no score64 output (exported by an older limbwatch? "
                             f"export it again)")

    def scores(self, x: np.ndarray) -> np.ndarray:
        """(N, limbs) float64 scores of raw samples ``x`` (N, limbs, channels)."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        if not len(x):
            return np.zeros((0, len(self.limbs_)))
        return self.session.run(["score64"], {"x": x})[0]

    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        """(T, 4) in array order: each limb's score at its in-motion records, NaN elsewhere (the detector's)."""
        f = features
        g = f.grid
        out = np.full((g.n_ticks, len(ARRAY_ORDER)), np.nan)
        masks = [f.limb_mask(lb) for lb in self.limbs_]
        rows = np.zeros(g.n_ticks, dtype=bool)
        for m in masks:
            rows |= m
        if not rows.any():
            return out
        idx = channel_indices(g, self.channels_, where=f.name)
        x = np.zeros((int(rows.sum()), len(self.limbs_), len(idx)), dtype=np.float32)
        for j, (lb, m) in enumerate(zip(self.limbs_, masks, strict=True)):
            if m.any():
                x[m[rows], j] = g.values[m, g.limb_index(lb)][:, idx]
        s = self.scores(x)
        for j, (lb, m) in enumerate(zip(self.limbs_, masks, strict=True)):
            out[m, lb.code] = s[m[rows], j]
        return out

    def stream_scorer(self) -> OnnxStream:
        return OnnxStream(self.session, self.limbs_, len(self.channels_))


class OnboardModel:
    """An exported model loaded: ``detector`` (:class:`OnnxDetector`) and ``diagnoser`` (the package's
    Diagnoser over it). ``profile``: the robot profile log files are read with (as ``Model``'s)."""

    def __init__(self, detector: OnnxDetector, diagnoser: Diagnoser, *, path: Path | None = None, profile=None):
        self.detector = detector
        self.diagnoser = diagnoser
        self.path = path
        self.profile = profile

    @property
    def channels(self) -> list[str]:
        """The channels the detector scores, in its order."""
        return list(self.detector.channels_)

    def features(self, item: str | Path | Trial | TrialFeatures) -> TrialFeatures:
        """The features of a log file (any format limbwatch reads), a :class:`Trial`, or as given."""
        return features_of(item, self.profile)

    def diagnose(self, item: str | Path | Trial | TrialFeatures):
        """The :class:`~limbwatch.diagnose.TrialAssessment` of a whole trial (``limbwatch diagnose``'s)."""
        return self.diagnoser.diagnose_trial(self.features(item))

    def stream(self, channels: Sequence[Channel | str] = LOG_V1_CHANNELS, motion: MotionSpec = MINITAUR_MOTION,
               rate_hz: float = 60.0, *, warm_up: bool = True) -> Diagnoser:
        """Set the layout of the robot's ticks (their channels in order, the motion channel, the rate), compile
        the per-tick kernels (``warm_up``) and return the Diagnoser to call ``update_one(tick)`` on."""
        d = self.diagnoser
        d.set_stream_layout(channels, motion, rate_hz)
        if warm_up:
            d.warm_up()
        d.reset()
        return d


# ----------------------------------------------------------------------------------------------- files
def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_export(detector, diagnoser: Diagnoser, out: str | Path, *, n_check: int = 2048) -> dict:
    """Write the robot's folder ``out`` (see the module doc) from a fitted detector and its calibrated
    Diagnoser; the graph is checked against the detector's scores first (:func:`~limbwatch.detect.export.
    export_onnx`'s check), then the folder is loaded back and its scores compared again. Returns the manifest."""
    from limbwatch.detect.export import TOLERANCE, build_onnx, check_samples, reference_scores
    from limbwatch.diagnose.diagnoser import is_calibrated
    from limbwatch.fsutil import atomic_write_bytes

    if not is_calibrated(diagnoser):
        raise ModelError(f"{out}: the Diagnoser is the uncalibrated defaults: a robot gets a calibrated model "
                         f"(train one, or load the model without --uncalibrated)")
    model = build_onnx(detector)
    if "score64" not in {o.name for o in model.graph.output}:
        raise ModelError(f"model {detector.name!r}: the robot export is for the default model (iforest); "
                         f"its graph has no float64 score")
    raw = model.SerializeToString()
    diag = (json.dumps(diagnoser.to_dict(), indent=1, sort_keys=True) + "\n").encode("utf-8")
    limbs = list(detector.limbs_)
    manifest = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "model": detector.name,
        "limbs": [lb.name for lb in limbs], "channels": list(detector.channels_),
        "thresholds": {lb.name: float(detector.thresholds_[lb].threshold) for lb in limbs},
        "files": {ONNX_FILE: {"sha256": _sha256(raw), "size": len(raw)},
                  DIAGNOSER_JSON: {"sha256": _sha256(diag), "size": len(diag)}},
    }
    onnx_det = _detector(raw, manifest)
    x = check_samples(detector, n_check)
    ref = reference_scores(detector, x)
    err = float(np.max(np.abs(onnx_det.scores(x) - ref)))
    if not err <= TOLERANCE * max(1e-12, float(np.max(np.abs(ref)))):
        raise ModelError(f"{out}: the ONNX graph disagrees with limbwatch (max score difference {err:.3g}); "
                         f"not written")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / ONNX_FILE, raw)
    atomic_write_bytes(out / DIAGNOSER_JSON, diag)
    atomic_write_bytes(out / MANIFEST, (json.dumps(manifest, indent=1) + "\n").encode("utf-8"))  # last
    back = load_export(out)
    err2 = float(np.max(np.abs(back.detector.scores(x) - ref)))
    if err2 != err:
        raise ModelError(f"{out}: the folder read back scores differently ({err2:.3g} against {err:.3g})")
    manifest["max_abs_score_difference"] = err
    return manifest


def _detector(raw: bytes, manifest: Mapping, *, threads: int = 1) -> OnnxDetector:
    limbs = [Limb.parse(n) for n in manifest["limbs"]]
    thr = {Limb.parse(k): float(v) for k, v in manifest["thresholds"].items()}
    if set(thr) != set(limbs):
        raise ValueError("the thresholds are not the limbs'")
    return OnnxDetector(raw, str(manifest["model"]), limbs, [str(c) for c in manifest["channels"]], thr,
                        threads=threads)


def _read_listed(folder: Path, name: str, manifest: Mapping) -> bytes:
    path = folder / name
    try:
        entry = manifest["files"][name]
        want, size = str(entry["sha256"]), int(entry["size"])
    except (KeyError, TypeError, ValueError):
        raise ModelError(f"{folder / MANIFEST}: lists no {name}") from None
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if len(data) != size or _sha256(data) != want:
        raise ModelError(f"{path}: not the file {MANIFEST} lists (sha256 or size differ): altered or from "
                         f"another export")
    return data


def load_export(folder: str | Path, *, profile=None, threads: int = 1) -> OnboardModel:
    """The exported model of ``folder`` (``limbwatch export MODEL --robot``), every file checked against
    ``robot.json``; a missing, altered or foreign file is a :class:`~limbwatch.errors.ModelError` naming it.
    ``threads``: onnxruntime's threads (1: the robot's other work keeps its cores)."""
    folder = Path(folder)
    mpath = folder / MANIFEST
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ModelError(f"{mpath}: cannot read it ({exc.strerror or exc}): not a folder written by "
                         f"`limbwatch export MODEL --robot`") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{mpath}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ModelError(f"{mpath}: not a limbwatch robot export")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ModelError(f"{mpath}: format version {manifest.get('format_version')!r}, expected {FORMAT_VERSION}")
    raw = _read_listed(folder, ONNX_FILE, manifest)
    diag = _read_listed(folder, DIAGNOSER_JSON, manifest)
    try:
        det = _detector(raw, manifest, threads=threads)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ModelError(f"{mpath}: incomplete or malformed ({exc!r})") from None
    try:
        d = json.loads(diag.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{folder / DIAGNOSER_JSON}: not valid JSON ({exc})") from None
    diagnoser = Diagnoser.from_dict(det, d, where=str(folder / DIAGNOSER_JSON))
    return OnboardModel(det, diagnoser, path=folder, profile=profile)


__all__ = ["FORMAT", "MANIFEST", "ONNX_FILE", "LimbThreshold", "OnboardModel", "OnnxDetector", "OnnxStream",
           "load_export", "write_export"]
