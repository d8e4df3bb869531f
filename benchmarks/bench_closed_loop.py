"""Closed-loop survival (issue 14): the monitor in the loop of the simulated robot, per lost limb.

The default model trained by ``limbwatch train DATA --seed 0`` on the ``paper`` preset of seed 0
(``bench-data/paper-seed0`` or ``LIMBWATCH_BENCH_PAPER_DATA``; simulated once, ~60 min on 2 cores, when
missing). Then, on seeds the model never saw, each mid-run loss in three modes (``switch``: the monitor
decides; ``none``: no switch; ``oracle``: the tripod at the fault's own tick):

* ``limbwatch simulate --closed-loop M --preset paper --seed 1`` (20 losses), the monitor told the
  controller's gait (now) and, side by side in this run, not told it with the legacy switcher (the state
  before issue 14: every new limb verdict switched at once);
* ``limbwatch simulate --closed-loop M --preset closed-loop --seed 5`` (80 losses, 20 per limb);
* ``limbwatch simulate --closed-loop M --preset intact-hour --seed 7 --intact`` (120 intact trials, over an
  hour of pronking: false alarms and false switches).

Every setting was chosen without these seeds: the loss signature's on the ``paper`` seed-0 training and
validation trials, the switcher's on closed-loop runs of ``paper`` seed 2 (docs/monitor.md). The intact
hour is seed 7: seed 6 is where the landing after the commanded stop was found to alarm (the closed loop
now tells the monitor the stop), so it is not reported. The small run
does the quick preset only (model trained on quick seed 0, closed loop on seed 1).
"""

from __future__ import annotations

import contextlib
import io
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


def _data(preset: str, small: bool) -> Path | None:
    env = os.environ.get("LIMBWATCH_BENCH_PAPER_DATA" if preset == "paper" else "LIMBWATCH_BENCH_QUICK_DATA")
    path = Path(env) if env else ROOT / "bench-data" / f"{preset}-seed{SEED}"
    if (path / "manifest.csv").exists():
        return path
    if small and preset != "quick":
        return None
    from limbwatch.sim import simulate_dataset

    print(f"  simulating the {preset} preset (seed {SEED}) into {path} (once)", flush=True)
    simulate_dataset(path, preset=preset, seed=SEED, jobs=os.cpu_count() or 1, progress=True)
    return path


def _train(data: Path, out: Path) -> float:
    from limbwatch.workflow.cli import main

    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        if main(["train", str(data), "--out", str(out), "--seed", str(SEED)]) != 0:
            raise RuntimeError("limbwatch train failed")
    return time.perf_counter() - t0


def _loop(model: Path, preset: str, seed: int, *, intact: bool = False, before: bool = False):
    from limbwatch.workflow.closed_loop import MODES, SwitchPolicy, closed_loop_specs, run_closed_loop

    specs = closed_loop_specs(preset, seed=seed, intact=intact)
    t0 = time.perf_counter()
    res = run_closed_loop(model, specs, modes=("switch",) if intact else MODES, jobs=os.cpu_count() or 1,
                          policy=SwitchPolicy.legacy() if before else SwitchPolicy(), tell_gait=not before)
    return res, time.perf_counter() - t0


def run(small: bool = False) -> list[Section]:
    from limbwatch.workflow.closed_loop import intact_summary, per_limb_table, summary

    sec = Section("Closed-loop survival after a mid-run loss (issue 14)")
    preset = "quick" if small else "paper"
    data = _data(preset, small)
    with tempfile.TemporaryDirectory() as tmp:
        model = Path(tmp) / "model"
        sec.add(f"train the default model on {preset} seed {SEED}", round(_train(data, model), 1), "s")
        runs = [(f"`{preset}` seed 1, monitor told the gait (now)", preset, 1, False, False),
                (f"`{preset}` seed 1, not told, legacy switcher (before)", preset, 1, False, True)]
        if not small:
            runs += [("`closed-loop` seed 5 (20 per limb), told the gait", "closed-loop", 5, False, False),
                     ("`intact-hour` seed 7, intact, told the gait", "intact-hour", 7, True, False)]
        for label, pr, seed, intact, before in runs:
            res, wall = _loop(model, pr, seed, intact=intact, before=before)
            sec.add(f"{label}: wall", round(wall, 0), "s", note=f"{os.cpu_count()} processes")
            if intact:
                s = intact_summary(res)
                sec.table(f"{label}: false alarms and switches",
                          ["intact trials", "hours of pronking", "trials with an alarm", "false switches",
                           "per hour", "upright"],
                          [[str(s["trials"]), f"{s['hours']:.2f}", str(s["alarmed"]), str(s["false_switches"]),
                            f"{s['false_switches_per_hour']:.1f}", s["upright"]]])
                continue
            head, rows = per_limb_table(res)
            sec.table(f"{label}: per lost limb", head, rows)
            s = summary(res)
            sec.add(f"{label}: delay median", round(s["delay_samples_median"], 1), "samples",
                    note="60 Hz; goal <= 12")
            sec.add(f"{label}: delay p95", round(s["delay_samples_p95"], 1), "samples", note="goal <= 24")
    sec.notes.append("Goals (issue 14): upright after the fault with the switch >= 19 of 20 per lost limb on the "
                     "closed-loop set, within one trial of the oracle; delay median <= 12 / p95 <= 24 samples, "
                     "every loss detected; 0 false switches in an hour of intact pronking.")
    sec.notes.append("Commands: `limbwatch train DATA --out M --seed 0`, then `limbwatch simulate --closed-loop M "
                     "--preset P --seed S [--intact] [--no-gait --switch-policy legacy] --jobs 2`.")
    return [sec]


if __name__ == "__main__":
    from benchmarks.run import main as run_main

    raise SystemExit(run_main(["--only", "bench_closed_loop"]))
