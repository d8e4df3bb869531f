"""Simulator speed: real-time factor per core, physics steps/s, solver-iteration cost, paper preset time.

The real-time factor is simulated seconds per second of CPU on one core (the
1 kHz physics and control loop, with the logging). The paper preset's time with
``--jobs 2`` is estimated from the measured rate and the preset's physics steps
(set ``LIMBWATCH_BENCH_PAPER=1`` to run the whole preset instead, ~15-25 min).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

try:
    from benchmarks.common import Section, pin_one_core
except ImportError:  # run as a script
    from common import Section, pin_one_core

from limbwatch.limbs import Condition
from limbwatch.sim.dataset import preset_specs, simulate_dataset
from limbwatch.sim.engine import PHYSICAL_STAND_S, SETTLE_S, random_spec, run_trial
from limbwatch.sim.robot import PhysicsConfig


def _rate(spec) -> tuple[float, float]:
    """(steps per CPU second, simulated seconds per CPU second) of one trial."""
    t0 = time.process_time()
    run = run_trial(spec)
    cpu = time.process_time() - t0
    return run.steps / cpu, run.steps * spec.physics.dt_s / cpu


def _preset_steps(preset: str) -> int:
    steps = 0
    for s in preset_specs(preset):
        window = min(PHYSICAL_STAND_S, s.stand_before_s) + s.gait_s + min(PHYSICAL_STAND_S, s.stand_after_s)
        steps += int(round((window + SETTLE_S) / s.physics.dt_s))
    return steps


def run(small: bool = False) -> list[Section]:
    pin_one_core()
    sec = Section("Simulator (one core)")
    gait_s = 4.0 if small else 10.0
    rates = {}
    for cond in (Condition.N, Condition.LF):
        spec = random_spec(0, 0, cond, gait_s=gait_s, stand_s=(1.0, 1.0), clean=False)
        steps_s, rtf = _rate(spec)
        rates[cond] = steps_s
        label = "intact pronk" if cond is Condition.N else "tripedal (LF lost)"
        sec.add(f"real-time factor, {label}", round(rtf, 2), "sim s / CPU s",
                note=f"{steps_s:,.0f} physics+control steps/s at 1 kHz")
    if not small:
        rows = []
        base = random_spec(0, 0, Condition.N, gait_s=6.0, stand_s=(1.0, 1.0), clean=True)
        for it in (10, 20, 30, 50):
            spec = dataclasses.replace(base, physics=PhysicsConfig(solver_iterations=it))
            steps_s, rtf = _rate(spec)
            rows.append([str(it), round(steps_s), round(rtf, 2)])
        sec.table("Solver iterations (intact pronk)", ["numSolverIterations", "steps/s", "real-time factor"], rows)
    rate = sum(rates.values()) / len(rates)
    paper_steps = _preset_steps("paper")
    sec.add("paper preset physics steps", paper_steps, "steps",
            note=f"{len(preset_specs('paper'))} trials; standing beyond {PHYSICAL_STAND_S} s is synthesised")
    sec.add("paper preset, --jobs 2 (estimate)", round(paper_steps / (2 * rate) / 60.0, 1), "min",
            note="from the rate above on two free cores (the issue's limit: 30 min)")
    quick_steps = _preset_steps("quick")
    sec.add("quick preset, --jobs 2 (estimate)", round(quick_steps / (2 * rate), 1), "s",
            note="(the issue's limit: 60 s)")
    if os.environ.get("LIMBWATCH_BENCH_PAPER") == "1":
        try:  # the workers inherit the affinity: give them every core again
            os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
        except (AttributeError, OSError):
            pass
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            simulate_dataset(Path(tmp) / "paper", preset="paper", jobs=2)
            sec.add("paper preset, --jobs 2 (measured)", round((time.perf_counter() - t0) / 60.0, 1), "min")
    sec.notes.append("Control and physics at 1 kHz (dt 1 ms), 30 solver iterations; the Python control loop "
                     "(servo, motor model, gait) costs about a third of each step.")
    return [sec]


if __name__ == "__main__":  # pragma: no cover
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true")
    run(ap.parse_args().small)
