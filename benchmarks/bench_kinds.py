"""Fault kinds on both robots (issue 13): limb x kind confusion, per-kind shares, mid-run delays, false alarms.

Per robot, the default model trained by ``limbwatch train DATA --seed 0`` (split 60:20:20 by trial,
stratified) and judged by ``limbwatch evaluate MODEL DATA`` on its test split, which it never saw:

* Minitaur: the ``faults`` preset (seed 0; 68 trials: intact, lost / weak / locked motor per limb,
  whole-trial and mid-run), ``bench-data/faults-seed0`` or ``LIMBWATCH_BENCH_FAULTS``;
* A1: the ``paper`` preset of ``--robot a1`` (seed 0; 156 trials: intact, lost / lower / locked /
  weak per limb, whole-trial and mid-run), ``bench-data/a1-paper-seed0`` or ``LIMBWATCH_BENCH_A1``.

Missing data is simulated once (Minitaur ~6 min, A1 ~25 min on 2 cores); the small run only reports
data that is already there.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
import time
from pathlib import Path

try:
    from benchmarks.common import Section
except ImportError:  # run as a script
    from common import Section

ROOT = Path(__file__).resolve().parent.parent
SEED = 0
ROBOTS = (
    # (label, env variable, folder name, simulate kwargs)
    ("Minitaur (`faults` preset)", "LIMBWATCH_BENCH_FAULTS", "faults-seed0", {"robot": "minitaur", "preset": "faults"}),
    ("A1 (`--robot a1 --preset paper`)", "LIMBWATCH_BENCH_A1", "a1-paper-seed0", {"robot": "a1", "preset": "paper"}),
)


def dataset(env: str, name: str, how: dict, small: bool) -> Path | None:
    path = Path(os.environ[env]) if os.environ.get(env) else ROOT / "bench-data" / name
    if (path / "manifest.csv").exists():
        return path
    if small:
        return None
    print(f"  simulating {how} into {path} (once)", flush=True)
    jobs = os.cpu_count() or 1
    if how["robot"] == "a1":
        from limbwatch.sim.a1.dataset import simulate_a1_dataset

        simulate_a1_dataset(path, preset=how["preset"], seed=SEED, jobs=jobs)
    else:
        from limbwatch.sim import simulate_dataset

        simulate_dataset(path, preset=how["preset"], seed=SEED, jobs=jobs, progress=True)
    return path


def _cli(args: list[str]) -> None:
    from limbwatch.workflow.cli import main

    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(args)
    if rc != 0:
        raise RuntimeError(f"limbwatch {' '.join(args)} exited {rc}")


def measure(data: Path) -> tuple[dict, float, float]:
    """(the evaluate report, train s, evaluate s) of the default model on ``data``."""
    with tempfile.TemporaryDirectory() as tmp:
        model, out = Path(tmp) / "model", Path(tmp) / "eval.json"
        t0 = time.perf_counter()
        _cli(["train", str(data), "--out", str(model), "--seed", str(SEED)])
        t1 = time.perf_counter()
        _cli(["evaluate", str(model), str(data), "--json", str(out)])
        t2 = time.perf_counter()
        return json.loads(out.read_text()), t1 - t0, t2 - t1


def _pc(v) -> str:
    return "–" if v is None else f"{100 * v:.0f} %"


def kind_tables(label: str, sec: dict) -> list[tuple[str, list[str], list[list[str]]]]:
    per, delay = sec["per_kind"], sec["delay"]
    rows = []
    for kind, v in per.items():
        d = delay[kind]
        dl = "–" if not d["n_midrun"] else (
            f"{d['median_s']:.2f} / {d['max_s']:.2f} ({d['detected']}/{d['n_midrun']})" if d["detected"]
            else f"– (0/{d['n_midrun']})")
        g = v.get("given_limb") or {}
        rows.append([kind, str(v["n"]), _pc(v["flagged"]), _pc(v["limb_right"]), _pc(v["limb_and_kind_right"]),
                     _pc(v["limb_right_kind_in_set"]), str(len(v["confident_wrong"])),
                     _pc(g.get("exact")), _pc(g.get("in_set")), dl])
    intact = sec["confusion"].get("N", {})
    n_intact = sum(intact.values())
    fa = sec.get("false_alarms_per_hour")
    t1 = (f"{label}: per fault kind, test split ({sec['n']} trials; intact: {intact.get('N', 0)}/{n_intact} "
          f"verdicts N; false alarms per hour of intact motion: {'–' if fa is None else f'{fa:.1f}'})",
          ["kind", "trials", "flagged", "limb right", "limb + kind right", "limb right, kind in the set",
           "confident wrong kind", "kind alone (told the limb): exact", "in the set",
           "mid-run delay median / max s (detected)"], rows)
    cf = sec["confusion"]
    cols = [c for c in sec["columns"] if any(cf[r].get(c, 0) for r in cf)]
    t2 = (f"{label}: limb x kind confusion (rows: truth; columns: verdict and the kind reported; "
          "`a|b`: the kinds the model cannot tell apart)", ["truth", *cols],
          [[r, *[str(cf[r].get(c, 0) or "") for c in cols]] for r in sec["rows"]])
    return [t1, t2]


def run(small: bool = False) -> list[Section]:
    sec = Section("Fault kinds on both robots (issue 13)")
    for label, env, name, how in ROBOTS:
        data = dataset(env, name, how, small)
        if data is None:
            sec.notes.append(f"{label}: skipped in the small run (no data; `make bench` simulates it).")
            continue
        rep, t_train, t_eval = measure(data)
        kinds = rep.get("diagnosis", {}).get("fault_kind")  # evaluate --json of one model
        if kinds is None:
            sec.notes.append(f"{label}: the data names no fault kinds")
            continue
        sec.add(f"{label}: train", round(t_train, 1), "s", note="default model, 2 cores")
        sec.add(f"{label}: evaluate", round(t_eval, 1), "s")
        for caption, header, cells in kind_tables(label, kinds):
            sec.table(caption, header, cells)
        sec.notes.append(f"{label}: `limbwatch train {data.name} --out M --seed {SEED} && limbwatch evaluate M "
                         f"{data.name}` (the test split: trials the model never saw).")
    sec.notes.append("Goals (issue 13, second robot, test split of its paper preset): every lost / locked limb "
                     "trial named right (limb), >= 95 % of weak-motor trials flagged, 0 false alarms in an hour "
                     "of intact motion.")
    return [sec]


if __name__ == "__main__":
    from benchmarks.run import main as run_main

    raise SystemExit(run_main(["--only", "bench_kinds"]))
