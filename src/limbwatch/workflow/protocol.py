"""Generalisation, measured: leave one gait out (``compare --holdout policy``) and ``train --model auto``.

**Three protocols** on a set of test trials, each a detector + Diagnoser fitted on
trials disjoint from the test trials (by trial; by group where stated):

* ``labelled``: fitted on labelled trials (intact and lost-limb) — the detector on the
  intact samples of the fitting part, the Diagnoser's classifier and ``h`` on the
  calibration part (:class:`~limbwatch.diagnose.diagnoser.Diagnoser`);
* ``unlabeled``: fitted on intact trials only — the detector on some, the alarm
  calibrated to a false-alarm target per hour on the others
  (:func:`~limbwatch.diagnose.unlabeled.calibrate_intact`);
* ``zero-shot`` (holdout only): labelled, fitted on the other gaits only.

**Leave one gait out** (:func:`holdout_compare`): for each value ``G`` of the manifest
column (``policy``: the gait), the model for each protocol is *chosen without G's
data* (:func:`choose_model` on the other gaits, out of fold), then on G: (a)
labelled: fitted on half of each condition of G (stratified by condition and
mid-run), tested on the rest; (b) unlabeled: fitted on half of G's intact trials,
tested on the rest of G (the other intact trials and every lost-limb trial); (c)
zero-shot: fitted on the other gaits, tested on all of G; its model is the labelled choice (the
choice is made by the same protocol within each other gait: folds of trials inside a gait). The trial names of every
fitting set are recorded in the result (``fitted_on``) so the absence of G can be
checked.

**Measures** per (G, protocol) (:func:`summarise`): trial verdicts right; lost-limb
trials (whole-trial) flagged (verdict not N) and named right / wrong / ``unknown``;
mid-run losses caught (an alarm after the fault) and the delay; false alarms per hour
of intact motion (the CUSUM re-armed after each).

**Choosing a model** (:func:`choose_model`, behind ``train --model auto``): every
candidate is fitted and tested out of fold — leave one group out when the data has
several groups (gaits), else ``folds`` folds of trials stratified by condition — and
ranked: labelled by (most trial verdicts right, fewest false alarms, fewest missed
mid-run losses, smallest median delay); unlabeled by (most intact/lost decisions
right, fewest false alarms, most limbs named right, smallest median delay).
Deterministic for a seed.
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import time
import zlib
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from limbwatch.dataset import TrialInfo, load_dataset
from limbwatch.detect.features import TrialFeatures, dataset_features
from limbwatch.diagnose.diagnoser import DiagnoserConfig
from limbwatch.diagnose.evaluate import diagnosis_report
from limbwatch.errors import InputError
from limbwatch.splits import split_trials
from limbwatch.workflow.defaults import AUTO_CANDIDATES, DEFAULT_INTACT_ONLY_MODEL, DEFAULT_MODEL
from limbwatch.workflow.model import Model
from limbwatch.workflow.training import fell_over

PROTOCOLS = ("labelled", "unlabeled", "zero-shot")
#: The Diagnoser of the candidates while a model is being chosen (many fits; the chosen one gets the default).
SELECTION_DIAGNOSER = DiagnoserConfig(classifier="linear")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------ splits
def kind_stratum(info: TrialInfo) -> str:
    """The stratum of a split that keeps fault kinds in proportion: condition, mid-run or not, and the fault kind
    (the manifest's ``fault`` column) of a fault trial; data without that column keeps :attr:`TrialInfo.stratum`."""
    kind = (info.meta.get("fault") or "").strip()
    if not kind or info.condition is None or info.condition.is_intact:
        return info.stratum
    return f"{info.stratum}/{kind}"


def stratified_halves(infos: Sequence[TrialInfo], frac: float, seed: int) -> tuple[list[TrialInfo], list[TrialInfo]]:
    """Per stratum (condition, mid-run or not, fault kind: :func:`kind_stratum`): ``round(frac * n)`` trials to
    the first part (at least one when the stratum has two or more, at most n - 1), the rest to the second.
    Seeded, order-independent."""
    groups: dict[str, list[TrialInfo]] = defaultdict(list)
    for i in infos:
        groups[kind_stratum(i)].append(i)
    a, b = [], []
    for key in sorted(groups):
        members = sorted(groups[key], key=lambda i: str(i.path))
        order = np.random.default_rng(np.random.SeedSequence([seed, *key.encode()])).permutation(len(members))
        n = len(members)
        k = int(round(frac * n))
        if n >= 2:
            k = min(max(k, 1), n - 1)
        a += [members[j] for j in order[:k]]
        b += [members[j] for j in order[k:]]
    return a, b


def group_of(info: TrialInfo, by: str) -> str:
    return str(info.meta.get(by, "") or "")


# ------------------------------------------------------------------------------------------ fitting
def fit_labelled(name: str, fit: Sequence[TrialFeatures], cal: Sequence[TrialFeatures], *, seed: int = 0,
                 quick: bool = False, diagnoser=None):
    """(detector, Diagnoser): the detector on ``fit``'s intact samples, the Diagnoser (``diagnoser``: a
    :class:`DiagnoserConfig`, default settings when None) on ``cal`` + ``fit`` (:meth:`Model.fit_features`)."""
    m = Model.fit_features(fit, cal, model=name, seed=seed, quick=quick, diagnoser=diagnoser)
    return m.detector, m.diagnoser


def fit_unlabeled(name: str, fit: Sequence[TrialFeatures], cal: Sequence[TrialFeatures], *, seed: int = 0,
                  quick: bool = False, false_alarms_per_hour: float = 1.0, diagnoser=None):
    """(detector, Diagnoser) from intact trials only: the detector on ``fit``, the alarm on ``cal``
    (``diagnoser``: the :class:`DiagnoserConfig` the intact calibration starts from; defaults when None)."""
    fit = [f for f in fit if f.condition is not None and f.condition.is_intact]
    cal = [f for f in cal if f.condition is not None and f.condition.is_intact]
    if not fit or not cal:
        raise ValueError("the unlabeled protocol needs intact trials to fit and others to calibrate on")
    m = Model.fit_features(fit, cal, model=name, seed=seed, quick=quick, intact_only=True,
                           false_alarms_per_hour=false_alarms_per_hour, diagnoser=diagnoser)
    return m.detector, m.diagnoser


# ------------------------------------------------------------------------------------------ measures
def summarise(det, diag, test: Sequence[TrialFeatures]) -> dict:
    """The protocol's measures on ``test`` (see the module doc)."""
    r = diagnosis_report(det, list(test), diagnoser=diag)
    by_name = {f.name: f for f in test}
    lost = {"n": 0, "flagged": 0, "right": 0, "wrong": 0, "unknown": 0}
    mid = {"n": 0, "caught": 0, "named": 0, "delays_s": []}
    intact = {"n": 0, "clean": 0}
    for t in r["trials"]:
        f = by_name[t["name"]]
        if t["truth"] == "N":
            intact["n"] += 1
            intact["clean"] += int(t["verdict"] == "N" and not t["false_alarms"])
            continue
        if f.info is not None and f.info.is_midrun:
            mid["n"] += 1
            at = t["alarm_time_ms"]
            if t["verdict"] != "N" and at is not None and at >= f.info.fault_time_ms:
                mid["caught"] += 1
                mid["named"] += int(t["verdict"] == t["truth"])
                mid["delays_s"].append((at - f.info.fault_time_ms) / 1000.0)
            continue
        lost["n"] += 1
        v = t["verdict"]
        lost["flagged"] += int(v != "N")
        lost["right"] += int(v == t["truth"])
        lost["unknown"] += int(v == "unknown")
        lost["wrong"] += int(v not in ("N", "unknown", t["truth"]))
    d = np.asarray(mid["delays_s"], float)
    mid["median_delay_s"] = float(np.median(d)) if d.size else None
    mid["max_delay_s"] = float(d.max()) if d.size else None
    fa = r["false_alarms"]
    records = [trial_record(by_name[t["name"]], t) for t in r["trials"]]
    return {"n_trials": r["trial"]["n"], "trial_right": r["trial"]["correct"], "lost": lost, "midrun": mid,
            "intact": intact, "false_alarms": fa["count"], "intact_motion_hours": fa["intact_motion_hours"],
            "false_alarms_per_hour": fa["per_hour"], "h": diag.h_, "detection": diag.detection_,
            "wrong_trials": [(w["name"], w["truth"], w["verdict"]) for w in r["trial"]["wrong"]],
            "trials": records}


def trial_record(f: TrialFeatures, verdict: dict) -> dict:
    """What the pool table needs of one judged trial: its truth (limb, kind, mid-run onset, the weak motor's
    clipped seconds) and the verdict (``verdict``: limb, confidence, alarm time, false alarms)."""
    from limbwatch.diagnose.kind_report import true_label

    info = f.info
    truth = "N" if f.condition is None or f.condition.is_intact else f.condition.value
    limited = (info.meta.get("weak_limited_s") or "").strip() if info is not None else ""
    return {"name": f.name, "truth": truth, "kind": true_label(f)[1] if f.condition is not None else None,
            "fault_time_ms": info.fault_time_ms if info is not None else None,
            "weak_limited_s": float(limited) if limited else None,
            "verdict": verdict["verdict"], "confidence": verdict.get("confidence"),
            "alarm_time_ms": verdict.get("alarm_time_ms"), "false_alarms": int(verdict.get("false_alarms") or 0)}


def add(a: dict | None, b: dict) -> dict:
    """Pool two :func:`summarise` results (counts add; delays concatenate)."""
    if a is None:
        return copy.deepcopy(b)
    out = dict(a)
    for k in ("n_trials", "trial_right", "false_alarms", "intact_motion_hours"):
        out[k] = a[k] + b[k]
    out["lost"] = {k: a["lost"][k] + b["lost"][k] for k in a["lost"]}
    out["intact"] = {k: a["intact"][k] + b["intact"][k] for k in a["intact"]}
    m = {k: a["midrun"][k] + b["midrun"][k] for k in ("n", "caught", "named")}
    m["delays_s"] = a["midrun"]["delays_s"] + b["midrun"]["delays_s"]
    d = np.asarray(m["delays_s"], float)
    m["median_delay_s"] = float(np.median(d)) if d.size else None
    m["max_delay_s"] = float(d.max()) if d.size else None
    out["midrun"] = m
    out["false_alarms_per_hour"] = out["false_alarms"] / out["intact_motion_hours"] if out["intact_motion_hours"] else None
    out["wrong_trials"] = a["wrong_trials"] + b["wrong_trials"]
    out["trials"] = a.get("trials", []) + b.get("trials", [])
    return out


def detection_right(s: dict) -> int:
    """Intact/lost decisions right: intact trials without alarm, lost-limb trials flagged, mid-run losses caught."""
    return s["intact"]["clean"] + s["lost"]["flagged"] + s["midrun"]["caught"]


def rank_key(s: dict, mode: str) -> tuple:
    md = s["midrun"]["median_delay_s"]
    md = 1e9 if md is None else md
    missed = s["midrun"]["n"] - (s["midrun"]["named"] if mode == "labelled" else s["midrun"]["caught"])
    if mode == "labelled":
        return (-s["trial_right"], s["false_alarms"], missed, md)
    return (-detection_right(s), s["false_alarms"], -(s["lost"]["right"] + s["midrun"]["named"]), md)


# ------------------------------------------------------------------------------------------ choice
def _trial_folds(infos: Sequence[TrialInfo], folds: int, seed: int) -> list[tuple[list, list]]:
    """``folds`` (train, test) pairs of trials, stratified by condition (and mid-run or not)."""
    strata: dict[str, list[TrialInfo]] = defaultdict(list)
    for i in infos:
        strata[i.stratum].append(i)
    fold_of = {}
    for key in sorted(strata):
        members = sorted(strata[key], key=lambda i: str(i.path))
        order = np.random.default_rng(np.random.SeedSequence([seed, 7, *key.encode()])).permutation(len(members))
        for r, j in enumerate(order):
            fold_of[members[j]] = r % folds
    return [([i for i in infos if fold_of[i] != q], [i for i in infos if fold_of[i] == q]) for q in range(folds)]


def fold_plan(infos: Sequence[TrialInfo], *, scheme: str = "auto", by: str | None = "policy", folds: int = 3,
              seed: int = 0) -> tuple[str, list[tuple[list, list]]]:
    """(description, [(train, test), ...]) of an out-of-fold scheme:

    * ``across``: leave one ``by`` group out (how a model does on a gait it never saw);
    * ``within``: ``folds`` folds of trials inside each group, pooled over the groups (how a model
      does when trained on the gait it is used on);
    * ``auto``: ``across`` when the trials have two or more groups, else folds of trials.
    """
    infos = sorted(infos, key=lambda i: str(i.path))
    groups = sorted({group_of(i, by) for i in infos}) if by else [""]
    if scheme == "auto":
        scheme = "across" if len(groups) >= 2 else "within"
    if scheme == "across" and len(groups) >= 2:
        return (f"leave one {by} out ({', '.join(groups)})",
                [([i for i in infos if group_of(i, by) != g], [i for i in infos if group_of(i, by) == g])
                 for g in groups])
    plan = []
    for g in groups:
        members = [i for i in infos if not by or group_of(i, by) == g]
        plan += _trial_folds(members, folds, seed)
    where = f" within each {by} ({', '.join(groups)})" if by and len(groups) >= 2 else ""
    return f"{folds} folds of trials{where}, stratified by condition", plan


def choose_model(feats: dict[TrialInfo, TrialFeatures], candidates: Sequence[str] = AUTO_CANDIDATES, *,
                 mode: str = "labelled", seed: int = 0, quick: bool = False, by: str | None = "policy",
                 scheme: str = "auto", folds: int = 3, false_alarms_per_hour: float = 1.0,
                 cache: dict | None = None, diagnoser: DiagnoserConfig | None = None,
                 log: Callable[[str], None] = _log) -> dict:
    """Fit and test every candidate out of fold on ``feats`` (:func:`fold_plan`); the best and why.

    Candidates are fitted with ``diagnoser``'s settings (the defaults when None) but the Diagnoser's linear
    classifier (``classifier="linear"``): the choice runs many fits; the model chosen is then fitted with
    the settings given."""
    selection = SELECTION_DIAGNOSER if diagnoser is None else dataclasses.replace(diagnoser, classifier="linear")
    desc, plan = fold_plan(list(feats), scheme=scheme, by=by, folds=folds, seed=seed)
    table = []
    for name in candidates:
        pooled = None
        err = None
        for train, test in plan:
            if not test or not train:
                continue
            # the fold's own seed and memo key: the same fold gives the same result in every call
            key = (name, mode, quick, seed, false_alarms_per_hour, repr(diagnoser), tuple(sorted(i.name for i in train)),
                   tuple(sorted(i.name for i in test)))
            q = zlib.crc32("\n".join(key[-1]).encode()) % 1000
            if cache is not None and key in cache:
                if isinstance(cache[key], str):
                    err = cache[key]
                else:
                    pooled = add(pooled, cache[key])
                continue
            try:
                if mode == "labelled":
                    fit, cal = stratified_halves(train, 0.7, seed + q)
                    det, diag = fit_labelled(name, [feats[i] for i in fit], [feats[i] for i in cal], seed=seed,
                                             quick=quick, diagnoser=selection)
                else:
                    intact = [i for i in train if i.condition.is_intact]
                    fit, cal = stratified_halves(intact, 0.5, seed + q)
                    det, diag = fit_unlabeled(name, [feats[i] for i in fit], [feats[i] for i in cal], seed=seed,
                                              quick=quick, false_alarms_per_hour=false_alarms_per_hour,
                                              diagnoser=diagnoser)
            except ValueError as exc:  # this fold's training part cannot fit the candidate
                err = str(exc)
                if cache is not None:
                    cache[key] = err
                continue
            res = summarise(det, diag, [feats[i] for i in test])
            if cache is not None:
                cache[key] = res
            pooled = add(pooled, res)
        if pooled is None:
            table.append({"model": name, "error": err or "no fold to test on"})
            log(f"auto: {name}: cannot be fitted out of fold ({err})")
            continue
        pooled["key"] = list(rank_key(pooled, mode))
        table.append({"model": name, **pooled})
        log(f"auto: {name}: {describe(pooled, mode)}")
    ok = [r for r in table if "error" not in r]
    if not ok:
        raise InputError("no candidate model could be fitted out of fold (too few trials?)")
    best = min(ok, key=lambda r: tuple(r["key"]))
    return {"best": best["model"], "mode": mode, "scheme": desc, "candidates": list(candidates),
            "rank_rule": RANK_RULES[mode], "table": table}


def defaults_chooser(feats: dict, candidates: Sequence[str] = (), *, mode: str = "labelled", **_kw) -> dict:
    """No choice: today's default of each mode (``train``: :data:`DEFAULT_MODEL`; ``train --intact-only``:
    :data:`DEFAULT_INTACT_ONLY_MODEL`), as :func:`choose_model` reports a choice (``compare --choice defaults``:
    the defaults judged by the protocol without the cost of choosing; they were chosen long ago, on the Minitaur)."""
    best = DEFAULT_MODEL if mode == "labelled" else DEFAULT_INTACT_ONLY_MODEL
    return {"best": best, "mode": mode, "scheme": "no choice (today's default)", "candidates": [best],
            "rank_rule": "none: today's default", "table": [{"model": best}]}


RANK_RULES = {
    "labelled": "most trial verdicts right, fewest false alarms, fewest missed mid-run losses, smallest median delay",
    "unlabeled": "most intact/lost decisions right, fewest false alarms, most limbs named right, smallest median delay",
}


def describe(s: dict, mode: str) -> str:
    md = s["midrun"]["median_delay_s"]
    fah = s["false_alarms_per_hour"]
    head = (f"{s['trial_right']}/{s['n_trials']} verdicts right" if mode == "labelled" else
            f"{detection_right(s)}/{s['n_trials']} intact/lost right")
    return (f"{head}; lost limbs flagged {s['lost']['flagged']}/{s['lost']['n']} (named {s['lost']['right']}, "
            f"wrong {s['lost']['wrong']}, unknown {s['lost']['unknown']}); mid-run caught "
            f"{s['midrun']['caught']}/{s['midrun']['n']} (named {s['midrun']['named']}), median delay "
            f"{'-' if md is None else f'{md:.2f} s'}; false alarms {s['false_alarms']} "
            f"({'-' if fah is None else f'{fah:.1f}'}/h)")


# ------------------------------------------------------------------------------------------ holdout
def _load_groups(data: Path, by: str, protocols: Sequence[str]) -> tuple[list[TrialInfo], list[str], Callable]:
    """(labelled trials sorted by path, the groups of ``by``, a loader of the features); the checks of the
    holdout's input. ``data``: one dataset, or a robot pool (:mod:`limbwatch.workflow.pool`)."""
    labeled, gaits, load, _ = _load_units(data, by, protocols)
    return labeled, gaits, load


def _load_units(data: Path, by: str, protocols: Sequence[str], robots: Sequence[str] | None = None):
    """As :func:`_load_groups`, and the column the model choice's folds run within (``by`` itself for one
    dataset; in a pool the robot, or robot/controller when ``by`` is not the robot)."""
    from limbwatch.workflow.pool import CELL, is_pool, load_pool

    pool = is_pool(data)
    ds = load_pool(data, robots=list(robots) if robots else None) if pool else load_dataset(data)
    labeled = sorted(ds.labeled(), key=lambda i: str(i.path))
    if not labeled:
        raise InputError("no labelled trial: the holdout protocol needs conditions (manifest.csv)", path=data)
    gaits = sorted({group_of(i, by) for i in labeled})
    if len(gaits) < 2 or "" in gaits:
        raise InputError(f"--holdout {by}: the manifest's {by!r} column must name at least two groups for every "
                         f"trial (found {gaits})", path=data)
    bad = [p for p in protocols if p not in PROTOCOLS]
    if bad:
        raise InputError(f"unknown protocol(s) {bad}; choose from {', '.join(PROTOCOLS)}")
    cell = by
    if pool:
        cell = CELL
        for i in labeled:  # the pool made these dicts; the choice's folds stay inside one robot (one layout)
            i.meta[CELL] = i.meta["robot"] if by == "robot" else f"{i.meta['robot']}/{group_of(i, by)}"
    return labeled, gaits, lambda: dict(zip(labeled, dataset_features(ds, labeled), strict=True)), cell


def _holdout_parts(proto: str, own: list[TrialInfo], others: list[TrialInfo], seed: int,
                   hour: Sequence[TrialInfo] = ()) -> tuple[list, list, list]:
    """(fit, calibration, test) trials of one protocol on the held-out group ``own`` (see the module doc).
    ``hour``: the held-out robot's own intact-hour trials given to calibration (:func:`split_hours`), split
    between fit and calibration as its other trials are (labelled 60:40, unlabeled 50:50; zero-shot: none)."""
    if proto == "labelled":
        train, test = stratified_halves(own, 0.5, seed)
        fit, cal = stratified_halves(train, 0.6, seed + 1)
        if hour:
            hf, hc = stratified_halves(list(hour), 0.6, seed + 2)
            fit, cal = fit + hf, cal + hc
    elif proto == "unlabeled":
        intact = [i for i in own if i.condition.is_intact]
        train, _ = stratified_halves(intact, 0.5, seed)
        test = [i for i in own if i not in train]
        fit, cal = stratified_halves(train, 0.5, seed + 1)
        if hour:
            hf, hc = stratified_halves(list(hour), 0.5, seed + 2)
            fit, cal = fit + hf, cal + hc
    else:
        test = own
        fit, cal = stratified_halves(others, 0.7, seed + 1)
    return fit, cal, test


def split_hours(hours, robots: Sequence[str], frac: float, seed: int) -> tuple[dict, dict, set[str]]:
    """The user's hour of intact logs, in part given to calibration: per robot of ``robots`` with an hour in
    ``hours``, ``round(frac * n)`` of its intact trials (seeded, by trial: :func:`stratified_halves`).

    (features by TrialInfo of the calibration part, TrialInfos by robot, names of the calibration trials): the
    names are what :func:`judge_hours` then skips, so no trial is both fitted on and judged. The calibration
    trials are renamed ``ROBOT/hour/ID`` (an hour's trial ids restart at 0, as the pool's do)."""
    import dataclasses

    from limbwatch.workflow.pool import load_pool

    have = sorted(r for r in robots if (Path(hours) / r / "manifest.csv").is_file())
    feats: dict = {}
    by_robot: dict[str, list] = {}
    names: set[str] = set()
    if not have:
        return feats, by_robot, names
    ds = load_pool(hours, robots=have)
    for r in have:
        intact = [i for i in ds.infos if i.meta["robot"] == r and i.condition is not None and i.condition.is_intact]
        cal, _ = stratified_halves(intact, frac, seed + 17)
        cal = sorted(cal, key=lambda i: i.name)
        names |= {i.name for i in cal}
        cal = [dataclasses.replace(i, trial_id=f"{r}/hour/{i.name[len(r) + 1:]}") for i in cal]
        by_robot[r] = cal
        for i, f in zip(cal, dataset_features(ds, cal), strict=True):
            feats[i] = f
    return feats, by_robot, names


def _holdout_row(g: str, proto: str, choice: dict, feats: dict, own: list, others: list, *, by: str, seed: int,
                 quick: bool, false_alarms_per_hour: float, diagnoser, log: Callable[[str], None],
                 fitted: dict | None = None, hour: Sequence[TrialInfo] = ()) -> dict:
    """One (held-out group, protocol) row: the chosen model fitted without the test trials, then measured.
    ``fitted``: when given, gets the fitted (detector, Diagnoser) under ``"model"``; ``hour``: intact-hour
    trials of the held-out robot given to calibration (:func:`_holdout_parts`)."""
    name = choice["best"]
    fit, cal, test = _holdout_parts(proto, own, others, seed, hour)
    fit = [i for i in fit if not fell_over(feats[i])]  # what the fit leaves out anyway, said in ``fitted_on``
    cal = [i for i in cal if not fell_over(feats[i])]
    ff, fc = [feats[i] for i in fit], [feats[i] for i in cal]
    try:
        if proto == "unlabeled":
            det, diag = fit_unlabeled(name, ff, fc, seed=seed, quick=quick, false_alarms_per_hour=false_alarms_per_hour,
                                      diagnoser=diagnoser)
        else:
            det, diag = fit_labelled(name, ff, fc, seed=seed, quick=quick, diagnoser=diagnoser)
    except ValueError as exc:
        log(f"holdout: {g} / {proto}: cannot fit {name}: {exc}")
        return {"holdout": g, "protocol": proto, "model": name, "error": str(exc)}
    if fitted is not None:
        fitted["model"] = (det, diag)
    s = summarise(det, diag, [feats[i] for i in test])
    log(f"holdout: {g} / {proto} ({name}): {describe(s, 'unlabeled' if proto == 'unlabeled' else 'labelled')}")
    return {"holdout": g, "protocol": proto, "model": name,
            "model_chosen_by": choice["scheme"] + " on the other " + by + "s",
            "choice": [{k: r.get(k) for k in ("model", "key", "error")} for r in choice["table"]],
            "fitted_on": sorted(feats[i].name for i in fit) + sorted(feats[i].name for i in cal),
            "tested_on": sorted(feats[i].name for i in test), **s}


def _reference_row(proto: str, feats: dict, own: list, others: list, seed: int, log: Callable[[str], None],
                   fitted: dict | None = None, hour: Sequence[TrialInfo] = ()) -> dict:
    """The reference row (:mod:`limbwatch.workflow.reference`) on the same (fit, calibration, test) trials:
    the Ledoit-Wolf distance for ``unlabeled``, the forest (on fit + calibration) otherwise."""
    from limbwatch.workflow.reference import ForestReference, MahalanobisReference, ReferenceConfig

    fit, cal, test = _holdout_parts(proto, own, others, seed, hour)
    fit = [i for i in fit if not fell_over(feats[i])]  # as limbwatch's fits (:func:`~.training.fit_pair`)
    cal = [i for i in cal if not fell_over(feats[i])]
    cfg = ReferenceConfig(seed=seed)
    try:
        if proto == "unlabeled":
            ref = MahalanobisReference(cfg).fit([feats[i] for i in fit], [feats[i] for i in cal])
        else:
            ref = ForestReference(cfg).fit([feats[i] for i in fit] + [feats[i] for i in cal])
    except ValueError as exc:
        return {"model": "reference", "error": str(exc)}
    if fitted is not None:
        fitted["reference"] = ref
    records, ticks, fa, rate = [], 0, 0, 60.0
    for i in test:
        f = feats[i]
        v = ref.judge(f)
        records.append(trial_record(f, v))
        ticks += v["intact_motion_ticks"]
        fa += v["false_alarms"]
        rate = v["rate_hz"]
    hours = ticks / rate / 3600.0
    log(f"holdout: reference / {proto}: {sum(r['verdict'] == r['truth'] for r in records)}/{len(records)} verdicts right")
    return {"model": "window-ledoit-wolf" if proto == "unlabeled" else "window-forest",
            "fitted_on": sorted(feats[i].name for i in fit) + sorted(feats[i].name for i in cal),
            "tested_on": sorted(feats[i].name for i in test), "trials": records, "false_alarms": fa,
            "intact_motion_hours": hours, "false_alarms_per_hour": fa / hours if hours else None,
            "rule": ("alarm: 2 consecutive 1 s windows (hop 0.25 s) whose Ledoit-Wolf squared Mahalanobis distance "
                     "exceeds the largest one over the intact calibration trials' windows; limb: the largest "
                     "per-limb distance over its own level" if proto == "unlabeled" else
                     "alarm: 2 consecutive 1 s windows (hop 0.25 s) whose most probable forest class is the same "
                     "limb; confidence: the forest's mean probability of it")}


def _hour_false_alarms(det, diag, f: TrialFeatures) -> tuple[int, int]:
    """(false alarms, intact motion ticks) of limbwatch's model on one intact trial (CUSUM re-armed)."""
    from limbwatch.detect.features import STATE_INDEX
    from limbwatch.limbs import Condition

    n_idx = STATE_INDEX[Condition.N]
    scores, gate = diag.trial_scores(f)
    alarms = diag.alarm_ticks(f, scores, gate)
    st = f.state
    intact = f.motion & (st == n_idx)
    return sum(1 for k in alarms if st[k] == n_idx), int(intact.sum())


def judge_hours(hours, units: dict, by: str = "robot", log: Callable[[str], None] = _log,
                skip: frozenset[str] | set[str] = frozenset()) -> dict:
    """False alarms per hour of every fitted model on the intact hours (never seen by any choice or fit).

    ``hours``: a robot pool of intact trials (one subfolder per robot, as the pool's); ``units``: per robot,
    a list of (row, fitted) with ``fitted`` {"model": (detector, Diagnoser), "reference": ...}. Each hour trial
    is loaded once and judged by every model of its robot whose row holds out the trial's ``by`` group (its
    robot; with ``by="controller"``, its controller); the trials named in ``skip`` (given to calibration:
    :func:`split_hours`) are not judged. Adds ``hour`` to each row (and its reference)."""
    from limbwatch.detect.features import trial_features
    from limbwatch.workflow.pool import load_pool

    have = sorted(r for r in units if (Path(hours) / r / "manifest.csv").is_file())
    if not have:  # no intact hour for these robots: their rows say so ("–"), the run is not lost
        log(f"holdout: no intact hours in {hours} for {', '.join(sorted(units))}")
        return units
    ds = load_pool(hours, robots=have)
    acc: dict[int, dict] = {}  # per judged model (its row or reference row): the hour's counts so far
    for info in sorted(ds.infos, key=lambda i: i.name):
        if info.condition is None or not info.condition.is_intact or info.name in skip:
            continue
        robot = info.meta["robot"]
        f = trial_features(ds.load(info), info)
        ds._memo.clear()
        fell = str(info.meta.get("upright", "")).strip() == "0"  # the robot fell: counted, and said apart
        for row, fitted in units.get(robot, []):
            if group_of(info, by) != row["holdout"]:
                continue
            for key, target in (("model", row), ("reference", row.get("reference"))):
                if key not in fitted or target is None:
                    continue
                if key == "model":
                    fa, ticks = _hour_false_alarms(*fitted["model"], f)
                else:
                    v = fitted["reference"].judge(f)
                    fa, ticks = v["false_alarms"], v["intact_motion_ticks"]
                a = acc.setdefault(id(target), {"target": target, "rate": f.grid.rate_hz or 60.0, "ticks": 0,
                                                "trials": 0, "false_alarms": 0, "alarmed_trials": [],
                                                "fallen_trials": 0, "false_alarms_in_falls": 0})
                a["false_alarms"] += fa
                a["ticks"] += ticks
                a["trials"] += 1
                if fa:
                    a["alarmed_trials"].append(f.name)
                if fell:
                    a["fallen_trials"] += 1
                    a["false_alarms_in_falls"] += fa
    for a in acc.values():
        h = a["ticks"] / a["rate"] / 3600.0
        a["target"]["hour"] = {"trials": a["trials"], "intact_motion_hours": h, "false_alarms": a["false_alarms"],
                               "false_alarms_per_hour": a["false_alarms"] / h if h else None,
                               "alarmed_trials": a["alarmed_trials"], "fallen_trials": a["fallen_trials"],
                               "false_alarms_in_falls": a["false_alarms_in_falls"]}
    log(f"holdout: intact hours judged ({len(acc)} models)")
    return units


def holdout_compare(data, *, by: str = "policy", candidates: Sequence[str] = AUTO_CANDIDATES, seed: int = 0,
                    quick: bool = False, false_alarms_per_hour: float = 1.0, protocols: Sequence[str] = PROTOCOLS,
                    diagnoser=None, chooser: Callable = None, folds: int = 3, reference: bool = False,
                    intact_hours=None, robots: Sequence[str] | None = None, held_out: Sequence[str] | None = None,
                    hours_to_calibration: float = 0.0, log: Callable[[str], None] = _log) -> dict:
    """Leave one group out (see the module doc). JSON-able; deterministic for a seed.

    ``data``: one dataset (``by`` a manifest column, e.g. ``policy``) or a robot pool
    (:mod:`limbwatch.workflow.pool`; ``by`` ``robot`` or ``controller``). In a pool a held-out group is judged
    per robot (a unit: the group's trials of one robot); the choice's folds stay inside one robot (and
    controller); zero-shot fits on the other groups' trials *of the same layout* (limbs and channel names,
    :func:`~limbwatch.workflow.pool.layout`) and is ``n/a`` (a row with ``error``) when there are none.

    ``diagnoser``: the :class:`DiagnoserConfig` of every fit (the choice's with the linear classifier;
    default settings when None); ``chooser``: the model choice (default :func:`choose_model`);
    ``reference``: add the reference row (:mod:`limbwatch.workflow.reference`) on the same splits;
    ``intact_hours``: a pool of intact trials per robot (same subfolder names), judged by every fitted model
    for false alarms per hour (:func:`judge_hours`); ``robots``: only these robots of a pool; ``held_out``:
    hold out only these groups (the others still serve the choices and zero-shot fits: a run split in parts
    gives the rows of one whole run); ``hours_to_calibration``: with ``by="robot"``, this share of the held-out
    robot's intact hour (by trial, seeded: :func:`split_hours`) joins its labelled and unlabeled fitting trials,
    as the hour of intact logs a user brings, and only the rest of the hour is judged (0: the hour is judged
    whole and fits nothing; zero-shot rows never get it)."""
    from limbwatch.workflow.pool import layout

    chooser = chooser or choose_model
    cache: dict = {}  # a gait's within-gait folds are the same whichever other gait is held out
    data = Path(data)
    if hours_to_calibration:
        if not 0.0 < hours_to_calibration < 1.0:
            raise InputError(f"the share of the intact hours given to calibration must be in (0, 1), got "
                             f"{hours_to_calibration}")
        if intact_hours is None or by != "robot":
            raise InputError("giving part of the intact hours to calibration needs --intact-hours and the pool "
                             "held out by robot", path=data)
    labeled, gaits, load, cell = _load_units(data, by, protocols, robots)
    pooled = cell != by
    t0 = time.perf_counter()
    feats = load()
    log(f"holdout: {len(labeled)} trials, {by}s {', '.join(gaits)}; loaded in {time.perf_counter() - t0:.1f} s")
    hour_cal: dict[str, list] = {}
    skip: set[str] = set()
    if hours_to_calibration:
        if not pooled:
            raise InputError("giving part of the intact hours to calibration needs a robot pool", path=data)
        t0 = time.perf_counter()
        hf, hour_cal, skip = split_hours(intact_hours, sorted({i.meta["robot"] for i in labeled}),
                                         hours_to_calibration, seed)
        feats.update(hf)
        log(f"holdout: {len(skip)} intact-hour trials given to calibration "
            f"({', '.join(f'{r} {len(v)}' for r, v in sorted(hour_cal.items()))}); loaded in "
            f"{time.perf_counter() - t0:.1f} s")
    modes = [m for m in ("labelled", "unlabeled")  # chosen by the same protocol, within each other gait
             if (m == "labelled" and {"labelled", "zero-shot"} & set(protocols))
             or (m == "unlabeled" and "unlabeled" in protocols)]
    rows = []
    hour_units: dict[str, list] = defaultdict(list)
    choices = {}
    if held_out:
        unknown = sorted(set(held_out) - set(gaits))
        if unknown:
            raise InputError(f"--held-out {unknown}: not a {by} of the data (it has {', '.join(gaits)})", path=data)
    for g in gaits:
        if held_out and g not in held_out:
            continue
        members = [i for i in labeled if group_of(i, by) == g]
        others = [i for i in labeled if group_of(i, by) != g]
        of = {i: feats[i] for i in others}
        log(f"holdout: {by} {g}: choosing the models on the other {len(others)} trials")
        choice = {mode: chooser(of, candidates, mode=mode, seed=seed, quick=quick, by=cell, scheme="within",
                                folds=folds, false_alarms_per_hour=false_alarms_per_hour, cache=cache,
                                diagnoser=diagnoser, log=log)
                  for mode in modes}
        choices[g] = {mode: {"best": c["best"], "scheme": c["scheme"], "rank_rule": c["rank_rule"],
                             "table": [{k: r.get(k) for k in ("model", "key", "error")} for r in c["table"]],
                             "chosen_on": sorted({group_of(i, cell) for i in of})} for mode, c in choice.items()}
        units = sorted({i.meta["robot"] for i in members}) if pooled else [None]
        for robot in units:
            own = [i for i in members if robot is None or i.meta["robot"] == robot]
            lay = layout(feats[own[0]])
            same = [i for i in others if layout(feats[i]) == lay]
            for proto in protocols:
                if proto == "zero-shot" and not same:
                    rows.append({"holdout": g, "robot": robot, "protocol": proto, "model": choice["labelled"]["best"],
                                 "error": "n/a: no other " + by + " has this layout " + f"({len(lay[1])} channels: "
                                          f"{', '.join(lay[1])})"})
                    continue
                fitted: dict = {}
                hour = hour_cal.get(robot, []) if proto != "zero-shot" else []
                row = _holdout_row(g, proto, choice["unlabeled" if proto == "unlabeled" else "labelled"], feats,
                                   own, same, by=by, seed=seed, quick=quick,
                                   false_alarms_per_hour=false_alarms_per_hour, diagnoser=diagnoser, log=log,
                                   fitted=fitted, hour=hour)
                if robot is not None:
                    row["robot"] = robot
                if reference and "error" not in row:
                    row["reference"] = _reference_row(proto, feats, own, same, seed, log, fitted, hour)
                rows.append(row)
                if "error" not in row:
                    hour_units[robot or ""].append((row, fitted))
    if intact_hours is not None:
        if not pooled:
            raise InputError("--intact-hours needs a robot pool as DATA", path=data)
        judge_hours(intact_hours, hour_units, by=by, log=log, skip=skip)
    return {"data": str(data), "by": by, "groups": gaits, "seed": seed, "quick": quick, "folds": folds,
            "hours_to_calibration": hours_to_calibration,
            "hour_calibration_trials": {r: sorted(i.name for i in v) for r, v in sorted(hour_cal.items())},
            "false_alarms_per_hour_target": false_alarms_per_hour, "candidates": list(candidates),
            "held_out": list(held_out) if held_out else list(gaits), "pool": pooled, "diagnoser": None if diagnoser is None else diagnoser.to_dict(),
            "intact_hours": None if intact_hours is None else str(intact_hours),
            "choices": choices, "rows": rows}


_LEGEND = ("verdicts: trial verdicts right (N, the lost limb); lost flagged: whole-trial losses with a verdict "
           "other than N; named/wrong/unk: their verdict names the lost limb / another limb / unknown; "
           "mid-run caught: an alarm after the fault; FA: alarms on intact motion (CUSUM re-armed), per hour.")


def holdout_table(res: dict, *, markdown: bool = False) -> str:
    """The leave-one-gait-out table: fixed-width text (the CLI) or Markdown (README, docs)."""
    dash, sep, fa_fmt = ("–", " / ", "{:.0f}") if markdown else ("-", "/", "{:.1f}")
    if markdown:
        L = ["| held-out gait | protocol | model (chosen without it) | trial verdicts right | intact/lost right "
             "| lost limbs flagged | named right / wrong / unknown | mid-run caught (named) | delay median / max s "
             "| false alarms (per h of intact motion) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    else:
        L = [f"leave one {res['by']} out on {res['data']} (seed {res['seed']}; unlabeled alarm target "
             f"{res['false_alarms_per_hour_target']:g} false alarm/h; model chosen without the held-out {res['by']})",
             "",
             f"{'held out':12s}{'protocol':11s}{'model':15s}{'verdicts':>10s}{'lost flagged':>14s}"
             f"{'named/wrong/unk':>17s}{'mid-run caught':>16s}{'delay med/max s':>17s}{'FA':>5s}{'FA/h':>9s}{'h':>8s}"]
    for r in res["rows"]:
        if "error" in r:
            L.append(f"| {r['holdout']} | {r['protocol']} | {r['model']} | error: {r['error']} | | | | | |" if markdown
                     else f"{r['holdout']:12s}{r['protocol']:11s}{r['model']:15s}  error: {r['error']}")
            continue
        lo, md = r["lost"], r["midrun"]
        dl = dash if md["median_delay_s"] is None else f"{md['median_delay_s']:.2f}{sep}{md['max_delay_s']:.2f}"
        fah = dash if r["false_alarms_per_hour"] is None else fa_fmt.format(r["false_alarms_per_hour"])
        if markdown:
            L.append(f"| {r['holdout']} | {r['protocol']} | `{r['model']}` | {r['trial_right']}/{r['n_trials']} "
                     f"| {detection_right(r)}/{r['n_trials']} | {lo['flagged']}/{lo['n']} | {lo['right']} / "
                     f"{lo['wrong']} / {lo['unknown']} | {md['caught']}/{md['n']} ({md['named']}) | {dl} "
                     f"| {r['false_alarms']} ({fah}) |")
        else:
            L.append(f"{r['holdout']:12s}{r['protocol']:11s}{r['model']:15s}{r['trial_right']:>5d}/{r['n_trials']:<4d}"
                     f"{lo['flagged']:>9d}/{lo['n']:<4d}{lo['right']:>9d}/{lo['wrong']}/{lo['unknown']:<4d}"
                     f"{md['caught']:>11d}/{md['n']:<4d}{dl:>17s}{r['false_alarms']:>5d}{fah:>9s}{r['h']:>8.1f}")
    if not markdown:
        L += ["", _LEGEND]
    return "\n".join(L)


def format_holdout(res: dict) -> str:
    """:func:`holdout_table` as text."""
    return holdout_table(res)


def markdown_holdout(res: dict) -> str:
    """:func:`holdout_table` as Markdown."""
    return holdout_table(res, markdown=True)


LIMB_VERDICTS = ("LF", "RF", "LB", "RB")
CONFIDENT = 0.9


def kind_band(r: dict) -> str:
    """The table row of a judged trial: ``intact``, its kind, a weak motor by ``weak_limited_s``."""
    if r["truth"] == "N":
        return "intact"
    k = r["kind"] or "lost"
    if k != "weak":
        return k
    s = r.get("weak_limited_s")
    if s is None:
        return "weak (clipping not recorded)"
    return "weak, never clipped" if s <= 0 else ("weak, clipped < 1 s" if s < 1.0 else "weak, clipped >= 1 s")


BAND_ORDER = ("intact", "lost", "lower", "locked", "weak, never clipped", "weak, clipped < 1 s",
              "weak, clipped >= 1 s", "weak (clipping not recorded)")


def band_measures(records: Sequence[dict]) -> dict[str, dict]:
    """Per band (:func:`kind_band`): trials; alarmed (intact: any alarm; a fault: a verdict other than N whose
    alarm is at or after a mid-run fault's onset); limb named (alarmed and the right limb); confident wrong
    (a wrong limb at confidence >= 0.9); mid-run delays (fault onset to the alarm, s): median and p95."""
    out: dict[str, dict] = {}
    for r in records:
        b = out.setdefault(kind_band(r), {"n": 0, "alarmed": 0, "named": 0, "confident_wrong": 0, "delays_s": []})
        b["n"] += 1
        v, at, ft = r["verdict"], r["alarm_time_ms"], r["fault_time_ms"]
        if r["truth"] == "N":
            b["alarmed"] += int(v != "N" or r["false_alarms"] > 0)
        else:
            ok = v != "N" and (ft is None or (at is not None and at >= ft))
            b["alarmed"] += int(ok)
            b["named"] += int(ok and v == r["truth"])
            if ok and ft is not None:
                b["delays_s"].append((at - ft) / 1000.0)
        conf = r["confidence"]
        b["confident_wrong"] += int(v in LIMB_VERDICTS and v != r["truth"] and conf is not None and conf >= CONFIDENT)
    for b in out.values():
        d = np.asarray(b["delays_s"], float)
        b["delay_median_s"] = float(np.median(d)) if d.size else None
        b["delay_p95_s"] = float(np.quantile(d, 0.95)) if d.size else None
    return dict(sorted(out.items(), key=lambda kv: BAND_ORDER.index(kv[0]) if kv[0] in BAND_ORDER else 99))


def _fah(x: dict | None) -> str:
    if not x or x.get("false_alarms_per_hour") is None:
        return "–"
    return f"{x['false_alarms_per_hour']:.1f} ({x['false_alarms']} in {x['intact_motion_hours']:.2f} h)"


POOL_HEADER = ["held out", "robot", "mode", "model", "kind", "trials", "alarmed", "limb named", "confident wrong",
               "FA/h: test trials", "FA/h: intact hour", "delay median / p95 s"]


def pool_rows(res: dict) -> list[list[str]]:
    """The cells of the pool protocol's table (:data:`POOL_HEADER`): per held-out unit x mode x model
    (limbwatch, then the reference) x kind band (:func:`band_measures`)."""
    out = []
    for r in res["rows"]:
        head = [r["holdout"], r.get("robot") or r["holdout"], r["protocol"]]
        if "error" in r:
            out.append(head + [r["model"], r["error"]] + [""] * 7)
            continue
        models = [(f"{r['model']} (limbwatch)", r)]
        if "reference" in r:
            models.append((f"{r['reference'].get('model', 'reference')} (reference)", r["reference"]))
        for label, x in models:
            if "error" in x:
                out.append(head + [label, "error: " + x["error"]] + [""] * 7)
                continue
            for band, b in band_measures(x["trials"]).items():
                intact = band == "intact"
                dl = "–" if b["delay_median_s"] is None else f"{b['delay_median_s']:.2f} / {b['delay_p95_s']:.2f}"
                out.append(head + [label, band, str(b["n"]), str(b["alarmed"]), "–" if intact else str(b["named"]),
                                   str(b["confident_wrong"]), _fah(x) if intact else "",
                                   _fah(x.get("hour")) if intact else "", dl])
    return out


CHOICE_HEADER = ["held out", "chosen on", "labelled + zero-shot detector", "unlabeled detector",
                 "labelled rank keys", "unlabeled rank keys"]


def choice_rows(res: dict) -> list[list[str]]:
    """Per held-out group, the choices the others made: where, which detector per mode, every candidate's key."""
    def keys(c):
        return "; ".join(f"{t['model']} {t.get('key') or t.get('error') or '–'}" for t in (c or {}).get("table", []))

    out = []
    for g, c in res.get("choices", {}).items():
        lab, un = c.get("labelled"), c.get("unlabeled")
        any_ = lab or un
        on = any_["scheme"] if any_["scheme"].startswith("no choice") else ", ".join(any_["chosen_on"])
        out.append([g, on, lab["best"] if lab else "–", un["best"] if un else "–", keys(lab), keys(un)])
    return out


SHORTFALL_HEADER = ["held out", "robot", "mode", "kind", "trials", "alarmed: limbwatch / reference",
                    "limb named: limbwatch / reference", "confident wrong: limbwatch / reference"]


def shortfalls(res: dict) -> list[list[str]]:
    """Where limbwatch is below its reference row (same robot, mode and kind band): fewer alarmed, fewer limbs
    named or more confident wrong on a fault band; more intact trials alarmed on the intact band."""
    out = []
    for r in res["rows"]:
        ref = r.get("reference")
        if "error" in r or not ref or "error" in ref:
            continue
        a, b = band_measures(r["trials"]), band_measures(ref["trials"])
        for band in a:
            x, y = a[band], b.get(band)
            if y is None:
                continue
            worse = (x["alarmed"] > y["alarmed"] if band == "intact" else
                     x["alarmed"] < y["alarmed"] or x["named"] < y["named"]) or x["confident_wrong"] > y["confident_wrong"]
            if worse:
                out.append([r["holdout"], r.get("robot") or r["holdout"], r["protocol"], band, str(x["n"]),
                            f"{x['alarmed']} / {y['alarmed']}", "–" if band == "intact" else f"{x['named']} / {y['named']}",
                            f"{x['confident_wrong']} / {y['confident_wrong']}"])
    return out


def pool_table(res: dict) -> str:
    """The pool protocol's table and the choices, as Markdown."""
    def md(header, rows):
        return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
            "| " + " | ".join(c.replace("|", "/") for c in r) + " |" for r in rows]

    return "\n".join(md(POOL_HEADER, pool_rows(res)) + [
        "", "Where limbwatch is below the reference row:", ""] + md(SHORTFALL_HEADER, shortfalls(res)) + [
        "", f"Choices, made without the held-out {res['by']} (out of fold within each other robot; rank keys: "
            f"labelled ({RANK_RULES['labelled']}), unlabeled ({RANK_RULES['unlabeled']})):", ""]
        + md(CHOICE_HEADER, choice_rows(res)))


def merge_results(parts: Sequence[dict]) -> dict:
    """Runs of one protocol split by ``held_out`` (same data, seed and settings) as one result."""
    if not parts:
        raise ValueError("no result to merge")
    first = parts[0]
    for p in parts[1:]:
        for k in ("data", "by", "seed", "quick", "folds", "candidates", "diagnoser", "intact_hours",
                  "hours_to_calibration"):
            if p.get(k) != first.get(k):
                raise ValueError(f"the parts differ in {k!r}: {first.get(k)!r} and {p.get(k)!r}")
    out = dict(first)
    out["rows"] = [r for p in parts for r in p["rows"]]
    out["choices"] = {g: c for p in parts for g, c in p.get("choices", {}).items()}
    out["held_out"] = [g for p in parts for g in p.get("held_out", [])]
    return out


def format_choice(res: dict) -> str:
    L = [f"--model auto: {res['mode']} candidates {', '.join(res['candidates'])}, out of fold "
         f"({res['scheme']}); rank: {res['rank_rule']}"]
    for r in res["table"]:
        mark = "*" if r["model"] == res["best"] else " "
        L.append(f" {mark} {r['model']:15s} " + (f"error: {r['error']}" if "error" in r else describe(r, res["mode"])))
    L.append(f"chosen: {res['best']}")
    return "\n".join(L)




def auto_model(data, *, seed: int = 0, intact_only: bool | None = None, false_alarms_per_hour: float = 1.0,
               candidates: Sequence[str] = AUTO_CANDIDATES, quick: bool = False,
               out: Callable[[str], None] = print, log: Callable[[str], None] = _log) -> tuple[str, bool]:
    """``train --model auto``: the candidate chosen out of fold on DATA's training + validation trials
    (never its test split, which ``evaluate`` reports on); prints the table and why. Returns
    (model name, intact_only)."""
    data = Path(data)
    ds = load_dataset(data)
    labeled = ds.labeled()
    if not labeled:
        raise InputError("no labelled trial (a manifest.csv or condition folders)", path=data)
    if intact_only is None:
        intact_only = all(i.condition.is_intact for i in labeled)
    sp = split_trials(labeled, seed=seed)
    pool = [i for i in (*sp.train, *sp.val) if not intact_only or i.condition.is_intact]
    mode = "unlabeled" if intact_only else "labelled"
    first = DEFAULT_INTACT_ONLY_MODEL if intact_only else DEFAULT_MODEL  # ties go to the table's choice
    candidates = tuple(sorted(candidates, key=lambda c: c != first))
    feats = dict(zip(pool, dataset_features(ds, pool), strict=True))
    res = choose_model(feats, candidates, mode=mode, seed=seed, quick=quick, by="policy",
                       false_alarms_per_hour=false_alarms_per_hour, log=log)
    out(format_choice(res))
    if not any(not i.condition.is_intact for i in pool):
        out("note: no fault trial to test on, so the candidates differ only by their false alarms; "
            f"ties go to {candidates[0]}, the leave-one-gait-out choice (docs/generalisation.md)")
    return res["best"], bool(intact_only)


__all__ = ["AUTO_CANDIDATES", "PROTOCOLS", "auto_model", "band_measures", "choose_model", "fit_labelled", "fit_unlabeled",
           "SHORTFALL_HEADER", "choice_rows", "defaults_chooser", "shortfalls", "judge_hours", "kind_band", "merge_results", "pool_rows", "pool_table", "trial_record",
           "format_choice", "format_holdout", "holdout_compare", "holdout_table", "markdown_holdout",
           "stratified_halves", "summarise"]
