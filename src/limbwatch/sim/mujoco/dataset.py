"""Simulated MuJoCo datasets: presets, parallel runs, one rosbag2/MCAP bag per trial, ``manifest.csv``.

A dataset is a pure function of ``(robot, preset, seed, clean)``: each trial's spec is drawn from
``default_rng([seed, index])`` and each worker writes its own bag (atomically), so the files are the same
whatever ``jobs`` ran them.

Files: ``<condition>/trial_<index>/`` (a rosbag2 folder: ``metadata.yaml`` and an ``.mcap`` with a
``sensor_msgs/msg/JointState`` topic ``/joint_states``; condition ``N`` or the faulty limb),
``profile.toml`` (the robot's shipped profile: the bags are read with it), ``manifest.csv`` (the A1's
columns plus ``controller``, ``engine``, ``stump_fraction`` and ``upright``), ``validation.json``,
``timing.json``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from limbwatch.errors import SimulationError
from limbwatch.fsutil import atomic_write_bytes
from limbwatch.limbs import DISPLAY_ORDER, FaultKind, Limb
from limbwatch.sim.mujoco.control import Controller, MjGait
from limbwatch.sim.mujoco.engine import MJ_FAULT_KINDS, MjTrialSpec, run_mj_trial
from limbwatch.sim.mujoco.models import ROBOTS, robot as robot_config
from limbwatch.sim.mujoco.robot import STUMP_FRACTION
from limbwatch.sim.runs import (JOINT_MANIFEST_COLUMNS, finish_joint_dataset, format_joint_validation,
                                joint_manifest_row, joint_validation, run_local, timed_summary, write_csv,
                                write_results)

MJ_MANIFEST_COLUMNS = (*JOINT_MANIFEST_COLUMNS, "stump_fraction", "upright")
CONTROLLERS = (Controller.CLOSED, Controller.CPG)


@dataclass(frozen=True)
class MjPreset:
    name: str
    intact: int  # intact trials (controllers in turn; the closed loop's gaits trot, walk in turn)
    per_limb_kind: int  # whole-trial faults per limb x kind (controllers in turn)
    midrun_per_kind: int  # mid-run faults per kind (limbs and controllers in turn)
    gait_s: tuple[float, float]
    stand_s: tuple[float, float]


MJ_PRESETS: dict[str, MjPreset] = {
    # Three short trials (the tests): intact closed-loop trot, a locked knee (CPG), a mid-run loss (closed loop).
    "tiny": MjPreset("tiny", intact=1, per_limb_kind=0, midrun_per_kind=0, gait_s=(4.0, 4.0), stand_s=(0.5, 0.5)),
    # Every limb x kind once, each kind twice mid-run, four intact: 22 short trials.
    "quick": MjPreset("quick", intact=4, per_limb_kind=1, midrun_per_kind=2, gait_s=(6.0, 6.0), stand_s=(1.0, 1.5)),
    # The robot's share of the evaluation pool: 16 intact, 4 per limb x kind (2 per controller), 8 mid-run per
    # kind (2 per limb); 10-15 s of gait: 6 trials per condition x kind, a half/half labelled split.
    "pool": MjPreset("pool", intact=16, per_limb_kind=4, midrun_per_kind=8, gait_s=(10.0, 15.0),
                     stand_s=(1.0, 2.0)),
    # Over an hour of intact motion (false alarms per hour): 120 trials of 29-35 s, both controllers, varied speeds.
    "intact-hour": MjPreset("intact-hour", intact=120, per_limb_kind=0, midrun_per_kind=0, gait_s=(29.0, 35.0),
                            stand_s=(1.0, 3.0)),
}


def _spec(robot: str, index: int, seed: int, pr: MjPreset, limb: Limb | None, kind: FaultKind | None,
          midrun: bool, controller: Controller, gait: MjGait, clean: bool) -> MjTrialSpec:
    cfg = robot_config(robot)
    rng = np.random.default_rng([seed, index])
    gait_s = float(np.round(rng.uniform(*pr.gait_s), 1))
    lo, hi = cfg.speed_trot_mps if gait is MjGait.TROT else cfg.speed_walk_mps
    return MjTrialSpec(
        index=index, seed=seed, robot=robot, limb=limb, fault=kind,
        weak_scale=float(np.round(rng.uniform(0.3, 0.5), 3)),
        stump_fraction=float(np.round(rng.uniform(*STUMP_FRACTION), 3)),
        fault_time_s=float(np.round(rng.uniform(0.3, 0.6) * gait_s, 3)) if midrun else None,
        controller=controller, gait=gait, speed_mps=float(np.round(rng.uniform(lo, hi), 2)),
        cpg_freq_hz=float(np.round(rng.uniform(*cfg.cpg_freq_hz), 2)),
        cpg_thigh_amp_rad=float(np.round(rng.uniform(*cfg.cpg_thigh_amp_rad), 3)),
        gait_s=gait_s, stand_before_s=float(np.round(rng.uniform(*pr.stand_s), 2)),
        stand_after_s=float(np.round(rng.uniform(*pr.stand_s), 2)),
        friction=float(rng.uniform(0.7, 1.1)), payload_kg=float(np.round(rng.uniform(0.0, cfg.payload_max_kg), 2)),
        motor_strength=tuple(float(x) for x in rng.uniform(0.97, 1.03, 12)),
        start_yaw_rad=float(rng.uniform(-0.1, 0.1)), boot_ms=int(rng.integers(1500, 9000)), clean=clean)


def mj_preset_specs(robot: str, preset: str | MjPreset, *, seed: int = 0, clean: bool = False) -> list[MjTrialSpec]:
    """The trial specs of a preset, in file order: intact, whole-trial faults (limb x kind), mid-run faults."""
    robot_config(robot)
    if isinstance(preset, str):
        if preset not in MJ_PRESETS:
            raise SimulationError(f"the {robot} has the presets {', '.join(MJ_PRESETS)}, not {preset!r}")
        preset = MJ_PRESETS[preset]
    pr = preset
    plan: list[tuple[Limb | None, FaultKind | None, bool, Controller]] = [
        (None, None, False, CONTROLLERS[i % 2]) for i in range(pr.intact)]
    if pr.name == "tiny":
        plan += [(Limb.RF, FaultKind.LOCKED, False, Controller.CPG), (Limb.LB, FaultKind.LOST, True, Controller.CLOSED)]
    for kind in MJ_FAULT_KINDS:
        for li, limb in enumerate(DISPLAY_ORDER):  # controllers in turn, starting with the other one per limb
            plan += [(limb, kind, False, CONTROLLERS[(r + li) % 2]) for r in range(pr.per_limb_kind)]
    for kind in MJ_FAULT_KINDS:
        plan += [(DISPLAY_ORDER[(k + MJ_FAULT_KINDS.index(kind)) % 4], kind, True, CONTROLLERS[(k // 4 + k) % 2])
                 for k in range(pr.midrun_per_kind)]
    specs = []
    closed = 0
    for i, (limb, kind, midrun, c) in enumerate(plan):
        gait = MjGait.TROT
        if c is Controller.CLOSED:
            gait = (MjGait.TROT, MjGait.WALK)[closed % 2]
            closed += 1
        specs.append(_spec(robot, i, seed, pr, limb, kind, midrun, c, gait, clean))
    return specs


def trial_relpath(spec: MjTrialSpec) -> str:
    return f"{'N' if spec.limb is None else spec.limb.name}/trial_{spec.index:03d}"


def profile_bytes(robot: str) -> bytes:
    """The robot's shipped profile (``limbwatch/profiles/<robot>.toml``)."""
    return (resources.files("limbwatch.profiles") / f"{robot}.toml").read_bytes()


def simulate_mj_one(spec: MjTrialSpec, out_dir: str) -> tuple[int, None, dict]:
    """Run one trial and write its bag under ``out_dir``: ``(index, None, summary)``; what the workers run."""
    t0 = time.perf_counter()
    run = run_mj_trial(spec)
    run.write_bag(Path(out_dir) / trial_relpath(spec), spec.robot)
    return spec.index, None, timed_summary(run, t0, spec.cfg.dt_s)


def write_mj_manifest(path: Path, specs: list[MjTrialSpec], summaries: dict[int, dict]) -> None:
    write_csv(path, _manifest(specs, summaries))


def _manifest(specs: list[MjTrialSpec], summaries: dict[int, dict]) -> list[list]:
    rows = []
    for s in specs:
        su = summaries[s.index]
        rows.append([*joint_manifest_row(trial_relpath(s), s, su, robot=s.robot, controller=s.controller.value,
                                         engine="mujoco"),
                     "" if s.fault is not FaultKind.LOST else f"{s.stump_fraction:.3f}", 1 if su["upright"] else 0])
    return [MJ_MANIFEST_COLUMNS, *rows]


def simulate_mj_dataset(out_dir, *, robot: str, preset: str | MjPreset = "quick", seed: int = 0, jobs: int = 1,
                        clean: bool = False, progress: bool = False) -> Path:
    """Simulate a MuJoCo robot's preset into ``out_dir`` (bags, ``profile.toml``, ``manifest.csv``, ``validation.json``,
    ``timing.json``)."""
    specs = mj_preset_specs(robot, preset, seed=seed, clean=clean)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "profile.toml", profile_bytes(robot))
    summaries, wall = write_results(run_local(simulate_mj_one, specs, jobs, str(out)), lambda index, data: None,
                                    total=len(specs), desc=f"simulate {robot}", progress=progress)
    return finish_joint_dataset(out, specs, summaries, wall, jobs=jobs, manifest=_manifest(specs, summaries),
                                validation=mj_validation,
                                meta={"robot": robot, "engine": "mujoco",
                                      "preset": preset if isinstance(preset, str) else preset.name, "seed": seed,
                                      "clean": clean})


#: Intact trials upright; the closed loop at its commanded speed; the open-loop CPG moving forward at no less
#: than a third of its nominal speed (it has no speed loop: its feet slip).
MJ_THRESHOLDS = {"intact_upright_share": 0.95, "intact_speed_tolerance": 0.20, "cpg_min_speed_ratio": 0.33}


def mj_validation(summaries: list[dict]) -> dict:
    """Per group (intact by controller and gait; faults by kind, whole-trial or mid-run): upright share, speed
    ratio, gait Hz; the checks on the intact trials (:func:`limbwatch.sim.runs.joint_validation`)."""
    return joint_validation(summaries, MJ_THRESHOLDS)


format_mj_validation = format_joint_validation


__all__ = ["MJ_PRESETS", "MJ_MANIFEST_COLUMNS", "ROBOTS", "mj_preset_specs", "simulate_mj_dataset"]
