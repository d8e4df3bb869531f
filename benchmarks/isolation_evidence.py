"""Why the unlabeled protocol names wrong limbs: whose evidence stands out on a lost-limb trial?

For each held-out gait of a dataset with a ``policy`` column (as ``compare --holdout policy``,
unlabeled protocol: the model fitted on half of the gait's intact trials, the alarm calibrated on
the other half, no fault labels), and each whole-trial lost-limb test trial: the mean normalised
evidence ``z`` (the Diagnoser's normalised log-score) of every limb over the gated ticks. Printed
per gait and model: in how many trials the lost limb's evidence is the highest of the four
(``top``), the median margin of the lost limb over the highest other limb (``margin``, in z
units; negative: another limb looks worse), and the median of the highest other limb's evidence
against the lost one's. If losing a leg disturbed only that leg, ``top`` would be every trial.

    python benchmarks/isolation_evidence.py data/zoo --models winstats,window-contrast [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from limbwatch.limbs import ARRAY_ORDER  # noqa: E402
from limbwatch.workflow import protocol  # noqa: E402


def limb_evidence(diag, f) -> np.ndarray:
    """The mean normalised evidence of each limb (ARRAY_ORDER) over the trial's gated ticks."""
    scores, gate = diag.trial_scores(f)
    z = diag.z_of(scores)[gate]
    return np.array([np.nanmean(z[:, j]) if np.isfinite(z[:, j]).any() else np.nan for j in range(z.shape[1])])


def measure(data: Path, models: list[str], seed: int = 0, fa_per_hour: float = 1.0) -> list[dict]:
    labeled, gaits, load = protocol._load_groups(data, "policy", ["unlabeled"])
    feats = load()
    rows = []
    for g in gaits:
        own = [i for i in labeled if protocol.group_of(i, "policy") == g]
        others = [i for i in labeled if i not in own]
        fit, cal, test = protocol._holdout_parts("unlabeled", own, others, seed)
        lost = [feats[i] for i in test if not i.condition.is_intact and not i.is_midrun]
        for name in models:
            det, diag = protocol.fit_unlabeled(name, [feats[i] for i in fit], [feats[i] for i in cal], seed=seed,
                                               false_alarms_per_hour=fa_per_hour)
            top, margins, ratio = 0, [], []
            for f in lost:
                ev = limb_evidence(diag, f)
                j = ARRAY_ORDER.index(f.condition.limb)
                other = np.nanmax(np.delete(ev, j))
                top += int(ev[j] > other)
                margins.append(float(ev[j] - other))
                ratio.append(float(other / ev[j]) if ev[j] > 0 else float("nan"))
            rows.append({"gait": g, "model": name, "n": len(lost), "top": top,
                         "median_margin_z": float(np.median(margins)), "median_other_over_lost": float(np.nanmedian(ratio)),
                         "verdicts": protocol.summarise(det, diag, lost)["lost"]})
            r = rows[-1]
            print(f"{g:6s} {name:16s} lost limb's evidence highest in {top}/{len(lost)}; median margin "
                  f"{r['median_margin_z']:+.2f} z; other/lost {r['median_other_over_lost']:.2f}; verdicts right "
                  f"{r['verdicts']['right']}, wrong {r['verdicts']['wrong']}, unknown {r['verdicts']['unknown']}",
                  flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path)
    ap.add_argument("--models", default="winstats,window-contrast")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    rows = measure(a.data, a.models.split(","), a.seed)
    if a.json:
        from limbwatch.fsutil import atomic_write_text

        atomic_write_text(a.json, json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
