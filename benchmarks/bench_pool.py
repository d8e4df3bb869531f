"""The robot pool, leave one robot out (issue 28): today's defaults and the reference row on the same splits.

``limbwatch compare POOL --holdout robot --choice defaults --reference --intact-hours HOURS`` in-process:
today's defaults (``iforest`` labelled and zero-shot, ``winstats`` unlabeled) and the default Diagnoser (the
"before" of issue 27), judged per held-out robot, and the reference row on the same splits. The pool is
``$LIMBWATCH_BENCH_POOL`` (and its intact hours ``$LIMBWATCH_BENCH_POOL_HOURS``) or
``bench-data/pool`` (+ ``bench-data/pool-hours``), built once by :func:`build_pool`: for every robot the
simulator knows, two seeds of its small preset merged into ``POOL/<robot>/`` (so that every limb x kind has
two trials and the labelled half has one of each) and its ``intact-hour`` preset (seed 7) into
``HOURS/<robot>/``. ``--small``: the table only when the pool is already there.
``$LIMBWATCH_BENCH_POOL_JSON`` (comma-separated): the results of the same protocol run by the CLI in parts
(``compare POOL --holdout robot --choice defaults --robots R1,R2 --reference --intact-hours HOURS --json
PART.json``: with no choice run, a part needs only its robots and those of their layout), merged.

    python benchmarks/bench_pool.py --build POOL HOURS [ROBOT ...]   # simulate (once), e.g. minitaur a1
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

try:
    from benchmarks.common import Section
except ImportError:  # run as a script
    from common import Section

ROOT = Path(__file__).resolve().parent.parent
SEED = 0
#: The small preset of each robot (two seeds merged) and the seeds.
PRESET = {"minitaur": "faults-quick", "a1": "quick", "aliengo": "quick", "b2": "quick"}
SEEDS = (0, 1)
HOUR_SEED = 7
#: Today's defaults, labelled (``train``) and unlabeled (``train --intact-only``): the bench judges them as they
#: are (``compare --choice defaults``: no choice run, which would cost the shared machine ~10x more).
CANDIDATES = ("iforest", "winstats")


def _simulate(robot: str, preset: str, seed: int, out: Path) -> None:
    args = [sys.executable, "-m", "limbwatch", "simulate", "--preset", preset, "--seed", str(seed), "--out", str(out),
            "--jobs", "1", "--no-progress"]
    if robot != "minitaur":
        args[4:4] = ["--robot", robot]
    subprocess.run(["nice", "-n", "10", *args], check=True, env={**os.environ, "PYTHONPATH": os.environ.get(
        "PYTHONPATH", str(ROOT / "src"))})


def merge(out: Path, sources: list[Path]) -> Path:
    """Dataset folders into one: trial files or bag folders copied under ``<source>_<name>``, the manifests
    joined (columns united), a ``profile.toml`` of the first source copied."""
    out.mkdir(parents=True, exist_ok=True)
    rows, header = [], []
    for src in sources:
        with open(src / "manifest.csv", newline="") as f:
            reader = csv.DictReader(f)
            header += [c for c in reader.fieldnames or () if c not in header]
            for row in reader:
                rel = Path(row["file"])
                dst = rel.parent / f"{src.name}_{rel.name}"
                (out / dst.parent).mkdir(parents=True, exist_ok=True)
                if (src / rel).is_dir():
                    shutil.copytree(src / rel, out / dst, dirs_exist_ok=True)
                else:
                    shutil.copyfile(src / rel, out / dst)
                rows.append({**row, "file": dst.as_posix(), "trial": str(len(rows))})
        for extra in ("profile.toml",):
            if (src / extra).is_file() and not (out / extra).exists():
                shutil.copyfile(src / extra, out / extra)
    with open(out / "manifest.csv", "w", newline="") as f:
        w = csv.DictWriter(f, header, restval="")
        w.writeheader()
        w.writerows(rows)
    return out


def build_pool(pool: Path, hours: Path, robots: list[str], parts: Path | None = None) -> None:
    """Simulate (what is missing of) the pool and its intact hours (module doc)."""
    parts = parts or pool.parent / (pool.name + "-parts")
    for robot in robots:
        if not (pool / robot / "manifest.csv").is_file():
            srcs = []
            for s in SEEDS:
                d = parts / f"{robot}-s{s}"
                if not (d / "manifest.csv").is_file():
                    _simulate(robot, PRESET[robot], s, d)
                srcs.append(d)
            merge(pool / robot, srcs)
        if not (hours / robot / "manifest.csv").is_file():
            _simulate(robot, "intact-hour", HOUR_SEED, hours / robot)


def _paths() -> tuple[Path, Path]:
    pool = Path(os.environ.get("LIMBWATCH_BENCH_POOL") or ROOT / "bench-data" / "pool")
    hours = Path(os.environ.get("LIMBWATCH_BENCH_POOL_HOURS") or ROOT / "bench-data" / "pool-hours")
    return pool, hours


def run(small: bool = False) -> list[Section]:
    from limbwatch.workflow.pool import robots_of

    sec = Section("Robot pool: leave one robot out (issue 28), today's Diagnoser and the reference row")
    pool, hours = _paths()
    if not pool.is_dir() or not robots_of(pool):
        if small:
            sec.notes.append(f"Skipped in the small run: no pool at {pool} (`python benchmarks/bench_pool.py "
                             "--build POOL HOURS minitaur a1 ...` makes it).")
            return [sec]
        build_pool(pool, hours, list(PRESET))
    from limbwatch.dataset import load_dataset
    from limbwatch.workflow.protocol import (CHOICE_HEADER, POOL_HEADER, SHORTFALL_HEADER, choice_rows,
                                             defaults_chooser, holdout_compare, merge_results, pool_rows,
                                             shortfalls)

    robots = [p.name for p in robots_of(pool)]
    t0 = time.perf_counter()
    done = [Path(p) for p in (os.environ.get("LIMBWATCH_BENCH_POOL_JSON") or "").split(",") if p]
    if done:  # the same protocol run by the CLI in parts (--held-out), e.g. two processes on a shared machine
        res = merge_results([json.loads(p.read_text()) for p in done])
        wall = None  # timed by the CLI's runs, not in their (deterministic) JSON
    else:
        res = holdout_compare(pool, by="robot", candidates=CANDIDATES, seed=SEED, reference=True,
                              chooser=defaults_chooser, intact_hours=hours if hours.is_dir() else None,
                              log=lambda m: print("  " + m, file=sys.stderr, flush=True))
        wall = time.perf_counter() - t0
    n_trials = {r: len(load_dataset(pool / r).labeled()) for r in robots}
    hour_h = {}
    for r in res["rows"]:
        h = r.get("hour")
        if h:
            hour_h[r["holdout"]] = h["intact_motion_hours"]
    sec.notes.append(
        f"Pool: {', '.join(f'{r} ({n_trials[r]} trials)' for r in robots)}; intact hours: "
        + (", ".join(f"{r} {hour_h[r]:.2f} h of intact motion" for r in robots if r in hour_h) or "none")
        + f". Seed {res['seed']}; models: " + ", ".join(sorted({f"{m} {c[m]['best']} ({c[m]['scheme']})"
                                                 for c in res["choices"].values() for m in c}))
        + "; default Diagnoser; the protocol's wall time "
        + ((os.environ.get("LIMBWATCH_BENCH_POOL_WALL") or "not recorded") if wall is None else f"{wall / 60:.1f} min")
        + " (niced, on a shared machine).")
    sec.notes.append(
        "No setting reads the held-out robot R: here the detectors are today's defaults (fixed before this pool "
        "existed, on the Minitaur; `--choice defaults`: no choice is run, which would rank candidates out of fold "
        "within each other robot), the Diagnoser's settings its defaults, and its h and the unlabeled alarm "
        "level are calibrated by their rules on the fitting trials of each mode. Modes on R: labelled (fitted on half of each condition "
        "x kind of R, tested on the rest), unlabeled (half of R's intact trials), zero-shot (the other robots of "
        "R's channel layout only; n/a when none has it). Reference row on the same splits: 1 s windows (hop "
        "0.25 s) of every channel's mean and std; unlabeled a Ledoit-Wolf Mahalanobis distance fitted on intact "
        "windows, alarm at 2 consecutive windows over the largest distance of the intact calibration trials; "
        "labelled and zero-shot a random forest (classes N + each limb), alarm at 2 consecutive windows naming "
        "the same limb, confidence its probability.")
    sec.notes.append(
        "alarmed: intact trials with any alarm; a fault trial with a verdict other than N (a mid-run one: alarm at "
        "or after the onset). limb named: alarmed and the right limb. confident wrong: a wrong limb at confidence "
        ">= 0.9 (the reference's unlabeled distance reports no confidence). FA/h: alarms on intact motion (re-armed) "
        "per hour, on the row's intact test trials and on the robot's intact hour (never used by any choice or fit). "
        "delay: mid-run faults, onset to alarm. Weak motors in bands of the simulator's weak_limited_s (the Minitaur "
        "does not record it).")
    sec.table("Per held-out robot x mode x fault kind (limbwatch's defaults, then the reference row)", POOL_HEADER,
              pool_rows(res))
    sec.table("Where limbwatch's defaults are below the reference row (same robot, mode, kind; intact: more "
              "trials alarmed; a fault: fewer alarmed or named, or more confident wrong)", SHORTFALL_HEADER,
              shortfalls(res))
    sec.table("The choices the other robots made (out of fold within each; rank keys: labelled (-verdicts right, "
              "false alarms, missed mid-run, median delay s), unlabeled (-intact/lost right, false alarms, -limbs "
              "named, median delay s))", CHOICE_HEADER, choice_rows(res))
    if wall is not None:
        sec.add("one protocol run (leave one robot out, reference row, intact hours)", round(wall, 1), "s",
                note=f"{len(robots)} robots")
    return [sec]


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "--build":
        build_pool(Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4:] or list(PRESET))
    else:
        run(small="--small" in sys.argv)
