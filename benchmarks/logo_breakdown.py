"""The leave-one-gait-out results broken down by controller and stump pose.

Reads the JSON of ``limbwatch compare DATA --holdout policy --json LOGO.json`` and the simulator's
``DATA/trials.csv`` (gait, controller: intact / tripedal / unaware, stump pose, mid-run), and prints
per protocol, gait and controller how many test trials got the right verdict (the limb, or ``N``).

    python benchmarks/logo_breakdown.py LOGO.json data/zoo
"""

from __future__ import annotations

import csv
import json
import re
import sys
from collections import Counter
from pathlib import Path


def breakdown(logo: dict, trials_csv: Path) -> dict[str, dict[tuple[str, str], tuple[int, int]]]:
    rows = {int(re.search(r"trial_(\d+)", r["file"]).group(1)): r for r in csv.DictReader(trials_csv.open())}
    out: dict[str, dict] = {}
    for row in logo["rows"]:
        if "error" in row:
            continue
        wrong = {int(w[0]) for w in row["wrong_trials"]}
        n, right = out.setdefault(row["protocol"], (Counter(), Counter()))
        for t in map(int, row["tested_on"]):
            tr = rows[t]
            kind = tr["controller"] + (f"/{tr['stump_pose']}" if tr["stump_pose"] else "")
            key = (tr["gait"], kind + (" mid-run" if tr["midrun"] == "1" else ""))
            n[key] += 1
            right[key] += t not in wrong
    return {p: {k: (right[k], n[k]) for k in sorted(n)} for p, (n, right) in out.items()}


def main() -> None:
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    res = breakdown(json.loads(Path(sys.argv[1]).read_text()), Path(sys.argv[2]) / "trials.csv")
    for proto, table in res.items():
        print(f"## {proto}")
        for (gait, kind), (r, n) in table.items():
            print(f"{gait:6s} {kind:28s} {r}/{n}")


if __name__ == "__main__":
    main()
