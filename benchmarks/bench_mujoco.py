"""The MuJoCo robots' simulation speed: real-time factor per core per robot and controller, pool time estimates.

The real-time factor is simulated seconds per CPU second on one core: physics, controller, servo, sensors
and the bag written (a 10 s gait, 1 s standing either side). The ``pool`` and ``intact-hour`` presets'
times with ``--jobs 2`` are estimated from the measured rates and the presets' simulated seconds (set
``LIMBWATCH_BENCH_MJ_POOL=1`` to run both robots' pools instead, ~2-4 min on two free cores).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

try:
    from benchmarks.common import Section, pin_one_core
except ImportError:  # run as a script
    from common import Section, pin_one_core

from limbwatch.sim.mujoco.control import Controller, MjGait
from limbwatch.sim.mujoco.dataset import mj_preset_specs, simulate_mj_dataset
from limbwatch.sim.mujoco.engine import SETTLE_S, MjTrialSpec, run_mj_trial
from limbwatch.sim.mujoco.models import ROBOTS


def _rate(spec: MjTrialSpec, out: Path) -> float:
    """Simulated seconds per CPU second of one trial, its bag written."""
    t0 = time.process_time()
    run = run_mj_trial(spec)
    run.write_bag(out / f"{spec.robot}-{spec.controller.value}", spec.robot)
    return (spec.duration_s + SETTLE_S) / (time.process_time() - t0)


def _sim_s(robot: str, preset: str) -> float:
    return sum(s.duration_s + SETTLE_S for s in mj_preset_specs(robot, preset))


def _a1_pool_estimate_s() -> float:
    """The A1's ``pool`` preset on two cores, from one trial's rate."""
    from limbwatch.sim.a1.dataset import a1_preset_specs
    from limbwatch.sim.a1.engine import SETTLE_S as A1_SETTLE_S
    from limbwatch.sim.a1.engine import A1TrialSpec, run_a1_trial

    spec = A1TrialSpec(0, 0, controller="cpg", gait_s=4.0)
    t0 = time.process_time()
    run_a1_trial(spec)
    rate = (spec.duration_s + A1_SETTLE_S) / (time.process_time() - t0)
    return sum(s.duration_s + A1_SETTLE_S for s in a1_preset_specs("pool")) / (2 * rate)


def run(small: bool = False) -> list[Section]:
    pin_one_core()
    sec = Section("MuJoCo robots' simulator (one core)")
    gait_s = 4.0 if small else 10.0
    rows, rates = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        _rate(MjTrialSpec(0, 0, gait_s=1.0), Path(tmp))  # warm-up: imports, the bag writer's type store
        for robot in ROBOTS:
            cfg = ROBOTS[robot]
            rs = []
            for c in (Controller.CLOSED, Controller.CPG):
                spec = MjTrialSpec(0, 0, robot=robot, controller=c, gait=MjGait.TROT, gait_s=gait_s)
                rs.append(_rate(spec, Path(tmp)))
            rates[robot] = sum(rs) / len(rs)
            rows.append([robot, f"{1 / cfg.dt_s:.0f} Hz", f"{cfg.log_rate_hz:.0f} Hz", round(rs[0], 1),
                         round(rs[1], 1)])
    sec.table("Real-time factor (simulated s per CPU s, bag written)",
              ["robot", "physics + control", "log", "closed-loop trot", "CPG"], rows)
    for preset in ("pool", "intact-hour"):
        total = 0.0
        for robot in ROBOTS:
            sim = _sim_s(robot, preset)
            est = sim / (2 * rates[robot])
            total += est
            sec.add(f"{robot} {preset}, --jobs 2 (estimate)", round(est / 60.0, 1), "min",
                    note=f"{len(mj_preset_specs(robot, preset))} trials, {sim:,.0f} s simulated")
        sec.add(f"both robots' {preset}, --jobs 2 (estimate)", round(total / 60.0, 1), "min",
                note="on two free cores")
        if preset == "pool":
            a1 = _a1_pool_estimate_s()
            sec.add("the A1's pool (PyBullet, both families), --jobs 2 (estimate)", round(a1 / 60.0, 1), "min",
                    note="from one 4 s CPG trial's rate (the closed loop's is about the same: bench_sim)")
            sec.add("A1 + Aliengo + B2 pools, --jobs 2 (estimate)", round((a1 + total) / 60.0, 1), "min",
                    note="issue 28: the whole pool <= 30 min on 2 cores (plus the Minitaur's share)")
    if os.environ.get("LIMBWATCH_BENCH_MJ_POOL") == "1":
        try:  # the workers inherit the affinity: give them every core again
            os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
        except (AttributeError, OSError):
            pass
        with tempfile.TemporaryDirectory() as tmp:
            for robot in ROBOTS:
                t0 = time.perf_counter()
                simulate_mj_dataset(Path(tmp) / robot, robot=robot, preset="pool", jobs=2)
                sec.add(f"{robot} pool, --jobs 2 (measured)", round((time.perf_counter() - t0) / 60.0, 1), "min")
    sec.notes.append("Physics and control at the models' own 2 ms step (MuJoCo's Newton solver, the models' "
                     "options); the Python controller and servo cost about as much as mj_step.")
    return [sec]


if __name__ == "__main__":  # pragma: no cover
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true")
    run(ap.parse_args().small)
