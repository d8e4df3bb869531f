"""Why zero-shot detection misses: is a loss on an unseen gait invisible to the scores, or only under the
alarm level calibrated on the other gaits?

For each held-out gait of a dataset with a ``policy`` column, the zero-shot fit of ``compare --holdout
policy`` (the model and the Diagnoser fitted on the other gaits only) scores every trial of the held-out
gait. Per trial, the evidence of a limb is its mean normalised log-score ``z`` over the gated ticks; a
trial's evidence is its largest limb's. Printed per gait: the trial-level ROC-AUC of intact against
whole-trial lost-limb trials (1: every loss scores above every intact trial, whatever the alarm
level), the same AUC for the model fitted on the gait's own intact trials (the labelled protocol's
fit), the losses flagged, and the intact trials' median evidence under both fits (how far the unseen
gait sits from what the model calls intact).

    python benchmarks/zero_shot_separability.py data/zoo --model iforest [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from limbwatch.workflow import protocol  # noqa: E402

try:
    from benchmarks.isolation_evidence import limb_evidence
except ImportError:  # run as a script
    from isolation_evidence import limb_evidence


def trial_evidence(diag, f) -> float:
    """The evidence of the trial's most anomalous limb (NaN when no limb was scored)."""
    ev = limb_evidence(diag, f)
    return float(np.nanmax(ev)) if np.isfinite(ev).any() else float("nan")


def auc(neg: list[float], pos: list[float]) -> float:
    n, p = np.asarray(neg, float), np.asarray(pos, float)
    if not n.size or not p.size:
        return float("nan")
    return float(((p[:, None] > n[None, :]).sum() + 0.5 * (p[:, None] == n[None, :]).sum()) / (n.size * p.size))


def measure(data: Path, model: str, seed: int = 0) -> list[dict]:
    labeled, gaits, load = protocol._load_groups(data, "policy", ["zero-shot", "labelled"])
    feats = load()
    rows = []
    for g in gaits:
        own = [i for i in labeled if protocol.group_of(i, "policy") == g]
        others = [i for i in labeled if i not in own]
        out = {"gait": g, "model": model}
        for proto in ("zero-shot", "labelled"):
            fit, cal, test = protocol._holdout_parts(proto, own, others, seed)
            det, diag = protocol.fit_labelled(model, [feats[i] for i in fit], [feats[i] for i in cal], seed=seed)
            tested = [i for i in test if not i.is_midrun]
            intact = [trial_evidence(diag, feats[i]) for i in tested if i.condition.is_intact]
            lost = [trial_evidence(diag, feats[i]) for i in tested if not i.condition.is_intact]
            flagged = protocol.summarise(det, diag, [feats[i] for i in tested if not i.condition.is_intact])
            out[proto] = {"auc": auc(intact, lost), "n_intact": len(intact), "n_lost": len(lost),
                          "flagged": flagged["lost"]["flagged"], "median_intact_z": float(np.nanmedian(intact)),
                          "median_lost_z": float(np.nanmedian(lost))}
        rows.append(out)
        z, lab = out["zero-shot"], out["labelled"]
        print(f"{g:6s} zero-shot: AUC {z['auc']:.2f}, flagged {z['flagged']}/{z['n_lost']}, median z intact "
              f"{z['median_intact_z']:+.2f} / lost {z['median_lost_z']:+.2f} | own gait: AUC {lab['auc']:.2f}, "
              f"flagged {lab['flagged']}/{lab['n_lost']}, median z intact {lab['median_intact_z']:+.2f} / lost "
              f"{lab['median_lost_z']:+.2f}", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path)
    ap.add_argument("--model", default="iforest")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    rows = measure(a.data, a.model, a.seed)
    if a.json:
        from limbwatch.fsutil import atomic_write_text

        atomic_write_text(a.json, json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
