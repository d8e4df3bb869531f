"""The fault-kind part of a diagnosis report (``limbwatch evaluate`` on data whose manifest has kinds).

From the per-trial records of :func:`limbwatch.diagnose.evaluate.diagnosis_report` (each with its true
condition and kind, the verdict and the reported ``fault``):

* ``confusion``: rows the true condition and kind (``N``, ``LF lost``, ``RB weak``, ...), columns the
  verdict and the kind it reported (``N``, ``unknown``, ``LF lost``, ``LF lost|lower``, ...), counts of
  trials (every labelled trial in exactly one cell);
* ``per_kind``: per true kind, the trials, the share flagged (the verdict at the end is not ``N``), the
  share whose limb was named right, the share whose limb *and* kind were named right (the reported kind is
  exactly the true one), the share whose limb was right and whose reported set holds the true kind, and
  the trials where the limb was right but a single wrong kind was reported (``confident_wrong``);
* ``delay``: per kind, the mid-run trials' delay from the fault onset to the first verdict naming the
  limb (median and max, samples and seconds; missed);
* ``kind_given_limb``: the kind stage alone, told the true limb and judging from the fault onset: true
  kind x reported kind (or set), and per kind its exact / in-set shares and confident wrong kinds
  (``per_kind[k]["given_limb"]``): how well the kinds are told apart, whatever the limb isolation does;
* ``false_alarms_per_hour`` of intact motion (the report's own, repeated here).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from limbwatch.detect.features import TrialFeatures
from limbwatch.diagnose.kind import KIND_ORDER, parse_fault, trial_kind


def has_kinds(features: Sequence[TrialFeatures]) -> bool:
    """The data names fault kinds: some labelled trial's manifest has a ``fault`` column."""
    return any(f.info is not None and "fault" in f.info.meta for f in features if f.condition is not None)


def true_label(f: TrialFeatures) -> tuple[str, str | None]:
    """(row label, kind) of a labelled trial: ``("N", None)`` or ``("LF weak", "weak")``."""
    kind = trial_kind(f)
    return ("N", None) if kind is None else (f"{f.condition.value} {kind.value}", kind.value)


def judged_label(verdict: str, fault: str | None) -> str:
    """The column of a verdict and its reported fault: ``N``, ``unknown``, ``LF lost|lower``."""
    return verdict if verdict in ("N", "unknown") else f"{verdict} {fault or 'lost'}"


def _order_rows(rows) -> list[str]:
    limbs = ("LF", "RF", "LB", "RB")
    kinds = [k.value for k in KIND_ORDER]

    def key(r: str):
        if r == "N":
            return (0, 0, 0, "")
        if r == "unknown":
            return (9, 0, 0, "")
        limb, fault = r.split(" ", 1)
        parts = fault.split("|")
        return (1, limbs.index(limb) if limb in limbs else 5, len(parts),
                "|".join(f"{kinds.index(p) if p in kinds else 9}" for p in parts))

    return sorted(set(rows), key=key)


def kind_section(trials: Sequence[Mapping], rate_hz: float, false_alarms_per_hour: float | None) -> dict:
    """The section from per-trial records with ``truth``, ``kind``, ``verdict``, ``fault``, ``midrun`` and
    ``delay_samples`` (see the module doc)."""
    labelled = [t for t in trials if t.get("truth") is not None]
    rows = _order_rows(t["truth_label"] for t in labelled)
    cols = _order_rows(["N", "unknown"] + [judged_label(t["verdict"], t["fault"]) for t in labelled])
    confusion = {r: {c: 0 for c in cols} for r in rows}
    for t in labelled:
        confusion[t["truth_label"]][judged_label(t["verdict"], t["fault"])] += 1
    per_kind, delay = {}, {}
    for kind in [k.value for k in KIND_ORDER]:
        mine = [t for t in labelled if t["kind"] == kind]
        if not mine:
            continue
        limb_right = [t for t in mine if t["verdict"] == t["truth"]]
        reported = [parse_fault(t["fault"]) or () for t in limb_right]
        exact = sum(1 for r in reported if [k.value for k in r] == [kind])
        in_set = sum(1 for r in reported if kind in [k.value for k in r])
        wrong = [t["name"] for t, r in zip(limb_right, reported, strict=True) if len(r) == 1 and r[0].value != kind]
        n = len(mine)
        per_kind[kind] = {"n": n, "flagged": sum(1 for t in mine if t["verdict"] != "N") / n,
                          "limb_right": len(limb_right) / n, "limb_and_kind_right": exact / n,
                          "limb_right_kind_in_set": in_set / n, "confident_wrong": wrong}
        if kind == "weak" and any("weak_limited_s" in t for t in mine):
            per_kind[kind]["limited"] = _limited(mine)
        mid = [t for t in mine if t.get("midrun")]
        d = np.asarray([t["delay_samples"] for t in mid if t["delay_samples"] is not None], dtype=float)
        delay[kind] = {"n_midrun": len(mid), "detected": int(d.size),
                       "missed": [t["name"] for t in mid if t["delay_samples"] is None],
                       "median_s": float(np.median(d)) / rate_hz if d.size else None,
                       "max_s": float(d.max()) / rate_hz if d.size else None,
                       "median_samples": float(np.median(d)) if d.size else None}
    # the kind stage alone (told the true limb): true kind x reported kind (or set)
    given = [t for t in labelled if t.get("fault_given_limb") is not None]
    kcols = _order_rows(f"- {t['fault_given_limb']}" for t in given)
    kcols = [c[2:] for c in kcols]
    kind_given_limb = {k.value: {c: 0 for c in kcols} for k in KIND_ORDER if any(t["kind"] == k.value for t in given)}
    for t in given:
        kind_given_limb[t["kind"]][t["fault_given_limb"]] += 1
    for kind, v in per_kind.items():
        row = kind_given_limb.get(kind, {})
        n = sum(row.values())
        v["given_limb"] = {"n": n, "exact": row.get(kind, 0) / n if n else None,
                           "in_set": sum(c for col, c in row.items() if kind in col.split("|")) / n if n else None,
                           "confident_wrong": sum(c for col, c in row.items() if "|" not in col and col != kind)}
    return {"rows": rows, "columns": cols, "confusion": confusion, "per_kind": per_kind, "delay": delay,
            "kind_given_limb": kind_given_limb, "false_alarms_per_hour": false_alarms_per_hour,
            "n": len(labelled)}


def _limited(weak: Sequence[Mapping]) -> dict:
    """Weak-motor trials split by the simulator's ground truth: those whose driver clipped at the weak limit
    (``weak_limited_s`` > 0) and those whose limit never clipped (their logs are an intact motor's)."""
    lim = [t for t in weak if t.get("weak_limited_s", 0.0) > 0.0]
    return {"n": len(lim), "never_limited": len(weak) - len(lim),
            "flagged": sum(1 for t in lim if t["verdict"] != "N") / len(lim) if lim else None,
            "limb_right": sum(1 for t in lim if t["verdict"] == t["truth"]) / len(lim) if lim else None,
            "flagged_never_limited": sum(1 for t in weak if t.get("weak_limited_s", 0.0) <= 0.0
                                         and t["verdict"] != "N")}


def _pc(v) -> str:
    return "    -" if v is None else f"{100 * v:5.0f}"


def format_kind_section(sec: Mapping) -> str:
    """Text: per true kind where its trials went (N, unknown, a wrong limb, or the right limb with each
    reported kind), the shares and delays per kind, then every off-diagonal cell of the limb x kind matrix."""
    cf = sec["confusion"]
    fates: dict[str, dict[str, int]] = {}
    for row, cells in cf.items():
        limb, kind = (None, "N") if row == "N" else row.split(" ", 1)
        f = fates.setdefault(kind, {})
        for col, n in cells.items():
            if not n:
                continue
            if col in ("N", "unknown"):
                key = col
            elif limb is None:
                key = "a limb"
            elif col.split(" ", 1)[0] != limb:
                key = "wrong limb"
            else:
                key = col.split(" ", 1)[1]
            f[key] = f.get(key, 0) + n
    L = [f"fault kinds ({sec['n']} trials); per true kind, where its trials went "
         f"(N, unknown, a wrong limb, or the right limb with the kind reported):"]
    for kind, f in fates.items():
        L.append(f"  {kind:8s} " + ", ".join(f"{k} {v}" for k, v in sorted(f.items(), key=lambda kv: -kv[1])))
    L.append("  kind       n  flagged%  limb right%  limb+kind right%  kind in set%  confident wrong  "
             "mid-run delay median/max s (missed/n)")
    for kind, v in sec["per_kind"].items():
        d = sec["delay"][kind]
        med = "-" if d["median_s"] is None else f"{d['median_s']:.2f}"
        mx = "-" if d["max_s"] is None else f"{d['max_s']:.2f}"
        dl = "-" if not d["n_midrun"] else f"{med}/{mx} ({len(d['missed'])}/{d['n_midrun']})"
        L.append(f"  {kind:8s} {v['n']:3d}  {_pc(v['flagged'])}     {_pc(v['limb_right'])}        "
                 f"{_pc(v['limb_and_kind_right'])}            {_pc(v['limb_right_kind_in_set'])}   "
                 f"{len(v['confident_wrong']):8d}        {dl}")
    lim = sec["per_kind"].get("weak", {}).get("limited")
    if lim:
        L.append(f"  weak, by the simulator's ground truth: {lim['n']} limited (the driver clipped at the weak "
                 f"limit): flagged {_pc(lim['flagged']).strip()}%, limb right {_pc(lim['limb_right']).strip()}%; "
                 f"{lim['never_limited']} never limited (an intact motor's logs), {lim['flagged_never_limited']} "
                 f"of them flagged")
    kg = sec.get("kind_given_limb") or {}
    if kg:
        cols = list(next(iter(kg.values())))
        w = max(8, *(len(c) + 2 for c in cols))
        L.append("  the kind stage alone (told the true limb): true kind \\ reported")
        L.append("  " + "".ljust(10) + "".join(c.rjust(w) for c in cols))
        for kind, row in kg.items():
            L.append("  " + kind.ljust(10) + "".join(f"{row[c]:{w}d}" for c in cols))
    fa = sec["false_alarms_per_hour"]
    L.append("  false alarms per hour of intact motion: " + ("-" if fa is None else f"{fa:.2f}"))
    L.append("  limb x kind, true -> judged (count), off the diagonal:")
    off = [f"{r} -> {c} ({n})" for r, cells in cf.items() for c, n in cells.items() if n and c != r]
    for i in range(0, len(off), 4):
        L.append("    " + "; ".join(off[i:i + 4]))
    return "\n".join(L)


__all__ = ["format_kind_section", "has_kinds", "judged_label", "kind_section", "true_label"]
