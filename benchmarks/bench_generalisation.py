"""Generalisation: the leave-one-gait-out table of issue 11 on the ``zoo`` preset (seed 0).

``limbwatch compare DATA --holdout policy`` in-process: for each gait the model is chosen
without that gait's data (out of fold on the other gaits), then measured labelled, unlabeled
(intact trials only) and zero-shot (the other gaits only). The data is ``bench-data/zoo-seed0``
(simulated once, ~10-25 min on 2 cores) or ``LIMBWATCH_BENCH_ZOO``. ``--small``: the
``zoo-quick`` preset is too small for the protocol's within-gait folds, so the small run
reports the zoo's table only when the zoo data is already there.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

try:
    from benchmarks.common import Section
except ImportError:  # run as a script
    from common import Section

ROOT = Path(__file__).resolve().parent.parent
SEED = 0
CANDIDATES = ("iforest", "winstats", "window-maha", "window-pca")
#: The issue's goals per held-out gait (unlabeled and labelled), printed beside the measured figures.
GOALS = ("unlabeled: >= 99 % of lost-limb trials flagged, every mid-run loss caught, <= 1 false alarm per hour "
         "of intact motion; labelled: >= 99 % of trial verdicts right, every mid-run loss named; zero-shot: "
         "measured (>= 90 % detection the bar to aim at).")


def zoo_dataset(small: bool) -> Path | None:
    env = os.environ.get("LIMBWATCH_BENCH_ZOO")
    path = Path(env) if env else ROOT / "bench-data" / f"zoo-seed{SEED}"
    if not (path / "manifest.csv").exists():
        if small:
            return None
        from limbwatch.sim import simulate_dataset

        print(f"  simulating the zoo preset into {path} (once)", flush=True)
        simulate_dataset(path, preset="zoo", seed=SEED, jobs=os.cpu_count() or 1, progress=True)
    return path


def run(small: bool = False) -> list[Section]:
    sec = Section("Generalisation: leave one gait out on the zoo (issue 11)")
    data = zoo_dataset(small)
    if data is None:
        sec.notes.append("Skipped in the small run: no zoo data (`make bench` simulates it).")
        return [sec]
    from limbwatch.workflow.protocol import holdout_compare, holdout_table

    t0 = time.perf_counter()
    res = holdout_compare(data, by="policy", candidates=CANDIDATES, seed=SEED,
                          log=lambda m: print("  " + m, file=sys.stderr, flush=True))
    wall = time.perf_counter() - t0
    rows = [r for r in res["rows"] if "error" not in r]
    tot = {p: {"right": 0, "n": 0, "flagged": 0, "lost": 0, "caught": 0, "mid": 0, "fa": 0}
           for p in ("labelled", "unlabeled", "zero-shot")}
    for r in rows:
        t = tot[r["protocol"]]
        t["right"] += r["trial_right"]; t["n"] += r["n_trials"]
        t["flagged"] += r["lost"]["flagged"]; t["lost"] += r["lost"]["n"]
        t["caught"] += r["midrun"]["caught"]; t["mid"] += r["midrun"]["n"]
        t["fa"] += r["false_alarms"]
    for p, t in tot.items():
        sec.add(f"{p}: trial verdicts right", f"{t['right']}/{t['n']}", note="summed over the held-out gaits")
        sec.add(f"{p}: whole-trial losses flagged", f"{t['flagged']}/{t['lost']}")
        sec.add(f"{p}: mid-run losses caught", f"{t['caught']}/{t['mid']}")
        sec.add(f"{p}: false alarms on intact motion", t["fa"], "alarms")
    sec.add("protocol wall time", round(wall, 1), "s", note="2 cores, not pinned (many fits; the machine is shared)")
    sec.notes.append(f"Data: `{data.name}` ({len({n for r in rows for n in r['tested_on']})} trials tested), "
                     f"candidates {', '.join(CANDIDATES)}, seed {SEED}; "
                     f"`limbwatch compare {data.name} --holdout policy --models {','.join(CANDIDATES)}`.")
    sec.notes.append("Goals (issue 11): " + GOALS)
    sec.notes.append(holdout_table(res, markdown=True))
    return [sec]

