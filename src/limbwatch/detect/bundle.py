"""A trained detector on disk: a folder with ``bundle.json`` and ``weights.safetensors``.

``bundle.json`` holds the format name and version, the model name (a key of the
registry), its config and threshold rule, the limbs and channels, the learned
state that is not an array (thresholds, x, per-epoch losses, the validation
trade-off curves), where the training data came from (a fingerprint: sha256 over
the training files' content hashes and the split seed, plus the content hash of
every file of the training and validation parts) and the sha256 and size of each
weight file. ``content_sha256`` is the sha256 of the rest of ``bundle.json`` in
canonical form, so an edited or damaged ``bundle.json`` is caught too (a check
against accidents and hand edits of one file, not a signature: whoever rewrites
``bundle.json`` and every hash in it consistently makes a different model).

Files added beside the weights after training (the Diagnoser's ``diagnoser.json``)
are listed in ``files`` the same way, by :func:`attach_file`, and read back through
:func:`read_listed_file`: a listed file that is missing, truncated or altered, and a
file of that name that ``bundle.json`` does not list (copied in from another model),
are each a :class:`~limbwatch.errors.ModelError` naming the file. Format version 2
(this one) is the first to list ``diagnoser.json``; version 1 bundles are refused
(retrain).

Arrays go to safetensors (no pickle anywhere; ``torch.load`` is never used). Loading
checks every one of these and raises :class:`~limbwatch.errors.ModelError` naming the
file and the problem. ``bundle.json`` is written last, so a folder without it is not a
bundle.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from limbwatch import __version__
from limbwatch.detect.base import Detector, config_from_dict, config_to_dict
from limbwatch.detect.registry import get_detector_class
from limbwatch.detect.threshold import ThresholdRule
from limbwatch.errors import InputError, ModelError
from limbwatch.fsutil import atomic_write_bytes, atomic_write_text

FORMAT = "limbwatch-detector-bundle"
FORMAT_VERSION = 2  # 2: bundle.json lists diagnoser.json with its hash
BUNDLE_JSON = "bundle.json"
WEIGHTS = "weights.safetensors"


def _canonical(d: Mapping) -> bytes:
    return json.dumps(d, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode()


def _sha256(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


@dataclass
class Bundle:
    """A loaded bundle: the detector and the rest of ``bundle.json``."""

    path: Path
    detector: Detector
    meta: dict = field(default_factory=dict)

    @property
    def data(self) -> dict:
        return self.meta.get("data", {})


def _jsonable(obj: Any) -> Any:
    """NaN/inf become None (JSON has no NaN); tuples become lists; NumPy scalars become Python."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if np.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def save_bundle(detector: Detector, folder: str | Path, *, data: Mapping | None = None) -> Path:
    """Write ``detector`` to ``folder`` (created; an existing bundle there is replaced)."""
    from safetensors.numpy import save as st_save

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError("exists and is not a folder", path=folder)
    if folder.is_dir() and any(folder.iterdir()) and not (folder / BUNDLE_JSON).is_file():
        raise InputError("is a non-empty folder that is not a model bundle; refusing to write into it",
                         path=folder)
    if not detector.is_fitted():
        raise ValueError("the detector is not fitted")
    state, arrays = detector.get_state()
    weights = st_save({k: np.ascontiguousarray(v) for k, v in sorted(arrays.items())},
                      # one key: safetensors writes its metadata map in arbitrary order, and the same
                      # model must give the same bytes
                      metadata={"limbwatch": f"{FORMAT} {FORMAT_VERSION} {detector.name}"})
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "limbwatch_version": __version__,
        "model": detector.name,
        "config": config_to_dict(detector.config),
        "threshold_rule": detector.threshold_rule.to_dict(),
        "state": state,
        "data": dict(data or {}),
        "files": {WEIGHTS: {"sha256": _sha256(weights), "bytes": len(weights)}},
    }
    meta = json.loads(_canonical(_jsonable(meta)))
    meta["content_sha256"] = _sha256(_canonical(meta))
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(folder / WEIGHTS, weights)
    atomic_write_text(folder / BUNDLE_JSON, json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return folder


def read_bundle_json(folder: str | Path) -> dict:
    """``bundle.json`` of ``folder``, checked for format, version and its own content hash."""
    folder = Path(folder)
    path = folder / BUNDLE_JSON
    if not folder.is_dir():
        raise ModelError(f"{folder}: not a folder (a model is a folder with {BUNDLE_JSON})")
    if not path.is_file():
        raise ModelError(f"{path}: missing: {folder} is not a limbwatch model bundle")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ModelError(f"{path}: not UTF-8 text (damaged?)") from None
    except json.JSONDecodeError as exc:
        raise ModelError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}); truncated or damaged?") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ModelError(f"{path}: not a limbwatch model bundle (format {got!r}, expected {FORMAT!r})")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise ModelError(f"{path}: bundle format version {version!r}; this limbwatch ({__version__}) reads "
                         f"version {FORMAT_VERSION} only: retrain the model with this version")
    claimed = meta.pop("content_sha256", None)
    if claimed is None:
        raise ModelError(f"{path}: no content_sha256: not written by limbwatch, or damaged")
    if _sha256(_canonical(meta)) != claimed:
        raise ModelError(f"{path}: content hash mismatch: the file was edited or damaged since it was written")
    return meta


def _seal(meta: dict) -> dict:
    meta = json.loads(_canonical(_jsonable({k: v for k, v in meta.items() if k != "content_sha256"})))
    meta["content_sha256"] = _sha256(_canonical(meta))
    return meta


def attach_file(folder: str | Path, name: str, content: bytes) -> Path:
    """Write ``content`` as ``folder/name`` and list it (sha256, bytes) in ``bundle.json``.

    The file is written first and ``bundle.json`` last (both atomically), so an interrupted
    write leaves a bundle whose listing does not match the file: refused on load, never
    silently used."""
    folder = Path(folder)
    if name in (BUNDLE_JSON, WEIGHTS) or Path(name).name != name:
        raise ValueError(f"cannot attach {name!r}")
    meta = read_bundle_json(folder)
    path = folder / name
    atomic_write_bytes(path, content)
    files = dict(meta.get("files", {}))
    files[name] = {"sha256": _sha256(content), "bytes": len(content)}
    meta["files"] = files
    atomic_write_text(folder / BUNDLE_JSON, json.dumps(_seal(meta), indent=1, sort_keys=True) + "\n")
    return path


def read_listed_file(folder: str | Path, name: str, meta: Mapping | None = None) -> bytes | None:
    """The bytes of ``folder/name`` checked against ``bundle.json``'s listing.

    None when ``bundle.json`` does not list ``name`` and no such file is there; a
    :class:`ModelError` naming the file when it is listed but missing, of another size or
    hash, or present but not listed (not written with this bundle)."""
    folder = Path(folder)
    meta = read_bundle_json(folder) if meta is None else meta
    files = meta.get("files")
    files = files if isinstance(files, Mapping) else {}
    path = folder / name
    expect = files.get(name)
    if expect is None:
        if path.exists():
            raise ModelError(f"{path}: not listed in {folder / BUNDLE_JSON}: it was not written with this model "
                             f"(copied in from another one?); retrain, or remove it")
        return None
    if not path.is_file():
        raise ModelError(f"{path}: missing ({folder / BUNDLE_JSON} lists it): deleted or not copied with the model")
    raw = path.read_bytes()
    if not isinstance(expect, Mapping) or len(raw) != expect.get("bytes") or _sha256(raw) != expect.get("sha256"):
        raise ModelError(f"{path}: sha256 mismatch with {folder / BUNDLE_JSON}: altered, damaged or replaced "
                         f"since the model was written")
    return raw


def load_bundle(folder: str | Path) -> Bundle:
    """Load and check a bundle; any problem is a :class:`ModelError` naming the file."""
    from safetensors import SafetensorError
    from safetensors.numpy import load as st_load

    folder = Path(folder)
    meta = read_bundle_json(folder)
    try:
        cls = get_detector_class(str(meta["model"]))
    except KeyError:
        raise ModelError(f"{folder / BUNDLE_JSON}: no model name") from None
    except InputError:
        raise ModelError(f"{folder / BUNDLE_JSON}: unknown model {meta['model']!r}: made by another "
                         f"limbwatch with other models?") from None
    files = meta.get("files")
    if not isinstance(files, dict) or WEIGHTS not in files:
        raise ModelError(f"{folder / BUNDLE_JSON}: does not list {WEIGHTS}")
    if not isinstance(meta.get("data", {}), dict):  # found by fuzzing a re-sealed bundle.json (issue 32)
        raise ModelError(f"{folder / BUNDLE_JSON}: 'data' is not a JSON object")
    wpath = folder / WEIGHTS
    if not wpath.is_file():
        raise ModelError(f"{wpath}: missing")
    raw = wpath.read_bytes()
    expect = files[WEIGHTS]
    if len(raw) != expect.get("bytes"):
        raise ModelError(f"{wpath}: {len(raw)} bytes, bundle.json says {expect.get('bytes')}: truncated or replaced")
    if _sha256(raw) != expect.get("sha256"):
        raise ModelError(f"{wpath}: sha256 mismatch: tampered with or damaged since it was written")
    try:
        arrays = st_load(raw)
    except (SafetensorError, ValueError, OSError) as exc:
        raise ModelError(f"{wpath}: not a readable safetensors file ({exc})") from None
    config = config_from_dict(cls.config_class, meta.get("config", {}), where=f"{folder / BUNDLE_JSON}: config")
    try:
        rule = ThresholdRule.from_dict(meta["threshold_rule"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{folder / BUNDLE_JSON}: bad threshold_rule ({exc})") from None
    try:
        det = cls.from_state(config, rule, meta.get("state", {}), arrays)
    except ModelError as exc:
        raise ModelError(f"{folder}: {exc}") from None
    return Bundle(path=folder, detector=det, meta=meta)
