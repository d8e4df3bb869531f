"""The fuzz harness past the text log: every other input limbwatch reads, and the monitor-vs-batch oracle.

Inputs: a ROS 1 ``.bag`` file, a plain ``.mcap`` file, a rosbag2 folder's ``metadata.yaml``, a joint CSV,
a dataset's ``manifest.csv``, a robot profile TOML, and a model folder (``bundle.json``, the weights and
``diagnoser.json``, mutated raw and also re-sealed with a consistent hash so that the checks past the hash
are reached). For every one the oracle is what a user is owed for *any* bytes: a result, or a clear error
of the hierarchy naming the file (:class:`InputError`, exit 2; :class:`ModelError`, exit 3); never another
exception. A result is checked for what it claims (finite values, time order, the profile's channels).

Seeds (valid files) are written once per process by :func:`seeds`; a mutation is a list of edits
(:func:`mutate`) that Hypothesis draws and atheris derives from its bytes, so the two engines share it.
Shared by ``tests/test_fuzz_inputs.py`` (Hypothesis) and ``tests/fuzz/fuzz_inputs.py`` (atheris).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from limbwatch.errors import InputError, LimbwatchError, ModelError

TARGETS = ("bag", "mcap", "rosbag2_metadata", "joint_csv", "manifest", "profile", "bundle_json", "weights",
           "diagnoser_json")
_COUNTER = itertools.count()


# ------------------------------------------------------------------------------ seeds
def _small_trial():
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition

    return synthetic_trial(Condition.LF, seed=3, duration_s=1.5, rest_s=0.3)


@lru_cache(maxsize=None)
def seeds() -> dict[str, bytes]:
    """A valid file of every target (the model folder's from a tiny pca model fitted here, in a second)."""
    from limbwatch.bags import write_joint_bag
    from limbwatch.readers import write_joint_csv

    base = Path(tempfile.mkdtemp(prefix="limbwatch-fuzz-seeds-"))
    trial = _small_trial()
    out: dict[str, bytes] = {}
    out["bag"] = write_joint_bag(trial, base / "t.bag", storage="ros1").read_bytes()
    r2 = write_joint_bag(trial, base / "r2", storage="mcap")
    out["rosbag2_metadata"] = (r2 / "metadata.yaml").read_bytes()
    mcap = next(r2.glob("*.mcap"))
    out["mcap"], out["mcap_name"] = mcap.read_bytes(), mcap.name.encode()  # the name metadata.yaml lists
    write_joint_csv(trial, base / "j.csv", profile="minitaur")
    out["joint_csv"] = (base / "j.csv").read_bytes()
    out["manifest"] = b"file,condition,trial,fault_time_ms\nN/a.txt,N,0,\nLF/b.txt,LF,1,1200.5\n"
    from importlib import resources

    out["profile"] = (resources.files("limbwatch.profiles") / "unitree-go1.toml").read_bytes()
    model = model_seed()
    for name, fname in (("bundle_json", "bundle.json"), ("weights", "weights.safetensors"),
                        ("diagnoser_json", "diagnoser.json")):
        out[name] = (model / fname).read_bytes()
    return out


@lru_cache(maxsize=None)
def model_seed() -> Path:
    """A tiny calibrated pca model folder (synthetic trials; what is fuzzed is its files, not its quality)."""
    from limbwatch.dataset import load_dataset
    from limbwatch.detect import registry
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.detect.bundle import save_bundle
    from limbwatch.detect.features import dataset_features
    from limbwatch.diagnose import Diagnoser
    from limbwatch.limbs import Condition
    from limbwatch.splits import split_trials
    from limbwatch.workflow.model import write_diagnoser

    base = Path(tempfile.mkdtemp(prefix="limbwatch-fuzz-model-"))
    root = write_synthetic_dataset(base / "data", seed=2, duration_s=5.0, trials_per_condition={
        Condition.N: 3, Condition.LF: 3, Condition.RF: 3, Condition.LB: 3, Condition.RB: 3})
    ds = load_dataset(root, cache=False)
    sp = split_trials(ds.labeled(), seed=0)
    tr, va = dataset_features(ds, sp.train), dataset_features(ds, sp.val)
    cls = registry.get_detector_class("pca")
    det = cls(cls.quick_config(seed=0)).fit(tr, va)
    folder = save_bundle(det, base / "model")
    write_diagnoser(folder, Diagnoser(det).fit(tr, val=va))
    return folder


# ------------------------------------------------------------------------------ mutations
def mutate(data: bytes, edits: list[tuple[int, int, bytes]]) -> bytes:
    """Apply ``(kind, position, payload)`` edits: 0 overwrite, 1 insert, 2 delete len(payload)+1 bytes,
    3 truncate at the position, 4 duplicate a slice; positions are taken modulo the length."""
    b = bytearray(data)
    for kind, pos, payload in edits:
        n = len(b)
        p = pos % (n + 1)
        k = kind % 5
        if k == 0:
            b[p:p + len(payload)] = payload
        elif k == 1:
            b[p:p] = payload
        elif k == 2:
            del b[p:p + len(payload) + 1]
        elif k == 3:
            del b[p:]
        else:
            b[p:p] = b[p:p + 1 + len(payload) * 8]
    return bytes(b)


def edits_from_bytes(raw: bytes) -> tuple[str, list[tuple[int, int, bytes]], bool]:
    """atheris's bytes as (target, edits, reseal): what Hypothesis draws, from a flat byte string."""
    if not raw:
        return TARGETS[0], [], False
    target = TARGETS[raw[0] % len(TARGETS)]
    reseal = bool(raw[1] & 1) if len(raw) > 1 else False
    edits = []
    k = 2
    while k + 4 <= len(raw) and len(edits) < 8:
        kind, pos, ln = raw[k], int.from_bytes(raw[k + 1:k + 3], "little"), raw[k + 3] % 16
        payload = raw[k + 4:k + 4 + ln]
        edits.append((kind, pos * 7, payload))
        k += 4 + ln
    return target, edits, reseal


def json_edit(data: bytes, path_seed: int, value) -> bytes:
    """Replace one value of a JSON document (the ``path_seed``-th of its leaves and containers, walked in
    order) by ``value``; the bytes unchanged if they are not JSON."""
    try:
        doc = json.loads(data)
    except ValueError:
        return data
    spots = []

    def walk(node, parent, key):
        spots.append((parent, key))
        if isinstance(node, dict):
            for kk in sorted(node):
                walk(node[kk], node, kk)
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, node, i)

    walk(doc, None, None)
    parent, key = spots[path_seed % len(spots)]
    if parent is None:
        doc = value
    else:
        parent[key] = value
    return (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode()


# ------------------------------------------------------------------------------ oracles
def _named(exc: LimbwatchError, where: Path) -> None:
    assert str(where) in str(exc), f"the error does not name {where}: {exc}"


def _check_trial(trial) -> None:
    for rec in trial.records.values():
        assert np.isfinite(rec.values).all() and np.isfinite(rec.time_ms).all()
        assert (np.diff(rec.time_ms) >= 0).all()
        assert rec.values.shape[1] == len(trial.channels)


def _fresh_dir(tmp: Path) -> Path:
    d = Path(tmp) / f"case{next(_COUNTER)}"
    d.mkdir(parents=True)
    return d


def check_log_file(path: Path) -> object | None:
    """``read_any`` on one file (or bag folder): a Trial whose records are finite and in order, or an
    InputError naming it."""
    from limbwatch.readers import read_any

    try:
        trial = read_any(path)
    except InputError as exc:
        assert exc.exit_code == 2
        _named(exc, path)
        return None
    _check_trial(trial)
    try:
        trial.grid()
    except InputError as exc:
        _named(exc, path)
    return trial


def check_manifest(data: bytes, tmp: Path):
    """``load_dataset`` of a folder with two trial files and this ``manifest.csv``: a dataset whose rows exist,
    or a DatasetError naming the manifest."""
    from limbwatch.dataset import load_dataset
    from limbwatch.logs import write_log

    root = _fresh_dir(tmp)
    for rel in ("N/a.txt", "LF/b.txt"):
        write_log(_small_trial(), root / rel)
    (root / "manifest.csv").write_bytes(data)
    try:
        ds = load_dataset(root, cache=False)
    except InputError as exc:
        _named(exc, root / "manifest.csv")
        return None
    for info in ds.infos:
        assert info.path.exists()
    return ds


def check_profile(data: bytes, tmp: Path):
    """``load_profile`` of a TOML file: a profile (its bag view too) or a ProfileError naming the file."""
    from limbwatch.profiles import load_profile

    path = _fresh_dir(tmp) / "robot.toml"
    path.write_bytes(data)
    try:
        prof = load_profile(str(path))
    except InputError as exc:
        _named(exc, path)
        return None
    assert prof.channels and prof.limbs
    assert prof.motion.channel in {c.name for c in prof.bag_view().channels}
    return prof


def _reseal_json(folder: Path, name: str) -> None:
    """List ``folder/name`` in ``bundle.json`` with its current hash and size, and re-seal ``bundle.json``
    (when it is still a JSON object): the edit a consistent rewriter makes."""
    from limbwatch.detect.bundle import _canonical, _jsonable

    bpath = folder / "bundle.json"
    try:
        meta = json.loads(bpath.read_bytes())
    except ValueError:
        return
    if not isinstance(meta, dict):
        return
    if name != "bundle.json" and isinstance(meta.get("files"), dict):
        raw = (folder / name).read_bytes()
        meta["files"][name] = {"sha256": hashlib.sha256(raw).hexdigest(), "bytes": len(raw)}
    meta.pop("content_sha256", None)
    try:
        meta = json.loads(_canonical(_jsonable(meta)))
    except (TypeError, ValueError):
        return
    meta["content_sha256"] = hashlib.sha256(_canonical(meta)).hexdigest()
    bpath.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")


def check_model_folder(name: str, data: bytes, tmp: Path, *, reseal: bool):
    """A copy of the seed model folder with ``name`` replaced by ``data`` (and, with ``reseal``, listed with a
    consistent hash): ``Model.load`` gives a model that diagnoses a small trial, or a ModelError naming a file
    of the folder."""
    import shutil

    from limbwatch.workflow.model import Model

    folder = _fresh_dir(tmp) / "model"
    shutil.copytree(model_seed(), folder)
    (folder / name).write_bytes(data)
    if reseal:
        _reseal_json(folder, name)
    try:
        model = Model.load(folder)
    except ModelError as exc:
        assert exc.exit_code == 3
        _named(exc, folder)
        return None
    except InputError as exc:  # a config naming a profile or a channel that is not there: still the folder's
        _named(exc, folder)
        return None
    (a,) = model.diagnose([_small_trial()])
    assert a.verdict is not None
    return model


def check_target(target: str, data: bytes, tmp: Path, *, reseal: bool = False):
    """One input of one target through its oracle."""
    d = _fresh_dir(tmp)
    if target == "bag":
        p = d / "t.bag"
        p.write_bytes(data)
        return check_log_file(p)
    if target == "mcap":
        p = d / "t.mcap"
        p.write_bytes(data)
        return check_log_file(p)
    if target == "rosbag2_metadata":
        r2 = d / "r2"
        r2.mkdir()
        (r2 / seeds()["mcap_name"].decode()).write_bytes(seeds()["mcap"])
        (r2 / "metadata.yaml").write_bytes(data)
        return check_log_file(r2)
    if target == "joint_csv":
        p = d / "j.csv"
        p.write_bytes(data)
        return check_log_file(p)
    if target == "manifest":
        return check_manifest(data, d)
    if target == "profile":
        return check_profile(data, d)
    fname = {"bundle_json": "bundle.json", "weights": "weights.safetensors", "diagnoser_json": "diagnoser.json"}
    return check_model_folder(fname[target], data, d, reseal=reseal)


# ------------------------------------------------------------------------------ monitor = batch
def clean_capture(trial) -> bool:
    """The conditions under which the monitor must end on the batch verdict (tests/test_batch_stream_monitor.py's
    docstring): nothing skipped, every record on the grid, every limb present at every tick, and at least the
    monitor's guard window of ticks (30: on a shorter log the monitor may say unknown where ``diagnose`` says N,
    found by this oracle on a one-tick log; not a claim either makes)."""
    r = trial.report
    if r.skipped or r.comment_lines:
        return False
    try:
        g = trial.grid()
    except InputError:
        return False
    return bool(g.n_ticks >= 30 and g.present.all() and g.off_grid == 0 and g.duplicates == 0)


def nothing_to_judge(batch: dict) -> bool:
    """``diagnose`` had no score of any limb (a log shorter than the detector's window): it says ``unknown``,
    while the monitor keeps the ``N`` it started with."""
    return all(v["score"] is None for v in batch["per_limb"].values())


def check_monitor_matches_batch(diagnoser, path: Path, events: list[dict], batch: dict | None) -> bool:
    """On a clean capture the monitor's final verdict is the batch ``diagnose`` verdict. Returns whether the
    oracle applied."""
    from limbwatch.logs import read_log

    if batch is None or any(e["event"] == "sensor_fault" for e in events):
        return False
    if nothing_to_judge(batch):  # a known disagreement (test_fuzz_inputs: xfail, strict)
        return False
    try:
        trial = read_log(path)
    except InputError:
        return False
    if not clean_capture(trial):
        return False
    verdicts = [e for e in events if e["event"] == "verdict"]
    assert verdicts, "a clean capture gave no verdict event"
    assert verdicts[-1]["verdict"] == batch["verdict"], (verdicts[-1], batch["verdict"])
    return True
