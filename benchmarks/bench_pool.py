"""The robot pool, leave one robot out (issue 28): today's defaults, the auto choice and the evidence arbiter,
and the reference row on the same splits.

``limbwatch compare POOL --holdout robot --choice defaults --reference --intact-hours HOURS`` in-process:
today's defaults (``iforest`` labelled and zero-shot, ``winstats`` unlabeled) and the default Diagnoser (the
evidence arbiter since e1c0d08; the "before" of issue 27, the rules, is ``--diagnoser-option arbiter=rules``),
judged per held-out robot, and the reference row on the same splits. The pool is
``$LIMBWATCH_BENCH_POOL`` (and its intact hours ``$LIMBWATCH_BENCH_POOL_HOURS``) or
``bench-data/pool`` (+ ``bench-data/pool-hours``), built once by :func:`build_pool`: for every robot the
simulator knows, two seeds of its small preset merged into ``POOL/<robot>/`` (so that every limb x kind has
two trials and the labelled half has one of each) and its ``intact-hour`` preset (:data:`HOUR_SEEDS`) into
``HOURS/<robot>/``. ``--small``: the table only when the pool is already there.
``$LIMBWATCH_BENCH_POOL_JSON`` (comma-separated): the results of the same protocol run by the CLI in parts
(``compare POOL --holdout robot --choice defaults --robots R1,R2 --reference --intact-hours HOURS --json
PART.json``: with no choice run, a part needs only its robots and those of their layout), merged.
``$LIMBWATCH_BENCH_POOL_RUNS``: a JSON file naming several such runs, each a *variant* of the protocol on the same
splits (:func:`load_runs`): ``rules`` (``--diagnoser-option arbiter=rules``: the before), ``auto``
(``--choice auto``) and ``evidence`` (``--diagnoser-option arbiter=evidence``), with their command lines, wall and
CPU times, the commit, and the intact hours' simulations: the section then gives every variant's rows side by side
with the reference row, the goals each misses, the auto choice's choices (and ``--holdout controller`` runs).

    python benchmarks/bench_pool.py --build POOL HOURS [ROBOT ...]   # simulate (once), e.g. minitaur a1
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

try:
    from benchmarks.common import Section
    from benchmarks.merge_datasets import merge
except ImportError:  # run as a script
    from common import Section
    from merge_datasets import merge

ROOT = Path(__file__).resolve().parent.parent
SEED = 0
#: The small preset of each robot (two seeds merged) and the seeds.
PRESET = {"minitaur": "faults-quick", "a1": "quick", "aliengo": "quick", "b2": "quick"}
SEEDS = (0, 1)
#: The seed of each robot's ``intact-hour``: one that no choice or setting was made on (the Minitaur's seeds 5-7 and
#: the A1's 7-8 were; the Aliengo's hour is its seed 0, no other robot's share of the pool uses ``intact-hour``).
HOUR_SEEDS = {"minitaur": 13, "a1": 13, "aliengo": 0, "b2": 13}
#: Today's defaults, labelled (``train``) and unlabeled (``train --intact-only``): the bench judges them as they
#: are (``compare --choice defaults``: no choice run, which would cost the shared machine ~10x more).
CANDIDATES = ("iforest", "winstats")


def _simulate(robot: str, preset: str, seed: int, out: Path, jobs: int = 2) -> float:
    """``limbwatch simulate`` of one robot's preset (niced, ``jobs`` processes); its wall time in seconds."""
    args = [sys.executable, "-m", "limbwatch", "simulate", "--preset", preset, "--seed", str(seed), "--out", str(out),
            "--jobs", str(jobs), "--no-progress"]
    if robot != "minitaur":
        args[4:4] = ["--robot", robot]
    t0 = time.perf_counter()
    subprocess.run(["nice", "-n", "10", *args], check=True, env={**os.environ, "PYTHONPATH": os.environ.get(
        "PYTHONPATH", str(ROOT / "src"))})
    wall = time.perf_counter() - t0
    print(f"build: {robot} {preset} seed {seed}: {wall / 60:.1f} min wall ({jobs} jobs)", flush=True)
    return wall


def build_pool(pool: Path, hours: Path, robots: list[str], parts: Path | None = None, jobs: int = 2) -> float:
    """Simulate (what is missing of) the pool and its intact hours (module doc); the wall time in seconds."""
    parts = parts or pool.parent / (pool.name + "-parts")
    wall = 0.0
    for robot in robots:
        if not (pool / robot / "manifest.csv").is_file():
            srcs = []
            for s in SEEDS:
                d = parts / f"{robot}-s{s}"
                if not (d / "manifest.csv").is_file():
                    wall += _simulate(robot, PRESET[robot], s, d, jobs)
                srcs.append(d)
            merge(pool / robot, srcs)
        if not (hours / robot / "manifest.csv").is_file():
            wall += _simulate(robot, "intact-hour", HOUR_SEEDS.get(robot, 13), hours / robot, jobs)
    print(f"build: {', '.join(robots)}: {wall / 60:.1f} min wall in all", flush=True)
    return wall


def _paths() -> tuple[Path, Path]:
    pool = Path(os.environ.get("LIMBWATCH_BENCH_POOL") or ROOT / "bench-data" / "pool")
    hours = Path(os.environ.get("LIMBWATCH_BENCH_POOL_HOURS") or ROOT / "bench-data" / "pool-hours")
    return pool, hours


#: The variants of the protocol the section reports, in their table order: (key, label, what it is).
VARIANTS = {
    "rules": ("rules, defaults", "the rules Diagnoser (the default arbiter until e1c0d08: `--choice defaults`; "
                                 "since, `--diagnoser-option arbiter=rules`) with today's default detectors: the "
                                 "before of the redesign"),
    "auto": ("rules, auto", "today's Diagnoser, the detector of each mode chosen out of fold on the other robots "
                            "(`--choice auto`)"),
    "evidence": ("evidence, defaults", "the evidence arbiter (`--diagnoser-option arbiter=evidence`; the default "
                                       "since e1c0d08) with today's "
                                       "default detectors (`--choice defaults`) and defaults (since ee62848 the "
                                       "robot window among its sources, and its alarm beside the test, on >= 10 "
                                       "intact windows per feature)"),
    "window": ("robot window, defaults", "the unlabeled path's default since f5ea56a (`intact_alarm=robot_window`): "
                                         "the whole robot's 1 s window distance, the limb at twice the runner-up's"),
    "rules-hour": ("rules, half hour calibrating", "today's Diagnoser and default detectors, half of the held-out "
                                                  "robot's intact hour (by trial) in its labelled and unlabeled "
                                                  "fits, the other half judged (`--hours-to-calibration 0.5`)"),
    "evidence-hour": ("evidence, half hour calibrating", "the evidence arbiter, half of the held-out robot's intact "
                                                         "hour in its labelled fit, the other half judged"),
    "window-hour": ("robot window, half hour calibrating", "the robot window, half of the held-out robot's intact "
                                                           "hour in its unlabeled fit, the other half judged"),
    "centre": ("evidence, centred", "the evidence arbiter weighing each source's levels less their mean over the "
                                    "limbs (`--diagnoser-option arbiter=evidence --diagnoser-option "
                                    "arbiter_centre=true`), tried on development pools (seeds 20-22) first"),
}
#: The table's fault-kind columns: each band of :func:`protocol.kind_band`, the weak ones by clipping.
KIND_COLUMNS = ("lost", "lower", "locked", "weak, clipped >= 1 s", "weak, clipped < 1 s", "weak, never clipped",
                "weak (clipping not recorded)")


def load_runs(path: Path) -> dict:
    """The CLI runs a section is made of (``$LIMBWATCH_BENCH_POOL_RUNS``): JSON ``{"commit", "runs": [{"variant",
    "by", "parts": [{"json", "command", "wall_s", "cpu_s"}]}], "sims": [{"robot", "command", "wall_s", "cpu_s"}]}``;
    each run's parts (``--held-out``/``--robots``) merged into one result (``res``)."""
    from limbwatch.workflow.protocol import merge_results

    spec = json.loads(Path(path).read_text())
    for run in spec.get("runs", []):
        parts = [json.loads(Path(p["json"]).read_text()) for p in run["parts"]]
        hours = {x.get("intact_hours") for x in parts} - {None}
        for x in parts:  # a part run without the intact hours: its rows say "–" there, the rest merges
            x["intact_hours"] = next(iter(hours)) if len(hours) == 1 else x.get("intact_hours")
        run["res"] = merge_results(parts)
    return spec


def _cell(b: dict | None, intact: bool = False) -> str:
    if b is None:
        return ""
    if intact:
        return f"{b['alarmed']} of {b['n']}"
    return f"{b['alarmed']} / {b['named']} of {b['n']}"


def _delays(trials: list[dict]) -> str:
    import numpy as np

    from limbwatch.workflow.protocol import band_measures

    d = np.asarray([x for b in band_measures(trials).values() for x in b["delays_s"]], float)
    return "–" if not d.size else f"{np.median(d):.2f} / {np.quantile(d, 0.95):.2f}"


def _fah(x: dict | None) -> str:
    if not x or x.get("false_alarms_per_hour") is None:
        return "–"
    fell = (f"; {x['false_alarms_in_falls']} of them in {x['fallen_trials']} trial(s) the robot fell in"
            if x.get("fallen_trials") else "")
    return f"{x['false_alarms_per_hour']:.1f} ({x['false_alarms']} in {x['intact_motion_hours']:.2f} h{fell})"


def _not_run(variant: str, mode: str) -> str | None:
    """Why a variant has no row for a mode; None where it has none by design (the row is left out)."""
    if variant in ("evidence", "centre", "evidence-hour") and mode == "unlabeled":  # no labels: the window's rows
        return None
    if variant.startswith("window") and mode != "unlabeled":  # the unlabeled path only
        return None
    if variant.endswith("-hour") and mode == "zero-shot":  # zero-shot gets no data of the held-out robot
        return "not run: zero-shot gets no hour (its rows are the variant's without it)"
    return "not run"


def _share(run: dict) -> float:
    """The share of the intact hour a run gave to calibration (its splits: runs of one share have the same)."""
    return float(run["res"].get("hours_to_calibration") or 0.0)


def _with_references(runs: list[dict]) -> list:
    """The runs in order, each split's reference row after its last run: ``(run with the reference, label)``."""
    out = []
    for k, run in enumerate(runs):
        out.append(run)
        if k + 1 == len(runs) or _share(runs[k + 1]) != _share(run):
            first = next(r for r in runs if _share(r) == _share(run))
            out.append((first, "reference" if not _share(run) else f"reference, {_share(run):g} of the hour "
                                                                    "calibrating"))
    return out


def compact_rows(runs: list[dict]) -> tuple[list[str], list[list[str]]]:
    """One row per held-out unit x mode x variant (then the reference row of the first run, whose splits every
    variant shares): per kind band alarmed / limb named of trials, confident wrong, false alarms per hour."""
    from limbwatch.workflow.protocol import band_measures

    present = [k for k in KIND_COLUMNS if any(k in band_measures(r["trials"]) for run in runs
                                               for r in run["res"]["rows"] if "error" not in r)]
    header = (["held out", "robot", "mode", "variant", "model", "intact: alarmed"]
              + [f"{k}: alarmed / named" for k in present]
              + ["confident wrong", "FA/h: test trials", "FA/h: intact hour", "mid-run delay median / p95 s"])
    index = {}
    for run in runs:
        for r in run["res"]["rows"]:
            index[(run["variant"], r["holdout"], r.get("robot") or r["holdout"], r["protocol"])] = r
    keys = []
    for r in runs[0]["res"]["rows"]:
        k = (r["holdout"], r.get("robot") or r["holdout"], r["protocol"])
        if k not in keys:
            keys.append(k)
    out = []
    for g, robot, mode in keys:
        for j, run in enumerate(_with_references(runs)):
            if isinstance(run, tuple):  # a reference row: the first run's of a split (every run of it shares it)
                first = index.get((run[0]["variant"], g, robot, mode))
                if first is None or "reference" not in first:
                    continue
                r, lab = first, run[1]
                targets = [(lab, first["reference"].get("model", "reference"), first["reference"])]
            else:
                r = index.get((run["variant"], g, robot, mode))
                lab = VARIANTS.get(run["variant"], (run["variant"],))[0]
                targets = [] if r is None else [(lab, r["model"], r)]
            if r is None:
                why = _not_run(run["variant"], mode)
                if why is not None:
                    out.append([g, robot, mode, lab, why] + [""] * (len(header) - 5))
                continue
            for label, model, x in targets:
                if "error" in x or "error" in r:
                    out.append([g, robot, mode, label, model, (x.get("error") or r.get("error"))[:60]]
                               + [""] * (len(header) - 6))
                    continue
                b = band_measures(x["trials"])
                cw = sum(v["confident_wrong"] for v in b.values())
                out.append([g, robot, mode, label, model, _cell(b.get("intact"), True)]
                           + [_cell(b.get(k)) for k in present]
                           + [str(cw), _fah(x), _fah(x.get("hour")), _delays(x["trials"])])
    return header, out


GOAL_HEADER = ["variant", "held out", "robot", "mode", "kind", "trials", "alarmed: it / reference",
               "limb named: it / reference", "confident wrong: it / reference"]


def goal_rows(runs: list[dict]) -> list[list[str]]:
    """Where a variant misses a goal: below the reference row (same robot, mode, kind band; intact: more trials
    alarmed; a fault: fewer alarmed or named) or any confident wrong limb (the goal is 0)."""
    from limbwatch.workflow.protocol import band_measures

    ref = {}
    for run in runs:  # the reference of each split: its first run's that has one
        for r in run["res"]["rows"]:
            key = (_share(run), r["holdout"], r.get("robot"), r["protocol"])
            if key not in ref and "error" not in r and "error" not in r.get("reference", {"error": 1}):
                ref[key] = band_measures(r["reference"]["trials"])
    out = []
    for run in runs:
        lab = VARIANTS.get(run["variant"], (run["variant"],))[0]
        for r in run["res"]["rows"]:
            if "error" in r:
                continue
            a = band_measures(r["trials"])
            rb = ref.get((_share(run), r["holdout"], r.get("robot"), r["protocol"]), {})
            for band, x in a.items():
                y = rb.get(band)
                below = y is not None and (x["alarmed"] > y["alarmed"] if band == "intact" else
                                           x["alarmed"] < y["alarmed"] or x["named"] < y["named"])
                if below or x["confident_wrong"] > 0:
                    out.append([lab, r["holdout"], r.get("robot") or r["holdout"], r["protocol"], band, str(x["n"]),
                                f"{x['alarmed']} / {'–' if y is None else y['alarmed']}",
                                "–" if band == "intact" else f"{x['named']} / {'–' if y is None else y['named']}",
                                f"{x['confident_wrong']} / {'–' if y is None else y['confident_wrong']}"])
            h = r.get("hour") or {}
            if h.get("false_alarms_per_hour") is not None and h["false_alarms_per_hour"] > 1.0:  # the goal: <= 1/h
                rh = (r.get("reference") or {}).get("hour") or {}
                rf = rh.get("false_alarms_per_hour")
                out.append([lab, r["holdout"], r.get("robot") or r["holdout"], r["protocol"],
                            "intact hour: false alarms per hour (goal <= 1)", str(h["trials"]),
                            f"{h['false_alarms_per_hour']:.1f} / {'–' if rf is None else f'{rf:.1f}'} per h", "–",
                            "–"])
    return out


SUMMARY_HEADER = ["held out", "mode", "variant", "model", "trial verdicts right", "intact/lost right",
                  "confident wrong", "FA/h: intact hour"]


def summary_rows(runs: list[dict]) -> list[list[str]]:
    """Per held-out unit x mode, each variant's headline: verdicts right, detection right, confident wrong and
    false alarms per hour on the intact hour (the auto choice against the defaults, the evidence arbiter against
    the rules)."""
    from limbwatch.workflow.protocol import band_measures, detection_right

    out = []
    keys = []
    for r in runs[0]["res"]["rows"]:
        if (r["holdout"], r["protocol"]) not in keys and "error" not in r:
            keys.append((r["holdout"], r["protocol"]))
    for g, mode in keys:
        for run in _with_references(runs):
            if isinstance(run, tuple):  # the reference row of the split, on the same trials
                rows = [r["reference"] for r in run[0]["res"]["rows"] if r["holdout"] == g and r["protocol"] == mode
                        and "error" not in r and "trials" in r.get("reference", {})]
                if rows:
                    n = len([t for r in rows for t in r["trials"]])
                    cw = sum(b["confident_wrong"] for r in rows for b in band_measures(r["trials"]).values())
                    right = sum(t["verdict"] == t["truth"] for r in rows for t in r["trials"])
                    out.append([g, mode, run[1], ", ".join(sorted({r["model"] for r in rows})), f"{right}/{n}",
                                "–", str(cw), "; ".join(_fah(r.get("hour")) for r in rows)])
                continue
            lab = VARIANTS.get(run["variant"], (run["variant"],))[0]
            rows = [r for r in run["res"]["rows"] if r["holdout"] == g and r["protocol"] == mode and "error" not in r]
            if not rows:
                why = _not_run(run["variant"], mode)
                if why is not None:
                    out.append([g, mode, lab, why, "", "", "", ""])
                continue
            n = sum(r["n_trials"] for r in rows)
            cw = sum(b["confident_wrong"] for r in rows for b in band_measures(r["trials"]).values())
            out.append([g, mode, lab, ", ".join(sorted({r["model"] for r in rows})),
                        f"{sum(r['trial_right'] for r in rows)}/{n}", f"{sum(detection_right(r) for r in rows)}/{n}",
                        str(cw), "; ".join(_fah(r.get("hour")) for r in rows)])
    return out


def _runs_section(sec: Section, spec: dict) -> None:
    from limbwatch.workflow.protocol import CHOICE_HEADER, choice_rows

    runs = [r for r in spec["runs"] if r.get("by", "robot") == "robot"]
    runs.sort(key=lambda r: (_share(r), list(VARIANTS).index(r["variant"]) if r["variant"] in VARIANTS else 99))
    by_c = [r for r in spec["runs"] if r.get("by") == "controller"]
    if runs:
        hdr, rows = compact_rows(runs)
        sec.table("Per held-out robot x mode: each variant, then the reference row (same splits). A fault kind's "
                  "cell: trials alarmed / limb named of its trials; intact: trials with any alarm", hdr, rows)
        sec.table("Headline per held-out robot x mode: the auto choice beside the defaults, the evidence arbiter "
                  "beside the rules, each split's reference row after its variants", SUMMARY_HEADER,
                  summary_rows(runs))
        sec.table("Goals missed: below the reference row (intact: more trials alarmed; a fault: fewer alarmed or "
                  "named), a confident wrong limb (the goal is 0), or more than 1 false alarm per hour on the "
                  "intact hour", GOAL_HEADER, goal_rows(runs))
        for run in runs:
            if run["variant"] == "auto":
                sec.table("The choices of `--choice auto`, made on the other robots only (out of fold within each; "
                          "rank keys: labelled (-verdicts right, false alarms, missed mid-run, median delay s), "
                          "unlabeled (-intact/lost right, false alarms, -limbs named, median delay s))",
                          CHOICE_HEADER, choice_rows(run["res"]))
    for run in by_c:
        hdr, rows = compact_rows([run])
        sec.table(f"Leave one controller out ({VARIANTS.get(run['variant'], (run['variant'],))[0]}), judged per "
                  "robot that has the controller", hdr, rows)
    cmds = []
    for run in spec["runs"]:
        for p in run["parts"]:
            t = ("" if p.get("wall_s") is None else f" ({p['wall_s'] / 60:.1f} min wall, {p['cpu_s'] / 60:.1f} min "
                 "CPU" + (f", commit {p['commit']}" if p.get("commit") else "") + ")")
            cmds.append(f"`{p['command']}`{t}")
    commit = spec.get("commit", "?")
    commit = commit[:9] if len(commit) == 40 and all(c in "0123456789abcdef" for c in commit) else commit
    sec.notes.append(f"Measured on commit {commit} (a run that names its own commit: on that one), on the 2-core "
                     "machine; the runs (one process each, at most two at a time): " + "; ".join(cmds) + ".")
    sec.notes += list(spec.get("notes", []))  # e.g. what a run stopped before its end had measured (its log)
    sims = spec.get("sims", [])
    if sims:
        sec.table("The pool and its intact hours, simulated (the hours' seeds no choice used; wall on the 2-core "
                  "machine, CPU user + system where measured)", ["robot", "command", "trials", "wall min", "CPU min"],
                  [[s["robot"], f"`{s['command']}`", str(s.get("trials", "")),
                    "–" if s.get("wall_s") is None else f"{s['wall_s'] / 60:.1f}",
                    "–" if s.get("cpu_s") is None else f"{s['cpu_s'] / 60:.1f}"] for s in sims])


def run(small: bool = False) -> list[Section]:
    from limbwatch.workflow.pool import robots_of

    sec = Section(TITLE)
    pool, hours = _paths()
    runs_json = os.environ.get("LIMBWATCH_BENCH_POOL_RUNS")
    if runs_json:  # the protocol's variants run by the CLI (module doc): every table from their results
        spec = load_runs(Path(runs_json))
        _runs_section(sec, spec)
        base = [r for r in spec["runs"] if r["variant"] == "rules" and r.get("by", "robot") == "robot"]
        _notes(sec, (base or spec["runs"])[0]["res"], pool)
        return [sec]
    if not pool.is_dir() or not robots_of(pool):
        if small:
            sec.notes.append(f"Skipped in the small run: no pool at {pool} (`python benchmarks/bench_pool.py "
                             "--build POOL HOURS minitaur a1 ...` makes it).")
            return [sec]
        build_pool(pool, hours, list(PRESET))
    from limbwatch.workflow.protocol import (CHOICE_HEADER, POOL_HEADER, SHORTFALL_HEADER, choice_rows,
                                             defaults_chooser, holdout_compare, merge_results, pool_rows,
                                             shortfalls)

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
    _notes(sec, res, pool, wall)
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
                note=f"{len(robots_of(pool))} robots")
    return [sec]


TITLE = "Robot pool: leave one robot out (issue 28), today's Diagnoser and the reference row"


def _notes(sec: Section, res: dict, pool: Path, wall: float | None = None) -> None:
    from limbwatch.dataset import load_dataset
    from limbwatch.workflow.pool import robots_of

    robots = [p.name for p in robots_of(pool)] if pool.is_dir() else []
    n_trials = {r: len(load_dataset(pool / r).labeled()) for r in robots}
    hour_h = {}
    for r in res["rows"]:
        h = r.get("hour")
        if h:
            hour_h[r.get("robot") or r["holdout"]] = (h["intact_motion_hours"], h["trials"])
    sec.notes.append(
        f"Pool: {', '.join(f'{r} ({n_trials[r]} trials)' for r in robots)}; intact hours: "
        + (", ".join(f"{r} {hour_h[r][0]:.2f} h of intact motion ({hour_h[r][1]} trials)" for r in sorted(hour_h))
           or "none")
        + f". Seed {res['seed']}; the Diagnoser's settings its defaults (the evidence variant: its arbiter key only)"
        + ("" if wall is None else f"; the protocol's wall time {wall / 60:.1f} min (niced, on a shared machine)")
        + ".")
    sec.notes.append(
        "No setting reads the held-out robot R: `--choice defaults` runs no choice (today's defaults, iforest "
        "labelled and zero-shot, winstats unlabeled, fixed before this pool existed, on the Minitaur; the robot "
        "window variants' verdicts read no detector, their settings chosen on development pools, seeds 20-22); "
        "`--choice auto` ranks the candidates out of fold within each other robot; the Diagnoser's h and the unlabeled alarm "
        "level are calibrated by their rules on the fitting trials of each mode. Modes on R: labelled (fitted on "
        "half of each condition x kind of R, tested on the rest), unlabeled (half of R's intact trials), zero-shot "
        "(the other robots of R's channel layout only; n/a when none has it). Reference row on the same splits: "
        "1 s windows (hop 0.25 s) of every channel's mean and std; unlabeled a Ledoit-Wolf Mahalanobis distance "
        "fitted on intact windows, alarm at 2 consecutive windows over the largest distance of the intact "
        "calibration trials; labelled and zero-shot a random forest (classes N + each limb), alarm at 2 "
        "consecutive windows naming the same limb, confidence its probability.")
    sec.notes.append(
        "alarmed: intact trials with any alarm; a fault trial with a verdict other than N (a mid-run one: alarm at "
        "or after the onset). limb named: alarmed and the right limb. confident wrong: a wrong limb at confidence "
        ">= 0.9 (the reference's unlabeled distance reports no confidence). FA/h: alarms on intact motion (re-armed) "
        "per hour, on the row's intact test trials and on the robot's intact hour (never used by any choice or fit). "
        "delay: mid-run faults, onset to alarm. Weak motors in bands of the simulator's weak_limited_s (the Minitaur "
        "does not record it).")


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "--build":
        build_pool(Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4:] or list(PRESET))
    else:
        run(small="--small" in sys.argv)
