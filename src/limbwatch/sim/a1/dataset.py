"""Simulated A1 datasets: presets, parallel runs, ``manifest.csv`` (with a ``fault`` column), validation.

A dataset is a pure function of ``(preset, seed, clean)``: each trial's spec is drawn
from ``default_rng([seed, index])``, each trial runs in its own PyBullet client and a
worker returns the CSV's bytes, which the driver writes; so the files are the same
whatever ``jobs`` ran them.

Files: ``<condition>/trial_<index>.csv`` (condition ``N`` or the faulty limb, as for the
Minitaur), JointState CSV (:mod:`limbwatch.jointcsv`). The manifest has the Minitaur's
columns plus ``fault`` (``lost``, ``lower``, ``locked``, ``weak``; empty when intact),
``fault_joint`` (hip, thigh or calf for locked and weak), ``gait``, ``robot`` and ``weak_limited_s``; the
condition stays the limb, so the detectors and the Diagnoser read it unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limbwatch.errors import SimulationError
from limbwatch.fsutil import atomic_write_bytes
from limbwatch.limbs import DISPLAY_ORDER, Limb
from limbwatch.sim.a1.engine import A1TrialSpec, run_a1_trial
from limbwatch.sim.a1.gait import Gait
from limbwatch.limbs import FaultKind
from limbwatch.sim.a1.robot import JOINTS
from limbwatch.sim.runs import (JOINT_MANIFEST_COLUMNS, finish_joint_dataset, format_joint_validation,
                                joint_manifest_row, joint_validation, run_local, timed_summary, write_csv,
                                write_results)

#: ``weak_limited_s``: a weak motor's seconds of gait with its driver clipping at the weak limit (the simulator's
#: ground truth: 0 means the logs are an intact motor's); empty for the other kinds.
#: ``controller`` (``closed``, ``cpg``) and ``engine`` (``pybullet``): the columns every simulated 12-joint robot has
#: (issue 28; the MuJoCo robots' manifests too).
A1_MANIFEST_COLUMNS = JOINT_MANIFEST_COLUMNS
FAULT_KINDS = (FaultKind.LOST, FaultKind.LOWER, FaultKind.LOCKED, FaultKind.WEAK)


@dataclass(frozen=True)
class A1Preset:
    name: str
    intact: int  # intact trials (gaits alternate trot, walk)
    per_limb_kind: int  # whole-trial faults per limb and kind
    midrun_per_kind: int  # mid-run faults per kind (limbs in turn)
    gait_s: tuple[float, float]
    stand_s: tuple[float, float]
    kinds: tuple[FaultKind, ...] = FAULT_KINDS
    gaits: tuple[Gait, ...] = (Gait.TROT, Gait.WALK)
    #: The controller families in turn (issue 28's pool: both; the other presets: the closed loop only).
    controllers: tuple[str, ...] = ("closed",)


A1_PRESETS: dict[str, A1Preset] = {
    # Three trials, for determinism and per-kind checks.
    "tiny": A1Preset("tiny", intact=1, per_limb_kind=0, midrun_per_kind=0, gait_s=(3.0, 3.0), stand_s=(0.5, 0.5)),
    # Every limb x kind once, each kind once mid-run, six intact: 26 short trials (~2 min on 2 cores).
    "quick": A1Preset("quick", intact=6, per_limb_kind=1, midrun_per_kind=1, gait_s=(6.0, 6.0),
                      stand_s=(1.0, 1.5)),
    # The study's scale: 60 intact, 5 per limb x kind, 4 mid-run per kind; 25-40 s of gait.
    "paper": A1Preset("paper", intact=60, per_limb_kind=5, midrun_per_kind=4, gait_s=(25.0, 40.0),
                      stand_s=(2.0, 4.0)),
    # Variety: both gaits over a wider speed range, 20 intact, 2 per limb x kind, 2 mid-run per kind.
    "zoo": A1Preset("zoo", intact=20, per_limb_kind=2, midrun_per_kind=2, gait_s=(10.0, 20.0),
                    stand_s=(1.0, 3.0)),
    # An hour of intact motion for false alarms per hour: 120 intact trials of 27-33 s, trot and walk in turn.
    "intact-hour": A1Preset("intact-hour", intact=120, per_limb_kind=0, midrun_per_kind=0, gait_s=(27.0, 33.0),
                            stand_s=(2.0, 4.0)),
    # The A1's share of issue 28's evaluation pool: both controller families (the closed loop's trot and walk, the
    # open-loop CPG), 16 intact, 4 per limb x kind, 8 mid-run per kind; 10-15 s of gait (as the MuJoCo robots').
    "pool": A1Preset("pool", intact=16, per_limb_kind=4, midrun_per_kind=8, gait_s=(10.0, 15.0), stand_s=(1.0, 2.0),
                     controllers=("closed", "cpg")),
}


def _spec(index: int, seed: int, pr: A1Preset, limb: Limb | None, kind: FaultKind | None, midrun: bool,
          clean: bool, gait: Gait, controller: str = "closed") -> A1TrialSpec:
    rng = np.random.default_rng([seed, index])
    gait_s = float(np.round(rng.uniform(*pr.gait_s), 1))
    lo, hi = (0.15, 0.3) if gait is Gait.WALK else (0.2, 0.45)
    if pr.name == "zoo":
        lo, hi = lo * 0.7, hi * 1.25
    joint = None
    if kind is FaultKind.LOCKED:
        joint = JOINTS[int(rng.integers(3))]
    elif kind is FaultKind.WEAK:
        joint = "calf"  # the knee motor carries the stance load: the one a weak motor shows in
    return A1TrialSpec(
        index=index, seed=seed, limb=limb, fault=kind, fault_joint=joint,
        weak_scale=float(np.round(rng.uniform(0.3, 0.5), 3)),
        fault_time_s=float(np.round(rng.uniform(0.3, 0.6) * gait_s, 3)) if midrun else None,
        gait=gait, speed_mps=float(np.round(rng.uniform(lo, hi), 2)), gait_s=gait_s,
        stand_before_s=float(np.round(rng.uniform(*pr.stand_s), 2)),
        stand_after_s=float(np.round(rng.uniform(*pr.stand_s), 2)),
        friction=float(rng.uniform(0.7, 1.1)), payload_kg=float(rng.uniform(0.0, 1.0)),
        battery_v=float(rng.uniform(20.5, 22.5)),
        motor_strength=tuple(float(x) for x in rng.uniform(0.97, 1.03, 12)),
        start_yaw_rad=float(rng.uniform(-0.1, 0.1)), boot_ms=int(rng.integers(1500, 9000)), clean=clean,
        # drawn last: the closed-loop presets' specs are as they were before the CPG came
        controller=controller, cpg_freq_hz=float(np.round(rng.uniform(2.0, 2.8), 2)),
        cpg_thigh_amp_rad=float(np.round(rng.uniform(0.12, 0.2), 3)))


def a1_preset_specs(preset: str | A1Preset, *, seed: int = 0, clean: bool = False) -> list[A1TrialSpec]:
    """The trial specs of a preset, in file order: intact, whole-trial faults (limb x kind), mid-run faults."""
    if isinstance(preset, str):
        if preset not in A1_PRESETS:
            raise SimulationError(f"unknown A1 preset {preset!r} (choose from {', '.join(A1_PRESETS)})")
        preset = A1_PRESETS[preset]
    pr = preset
    plan: list[tuple[Limb | None, FaultKind | None, bool]] = [(None, None, False)] * pr.intact
    if pr.name == "tiny":
        plan += [(Limb.RF, FaultKind.LOCKED, False), (Limb.LB, FaultKind.LOST, True)]
    for kind in pr.kinds:
        for limb in DISPLAY_ORDER:
            plan += [(limb, kind, False)] * pr.per_limb_kind
    for kind in pr.kinds:
        plan += [(DISPLAY_ORDER[(k + FAULT_KINDS.index(kind)) % 4], kind, True) for k in range(pr.midrun_per_kind)]
    nc = len(pr.controllers)
    return [_spec(i, seed, pr, limb, kind, midrun, clean, pr.gaits[(i // nc) % len(pr.gaits)], pr.controllers[i % nc])
            for i, (limb, kind, midrun) in enumerate(plan)]


def trial_relpath(spec: A1TrialSpec) -> str:
    return f"{'N' if spec.limb is None else spec.limb.name}/trial_{spec.index:03d}.csv"


def simulate_a1_one(spec: A1TrialSpec) -> tuple[int, bytes, dict]:
    """Run one trial: ``(index, CSV bytes, summary)``; what the workers run."""
    t0 = time.perf_counter()
    run = run_a1_trial(spec)
    return spec.index, run.csv, timed_summary(run, t0, spec.physics.dt_s)


def write_a1_manifest(path: Path, specs: list[A1TrialSpec], summaries: dict[int, dict]) -> None:
    write_csv(path, _manifest(specs, summaries))


def _manifest(specs: list[A1TrialSpec], summaries: dict[int, dict]) -> list[list]:
    return [A1_MANIFEST_COLUMNS, *(joint_manifest_row(trial_relpath(s), s, summaries[s.index], robot="a1",
                                                      controller=s.controller, engine="pybullet") for s in specs)]


def simulate_a1_dataset(out_dir, *, preset: str | A1Preset = "quick", seed: int = 0, jobs: int = 1, clean: bool = False,
                        progress: bool = False) -> Path:
    """Simulate an A1 preset into ``out_dir``: CSVs, ``manifest.csv``, ``validation.json``, ``timing.json``."""
    specs = a1_preset_specs(preset, seed=seed, clean=clean)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    by_index = {s.index: s for s in specs}
    summaries, wall = write_results(
        run_local(simulate_a1_one, specs, jobs),
        lambda index, data: atomic_write_bytes(out / trial_relpath(by_index[index]), data),
        total=len(specs), desc="simulate a1", progress=progress)
    return finish_joint_dataset(out, specs, summaries, wall, jobs=jobs, manifest=_manifest(specs, summaries),
                                validation=a1_validation,
                                meta={"robot": "a1", "preset": preset if isinstance(preset, str) else preset.name,
                                      "seed": seed, "clean": clean})


#: Checks: intact trials upright and at the commanded speed (as for the Minitaur); the open-loop CPG (no speed loop)
#: upright and forward at a third of its nominal speed or more.
A1_THRESHOLDS = {"intact_upright_share": 0.95, "intact_speed_tolerance": 0.20, "cpg_min_speed_ratio": 0.33}


def a1_validation(summaries: list[dict]) -> dict:
    """Per group (intact by gait; faults by kind, whole-trial or mid-run, the CPG's apart): upright share, speed
    ratio, gait Hz; the checks (:func:`limbwatch.sim.runs.joint_validation`)."""
    return joint_validation(summaries, A1_THRESHOLDS, cpg_faults_apart=True)


format_a1_validation = format_joint_validation
