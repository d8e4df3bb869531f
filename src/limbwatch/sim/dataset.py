"""Simulated datasets: presets, parallel execution (local processes or Ray), manifest and validation.

A dataset is a pure function of ``(preset, seed, clean, lost_leg)``: the trial specs are
drawn from ``default_rng([seed, index])``, each trial runs in its own PyBullet
client, and a worker returns the file's bytes, which the driver writes; so the
files are identical whatever ``jobs`` or executor ran them.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from limbwatch.dataset import MANIFEST_COLUMNS, write_manifest
from limbwatch.errors import SimulationError
from limbwatch.fsutil import atomic_write_bytes
from limbwatch.limbs import ARRAY_ORDER, Condition, FaultKind
from limbwatch.sim.cyclic import GaitKind
from limbwatch.sim.engine import (MINITAUR_FAULT_KINDS, MOTOR_NAMES, SensorNoise, TrialSpec, fault_fields, random_spec,
                                  run_trial)
from limbwatch.sim.gaits import Policy, StumpPose
from limbwatch.sim.robot import Terrain
from limbwatch.sim.runs import intact_checks, run_local, timing_report, write_csv, write_json, write_results
from limbwatch.sim.serial import render_log
from limbwatch.trial import Trial

LOST_CONDITIONS = (Condition.LF, Condition.RF, Condition.LB, Condition.RB)


@dataclass(frozen=True)
class Preset:
    """How many trials of each kind, and how long."""

    name: str
    counts: tuple[tuple[Condition, int], ...]
    midrun_per_limb: int
    gait_s: tuple[float, float]  # range of the gait's duration
    total_s: tuple[float, float] | None = None  # range of the whole trial (standing fills the rest)
    stand_s: tuple[float, float] = (2.0, 3.0)  # range of each standing period when total_s is None

    @property
    def n_trials(self) -> int:
        return sum(n for _, n in self.counts) + self.midrun_per_limb * len(LOST_CONDITIONS)


@dataclass(frozen=True)
class ZooPreset:
    """Several gaits on varied ground with randomised robots (see :func:`zoo_specs`).

    Per gait: ``intact`` intact trials, ``lost_per_limb`` whole-trial lost-limb trials of each limb and
    ``midrun_per_limb`` mid-run losses of each limb. The pronk's whole-trial lost-limb trials cycle through
    the tripedal gait with each :class:`StumpPose` and the controller-unaware quadrupedal pronk; the other
    gaits have no tripedal gait, so theirs are all controller-unaware.
    """

    name: str
    gaits: tuple[GaitKind, ...]
    intact: int
    lost_per_limb: int
    midrun_per_limb: int
    gait_s: tuple[float, float]
    stand_s: tuple[float, float] = (2.0, 3.0)
    #: Further mid-run losses per gait, one limb each, the limb in turn (LF for the first gait, RF next...).
    midrun_rotating: int = 0

    @property
    def n_trials(self) -> int:
        per_gait = self.intact + (self.lost_per_limb + self.midrun_per_limb) * len(LOST_CONDITIONS)
        return len(self.gaits) * (per_gait + self.midrun_rotating)


@dataclass(frozen=True)
class FaultPreset:
    """The pronk with the Minitaur's fault kinds (issue 13; see :func:`fault_specs`): ``intact`` intact trials,
    ``per_limb_kind`` whole-trial faults of each limb and kind, ``midrun_per_kind`` mid-run faults of each kind
    (the limbs in turn). The manifest gains ``fault`` and ``fault_motor``."""

    name: str
    intact: int
    per_limb_kind: int
    midrun_per_kind: int
    gait_s: tuple[float, float]
    stand_s: tuple[float, float] = (2.0, 3.0)
    kinds: tuple[FaultKind, ...] = MINITAUR_FAULT_KINDS
    #: A weak motor's driver current limit, drawn per trial: this share of its rating.
    weak_scale: tuple[float, float] = (0.3, 0.5)

    @property
    def n_trials(self) -> int:
        return self.intact + len(self.kinds) * (self.per_limb_kind * len(LOST_CONDITIONS) + self.midrun_per_kind)


#: Commanded speed per gait (m/s): the range each gait tracks on flat ground (docs/simulator.md).
ZOO_SPEEDS_MPS: dict[GaitKind, tuple[float, float]] = {
    GaitKind.PRONK: (0.15, 0.75), GaitKind.BOUND: (0.2, 0.4), GaitKind.TROT: (0.2, 0.5), GaitKind.WALK: (0.1, 0.22),
}
#: What the zoo draws per trial (uniform ranges).
ZOO_VARIATION = {
    "slope_deg": (-10.0, 10.0), "roughness_m": (0.0, 0.012), "body_mass_scale": (0.8, 1.2),
    "motor_strength_common": (0.85, 1.1), "motor_strength_each": (0.97, 1.03), "friction": (0.5, 1.1),
    "noise_scale": (0.5, 2.0), "latency_ms": (0, 4),
}
#: The pronk's whole-trial lost-limb controllers, in turn: the tripedal gait with each stump pose, then unaware.
PRONK_LOST_CONTROLLERS: tuple[StumpPose | None, ...] = (StumpPose.STOW, StumpPose.TOUCHDOWN, StumpPose.FOLLOW, None)

ALL_GAITS = (GaitKind.PRONK, GaitKind.BOUND, GaitKind.TROT, GaitKind.WALK)

PRESETS: dict[str, Preset | ZooPreset | FaultPreset] = {
    # Small enough for the demo and the tests (< 1 min on 2 cores).
    "quick": Preset("quick", ((Condition.N, 5), (Condition.LF, 3), (Condition.RF, 3), (Condition.LB, 3),
                              (Condition.RB, 3)), midrun_per_limb=1, gait_s=(12.0, 12.0), stand_s=(2.0, 3.0)),
    # The study's dataset: 70 intact, 30 LF, 15 RF, 24 LB, 31 RB, 60-120 s each, plus mid-run faults.
    "paper": Preset("paper", ((Condition.N, 70), (Condition.LF, 30), (Condition.RF, 15), (Condition.LB, 24),
                              (Condition.RB, 31)), midrun_per_limb=5, gait_s=(25.0, 40.0), total_s=(60.0, 120.0)),
    # The closed loop's larger set (issue 14): 20 mid-run losses per limb, as the paper preset draws them.
    "closed-loop": Preset("closed-loop", (), midrun_per_limb=20, gait_s=(25.0, 40.0), total_s=(60.0, 120.0)),
    # Over an hour of intact pronking (120 x 30-36 s of gait), to measure false alarms per hour.
    "intact-hour": Preset("intact-hour", ((Condition.N, 120),), midrun_per_limb=0, gait_s=(30.0, 36.0),
                          stand_s=(2.0, 3.0)),
    # Two trials, for determinism checks.
    "tiny": Preset("tiny", ((Condition.N, 1), (Condition.LF, 1)), midrun_per_limb=0, gait_s=(4.0, 4.0),
                   stand_s=(1.0, 1.5)),
    # Four gaits x five conditions, whole-trial and mid-run, on varied ground (issue 11).
    "zoo": ZooPreset("zoo", ALL_GAITS, intact=5, lost_per_limb=3, midrun_per_limb=2, gait_s=(10.0, 12.0)),
    # The same, one trial of each kind per gait and short (a mid-run loss of one limb per gait).
    "zoo-quick": ZooPreset("zoo-quick", ALL_GAITS, intact=1, lost_per_limb=1, midrun_per_limb=0, gait_s=(4.0, 4.0),
                           stand_s=(1.0, 1.5), midrun_rotating=1),
    # One intact trial and one mid-run loss per gait, 2 s of gait: for tests (choose gaits with ``gaits``).
    "zoo-tiny": ZooPreset("zoo-tiny", ALL_GAITS, intact=1, lost_per_limb=0, midrun_per_limb=0, gait_s=(2.0, 2.0),
                          stand_s=(0.5, 0.8), midrun_rotating=1),
    # Ten more intact trials per gait, as the zoo draws them: with another seed, the intact motion the
    # unlabeled protocol calibrates on, tripled (the cause experiment of docs/generalisation.md).
    "zoo-intact": ZooPreset("zoo-intact", ALL_GAITS, intact=10, lost_per_limb=0, midrun_per_limb=0,
                            gait_s=(10.0, 12.0)),
    # Fault kinds (issue 13): lost, weak and locked motor, whole-trial and mid-run. For tests and CI: every
    # limb x kind once, each kind once mid-run, four intact; 6 s of gait.
    "faults-quick": FaultPreset("faults-quick", intact=4, per_limb_kind=1, midrun_per_kind=1, gait_s=(6.0, 6.0),
                                stand_s=(1.0, 1.5)),
    # Paper-like but affordable: 20 intact, 3 per limb x kind, 4 mid-run per kind; 25-40 s of gait.
    "faults": FaultPreset("faults", intact=20, per_limb_kind=3, midrun_per_kind=4, gait_s=(25.0, 40.0),
                          stand_s=(2.0, 3.0)),
}


def parse_gaits(gaits: Iterable[str | GaitKind]) -> tuple[GaitKind, ...]:
    """Gait names (``pronk``, ``bound``, ``trot``, ``walk``) as :class:`GaitKind`; an unknown name is refused."""
    out = []
    for g in gaits:
        try:
            out.append(GaitKind(g.strip().lower() if isinstance(g, str) else g))
        except ValueError:
            raise SimulationError(f"unknown gait {g!r} (choose from {', '.join(k.value for k in GaitKind)})") from None
    if not out:
        raise SimulationError("no gait given (choose from " + ", ".join(k.value for k in GaitKind) + ")")
    return tuple(dict.fromkeys(out))


def preset_specs(preset: str | Preset | ZooPreset, *, seed: int = 0, clean: bool = False,
                 lost_leg: StumpPose | str | None = None,
                 gaits: Iterable[str | GaitKind] | None = None) -> list[TrialSpec]:
    """The trial specs of a preset, in file order.

    ``lost_leg``: what the tripedal gait does with the stump; ``None``: the preset's own (``stow`` for the
    pronk presets, each pose in turn for a zoo preset). ``gaits``: a zoo preset's gaits (default all).
    Everything is checked here, before any trial runs or any file is written.
    """
    if isinstance(preset, str) and preset not in PRESETS:
        raise SimulationError(f"unknown preset {preset!r} (choose from {', '.join(sorted(PRESETS))})")
    pr = PRESETS[preset] if isinstance(preset, str) else preset
    if gaits is not None:
        kinds = parse_gaits(gaits)
        if not isinstance(pr, ZooPreset):
            raise SimulationError(f"preset {pr.name!r} is the pronk only; gaits are chosen with a zoo preset "
                                  f"({', '.join(k for k, v in PRESETS.items() if isinstance(v, ZooPreset))})")
        pr = replace(pr, gaits=kinds)
    if isinstance(pr, ZooPreset):
        return zoo_specs(pr, seed=seed, clean=clean, lost_leg=_pose(lost_leg) if lost_leg is not None else None)
    lost_leg = _pose(StumpPose.STOW if lost_leg is None else lost_leg)
    if isinstance(pr, FaultPreset):
        return fault_specs(pr, seed=seed, clean=clean, lost_leg=lost_leg)
    specs: list[TrialSpec] = []
    index = 0
    for midrun, groups in ((False, pr.counts), (True, tuple((c, pr.midrun_per_limb) for c in LOST_CONDITIONS))):
        for cond, n in groups:
            for k in range(n):
                rng = np.random.default_rng([seed, index, 99])
                gait = float(np.round(rng.uniform(*pr.gait_s), 1))
                if pr.total_s is not None:
                    total = float(rng.uniform(*pr.total_s))
                    rest = max(total - gait, 4.0)
                    share = float(rng.uniform(0.3, 0.7))
                    stand = (rest * share, rest * share)
                    spec = random_spec(index, seed, cond, gait_s=gait, stand_s=stand, clean=clean, midrun=midrun,
                                       policy=Policy.FIXED if k % 2 == 0 else Policy.RAIBERT)
                    spec = _with_after(spec, rest * (1 - share))
                else:
                    spec = random_spec(index, seed, cond, gait_s=gait, stand_s=pr.stand_s, clean=clean,
                                       midrun=midrun, policy=Policy.FIXED if k % 2 == 0 else Policy.RAIBERT)
                if spec.gait.lost_leg is not lost_leg:
                    spec = replace(spec, gait=replace(spec.gait, lost_leg=lost_leg))
                specs.append(spec)
                index += 1
    return specs


def zoo_specs(preset: ZooPreset, *, seed: int = 0, clean: bool = False,
              lost_leg: StumpPose | str | None = None) -> list[TrialSpec]:
    """The trial specs of a zoo preset, in file order (gait by gait; see :class:`ZooPreset`).

    Each trial draws its ground, robot and sensors from ``default_rng([seed, index, 98])`` within
    :data:`ZOO_VARIATION`. The pronk's lost-limb trials cycle through :data:`PRONK_LOST_CONTROLLERS` (with
    ``lost_leg`` given, every tripedal trial uses that pose instead). Mid-run losses keep the gait running.
    ``policy`` of the manifest is the gait's name.
    """
    fixed_pose = None if lost_leg is None else StumpPose(lost_leg)
    v = ZOO_VARIATION
    specs: list[TrialSpec] = []
    index = 0
    for gait in preset.gaits:
        plan: list[tuple[Condition, bool, StumpPose | None]] = [(Condition.N, False, None)] * preset.intact
        for cond in LOST_CONDITIONS:
            for k in range(preset.lost_per_limb):
                if gait is GaitKind.PRONK:
                    ctl = PRONK_LOST_CONTROLLERS[(k + LOST_CONDITIONS.index(cond)) % len(PRONK_LOST_CONTROLLERS)]
                    if ctl is not None and fixed_pose is not None:
                        ctl = fixed_pose
                else:
                    ctl = None
                plan.append((cond, False, ctl))
        for k in range(preset.midrun_per_limb * len(LOST_CONDITIONS)):
            plan.append((LOST_CONDITIONS[k % len(LOST_CONDITIONS)], True, None))
        for k in range(preset.midrun_rotating):
            plan.append((LOST_CONDITIONS[(preset.gaits.index(gait) + k) % len(LOST_CONDITIONS)], True, None))
        for k, (cond, midrun, pose) in enumerate(plan):
            rng = np.random.default_rng([seed, index, 98])
            gait_s = float(np.round(rng.uniform(*preset.gait_s), 1))
            stepping = Policy.FIXED if k % 2 == 0 else Policy.RAIBERT
            spec = random_spec(index, seed, cond, gait_s=gait_s, stand_s=preset.stand_s, clean=clean, midrun=midrun,
                               policy=stepping, speed_range_mps=ZOO_SPEEDS_MPS[gait])
            noise = float(rng.uniform(*v["noise_scale"]))
            base = SensorNoise()
            common = float(rng.uniform(*v["motor_strength_common"]))
            terrain = Terrain(slope_deg=float(np.round(rng.uniform(*v["slope_deg"]), 2)),
                              roughness_m=float(np.round(rng.uniform(*v["roughness_m"]), 4)), heightfield=True,
                              seed=int(rng.integers(2**31)))
            spec = replace(
                spec, gait_kind=gait, label=gait.value, terrain=terrain, payload_kg=0.0,
                body_mass_scale=float(rng.uniform(*v["body_mass_scale"])),
                friction=float(rng.uniform(*v["friction"])),
                motor_strength=tuple(common * float(x) for x in rng.uniform(*v["motor_strength_each"], 8)),
                noise=replace(base, encoder_rad=base.encoder_rad * noise, velocity_mps=base.velocity_mps * noise,
                              current_a=base.current_a * noise, current_offset_a=base.current_offset_a * noise,
                              motor_velocity_rad_s=base.motor_velocity_rad_s * noise),
                latency_steps=int(rng.integers(v["latency_ms"][0], v["latency_ms"][1] + 1)),
                tripedal=pose is not None,
                gait=replace(spec.gait, lost_leg=pose if pose is not None else StumpPose.STOW))
            specs.append(spec)
            index += 1
    return specs


def fault_specs(preset: FaultPreset, *, seed: int = 0, clean: bool = False,
                lost_leg: StumpPose | str = StumpPose.STOW) -> list[TrialSpec]:
    """The trial specs of a fault-kind preset, in file order: intact, whole-trial faults (kind by kind, each limb
    ``per_limb_kind`` times), mid-run faults (kind by kind, the limbs in turn).

    Each trial is drawn as the pronk presets draw theirs (:func:`random_spec`, the stepping policy alternating);
    its fault from ``default_rng([seed, index, 97])``: the motor (alpha or beta) of a weak or locked fault, a weak
    motor's current limit (``preset.weak_scale`` of its rating). Whole-trial lost limbs run the tripedal gait
    (``lost_leg`` its stump pose), as in the pronk presets; every other fault keeps the plain pronk (the
    controller does not know), as every mid-run fault does.
    """
    pose = _pose(lost_leg)
    plan: list[tuple[Condition, FaultKind | None, bool]] = [(Condition.N, None, False)] * preset.intact
    for kind in preset.kinds:
        for cond in LOST_CONDITIONS:
            plan += [(cond, kind, False)] * preset.per_limb_kind
    for kind in preset.kinds:
        plan += [(LOST_CONDITIONS[(k + preset.kinds.index(kind)) % len(LOST_CONDITIONS)], kind, True)
                 for k in range(preset.midrun_per_kind)]
    specs: list[TrialSpec] = []
    for index, (cond, kind, midrun) in enumerate(plan):
        rng = np.random.default_rng([seed, index, 99])
        gait = float(np.round(rng.uniform(*preset.gait_s), 1))
        spec = random_spec(index, seed, cond, gait_s=gait, stand_s=preset.stand_s, clean=clean, midrun=midrun,
                           policy=Policy.FIXED if index % 2 == 0 else Policy.RAIBERT)
        frng = np.random.default_rng([seed, index, 97])
        motor = MOTOR_NAMES[int(frng.integers(len(MOTOR_NAMES)))]
        weak = float(np.round(frng.uniform(*preset.weak_scale), 3))
        if kind is not None:
            spec = replace(spec, fault=kind, fault_motor=motor if kind is not FaultKind.LOST else None,
                           weak_scale=weak if kind is FaultKind.WEAK else spec.weak_scale)
        if spec.gait.lost_leg is not pose:
            spec = replace(spec, gait=replace(spec.gait, lost_leg=pose))
        specs.append(spec)
    return specs


def _pose(lost_leg: StumpPose | str) -> StumpPose:
    try:
        return StumpPose(lost_leg)
    except ValueError:
        raise SimulationError(f"unknown lost-leg pose {lost_leg!r} (choose from "
                              f"{', '.join(p.value for p in StumpPose)})") from None


def _with_after(spec: TrialSpec, after_s: float) -> TrialSpec:
    return replace(spec, stand_before_s=float(np.round(spec.stand_before_s, 2)),
                               stand_after_s=float(np.round(after_s, 2)))


#: Output formats: the serial text log, or rosbag2 (MCAP storage) with a JointState topic.
FORMATS = ("text", "rosbag2")


def trial_relpath(spec: TrialSpec, fmt: str = "text") -> str:
    """``N/trial_000.txt``; a mid-run fault trial lives in its limb's folder (``LF/trial_170.txt``).
    As rosbag2, the bag folder ``N/trial_000``."""
    stem = f"{spec.condition.name}/trial_{spec.index:03d}"
    return stem if fmt == "rosbag2" else stem + ".txt"


def _write_trial(path: Path, data: bytes, fmt: str, motors: Trial | None = None) -> None:
    """The text log's bytes, or (rosbag2) the records the text log holds, exactly, as JointState
    messages (the Minitaur profile; :func:`limbwatch.bags.write_joint_bag`), with the motors' angles and
    velocities (``motors``, :attr:`TrialRun.motors`) as the motor joints' position and velocity."""
    if fmt == "rosbag2":
        from limbwatch.bags import write_joint_bag
        from limbwatch.logs import parse_log_bytes

        write_joint_bag(parse_log_bytes(data, source=str(path)), path, profile="minitaur", storage="mcap",
                        joint_fields=motors)
    else:
        atomic_write_bytes(path, data)


def simulate_one(spec: TrialSpec, with_motors: bool = False) -> tuple[int, bytes, dict, Trial | None]:
    """Run one trial: ``(index, file bytes, summary, motors)``; ``motors`` (the motors' angles and velocities,
    :attr:`TrialRun.motors`) only ``with_motors``, else None. Picklable; what local and Ray workers run."""
    t0 = time.perf_counter()
    run = run_trial(spec)
    data = render_log(run.trial, clean=spec.clean, rng=spec.rng(4), battery_v=spec.battery_v,
                      garbled_per_min=spec.artefacts.garbled_per_min)
    summary = run.summary()
    summary["wall_s"] = round(time.perf_counter() - t0, 3)
    summary["distance_m"] = round(run.distance_m, 4)
    summary["sim_s"] = round(run.steps * spec.physics.dt_s, 3)
    summary["duration_s"] = round(spec.duration_s, 3)
    return spec.index, data, summary, (run.motors if with_motors else None)


def _run_local(specs: list[TrialSpec], jobs: int, with_motors: bool = False):
    return run_local(simulate_one, specs, jobs, with_motors)


def _run_ray(specs: list[TrialSpec], jobs: int, address: str | None, with_motors: bool = False):
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - ray is a declared dependency
        raise SimulationError("the ray executor needs the 'ray' package") from exc
    started = False
    if not ray.is_initialized():
        ray.init(address=address, num_cpus=None if address else max(jobs, 1), include_dashboard=False,
                 log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(simulate_one)
        pending = [remote.remote(s, with_motors) for s in sorted(specs, key=lambda s: -s.gait_s)]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield ray.get(ref)
    finally:
        if started:
            ray.shutdown()


def simulate_dataset(out_dir, *, preset: str | Preset | ZooPreset | FaultPreset = "quick", seed: int = 0,
                     jobs: int = 1, clean: bool = False, executor: str = "local", address: str | None = None,
                     progress: bool = False, lost_leg: StumpPose | str | None = None, fmt: str = "text",
                     gaits: Iterable[str | GaitKind] | None = None) -> Path:
    """Simulate a preset into ``out_dir``: trial files, ``manifest.csv``, ``validation.json``; returns ``out_dir``.

    ``fmt``: ``text`` (serial logs) or ``rosbag2`` (one MCAP-storage bag folder per trial). ``preset``: a name of
    :data:`PRESETS`, or a preset object (a custom size, e.g. for tests)."""
    if fmt not in FORMATS:
        raise SimulationError(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    if isinstance(preset, str) and preset not in PRESETS:
        raise SimulationError(f"unknown preset {preset!r} (choose from {', '.join(sorted(PRESETS))})")
    if executor not in ("local", "ray"):
        raise SimulationError(f"unknown executor {executor!r} (choose local or ray)")
    specs = preset_specs(preset, seed=seed, clean=clean, lost_leg=lost_leg, gaits=gaits)  # checks them first
    pr = PRESETS[preset] if isinstance(preset, str) else preset
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    by_index = {s.index: s for s in specs}
    bag = fmt == "rosbag2"
    results = _run_local(specs, jobs, bag) if executor == "local" else _run_ray(specs, jobs, address, bag)
    summaries, wall = write_results(
        results, lambda index, data, motors: _write_trial(out / trial_relpath(by_index[index], fmt), data, fmt, motors),
        total=len(specs), desc=f"simulate {pr.name}", progress=progress)
    if isinstance(pr, FaultPreset):
        for spec in specs:  # every trial says its kind (empty when intact)
            summaries[spec.index].update(fault_fields(spec))
        write_csv(out / "manifest.csv", _fault_manifest_rows(specs, summaries, fmt))
    else:
        write_manifest(out / "manifest.csv", _manifest_rows(specs, summaries, fmt))
    if any(spec.label is not None for spec in specs):
        _write_trials_sidecar(out / TRIALS_SIDECAR, specs, summaries, fmt)
    report = _dataset_report(specs, summaries, preset=pr, seed=seed, clean=clean, lost_leg=lost_leg)
    write_json(out / "validation.json", report, sort_keys=True)
    write_json(out / "timing.json", timing_report(summaries, wall_s=wall, jobs=jobs, executor=executor, steps=True))
    return out


def _manifest_rows(specs: list[TrialSpec], summaries: dict[int, dict], fmt: str) -> list[dict]:
    return [{"file": trial_relpath(spec, fmt), "condition": spec.condition.name, "trial": spec.index,
             "speed_mps": f"{spec.speed_mps:.2f}", "distance_m": f"{summaries[spec.index]['distance_m']:.2f}",
             "policy": spec.policy_label, "fault_time_ms": spec.fault_time_ms} for spec in specs]


#: A fault-kind preset's manifest: the spec's columns, then the fault's kind and motor (empty when intact or lost).
FAULT_MANIFEST_COLUMNS = (*MANIFEST_COLUMNS, "fault", "fault_motor")


def _fault_manifest_rows(specs: list[TrialSpec], summaries: dict[int, dict], fmt: str) -> list[list]:
    rows: list[list] = [list(FAULT_MANIFEST_COLUMNS)]
    for spec, row in zip(specs, _manifest_rows(specs, summaries, fmt), strict=True):
        f = fault_fields(spec)
        row.update(fault=f["fault"], fault_motor=f["fault_motor"])
        rows.append(["" if row.get(c) is None else str(row[c]) for c in FAULT_MANIFEST_COLUMNS])
    return rows


def _dataset_report(specs: list[TrialSpec], summaries: dict[int, dict], *, preset: Preset | ZooPreset | FaultPreset,
                    seed: int, clean: bool, lost_leg: StumpPose | str | None) -> dict:
    """``validation.json``: the validation summary, the run's settings, a zoo preset's per-gait summary, a
    fault-kind preset's per-kind groups."""
    if isinstance(preset, FaultPreset):
        report = fault_validation([summaries[s.index] for s in specs])
    else:
        report = validation_summary([summaries[s.index] for s in specs])
    report["preset"] = preset.name
    report["seed"] = seed
    report["clean"] = clean
    if isinstance(preset, ZooPreset):
        report["lost_leg"] = "mixed" if lost_leg is None else StumpPose(lost_leg).value
        report["zoo"] = zoo_summary([summaries[s.index] for s in specs])
        report["ok"] = bool(report["ok"] and all(z["ok"] for z in report["zoo"].values()))
    else:
        report["lost_leg"] = StumpPose(lost_leg if lost_leg is not None else StumpPose.STOW).value
    return report


#: Per-trial conditions of a zoo dataset beside the manifest (the manifest keeps the spec's columns).
TRIALS_SIDECAR = "trials.csv"
SIDECAR_COLUMNS = ("file", "gait", "stepping", "controller", "stump_pose", "midrun", "speed_cmd_mps", "speed_mps",
                   "upright", "slope_deg", "roughness_m", "body_mass_scale", "friction", "motor_strength_mean",
                   "noise_scale", "latency_ms")


def _write_trials_sidecar(path: Path, specs: list[TrialSpec], summaries: dict[int, dict], fmt: str = "text") -> None:
    rows = [SIDECAR_COLUMNS]
    for spec in specs:
        s = dict(summaries[spec.index], file=trial_relpath(spec, fmt))
        s["midrun"] = int(bool(s["midrun"]))
        s["upright"] = int(bool(s["upright"]))
        rows.append(["" if s.get(c) is None else s.get(c) for c in SIDECAR_COLUMNS])
    write_csv(path, rows)


#: The issue's thresholds.
THRESHOLDS = {"intact_upright_share": 0.95, "intact_speed_tolerance": 0.20, "tripedal_upright_share": 0.80}


def _group_stats(items: list[dict]) -> dict:
    up = [s for s in items if s["upright"]]
    ratios = [s["speed_mps"] / s["speed_cmd_mps"] for s in up if s["speed_cmd_mps"] > 0]
    rms = {limb.name: round(float(np.mean([s["rms_current_a"][limb.name] for s in items])), 3)
           for limb in ARRAY_ORDER}
    return {
        "trials": len(items),
        "upright_share": round(len(up) / len(items), 4) if items else None,
        "speed_ratio_mean": round(float(np.mean(ratios)), 4) if ratios else None,
        "speed_ratio_min": round(float(np.min(ratios)), 4) if ratios else None,
        "speed_ratio_max": round(float(np.max(ratios)), 4) if ratios else None,
        "speed_within_20pct_share": round(float(np.mean([abs(r - 1) <= 0.2 for r in ratios])), 4)
        if ratios else None,
        "speed_mps_mean": round(float(np.mean([s["speed_mps"] for s in up])), 4) if up else None,
        "hop_frequency_hz_mean": round(float(np.mean([s["hop_frequency_hz"] for s in up])), 3) if up else None,
        "rms_current_a": rms,
    }


def validation_summary(summaries: Iterable[dict]) -> dict:
    """Per condition (mid-run fault trials apart): upright share, speed vs command, hop frequency, RMS current."""
    summaries = list(summaries)
    groups: dict[str, list[dict]] = {}
    for s in summaries:
        key = s["condition"] + ("@midrun" if s["midrun"] else "")
        groups.setdefault(key, []).append(s)
    order = [c.name for c in Condition] + [c.name + "@midrun" for c in LOST_CONDITIONS]
    per = {k: _group_stats(groups[k]) for k in order if k in groups}
    checks = {}
    if "N" in per:
        checks.update(intact_checks(per["N"], upright_min=THRESHOLDS["intact_upright_share"],
                                    speed_tolerance=THRESHOLDS["intact_speed_tolerance"]))
    for c in LOST_CONDITIONS:
        # The tripedal gait must stay up; a controller unaware of the loss (zoo trials) may fall.
        aware = [s for s in groups.get(c.name, []) if s.get("controller", "tripedal") == "tripedal"]
        if aware:
            v = _group_stats(aware)["upright_share"]
            checks[f"tripedal_upright_{c.name}"] = {"value": v, "min": THRESHOLDS["tripedal_upright_share"],
                                                   "ok": v >= THRESHOLDS["tripedal_upright_share"]}
    return {"conditions": per, "checks": checks, "ok": all(c["ok"] for c in checks.values()),
            "trials": [{k: v for k, v in s.items() if k not in ("wall_s",)} for s in summaries]}


#: The kind groups of a fault-kind preset's validation, in report order.
FAULT_GROUPS = ("N", *(k.value for k in MINITAUR_FAULT_KINDS), *(k.value + "@midrun" for k in MINITAUR_FAULT_KINDS))


def fault_validation(summaries: Iterable[dict]) -> dict:
    """A fault-kind preset's ``validation.json``: the pronk presets' summary (per condition, their checks) over
    the intact and lost-limb trials, so each keeps its meaning; ``kinds``: per kind, whole-trial and mid-run
    (``weak@midrun``...), the upright share, speed ratio, hop frequency and RMS currents, as the A1's groups;
    ``trials``: every trial."""
    summaries = list(summaries)
    report = validation_summary([s for s in summaries if s["fault"] in ("", FaultKind.LOST.value)])
    groups: dict[str, list[dict]] = {}
    for s in summaries:
        key = "N" if not s["fault"] else s["fault"] + ("@midrun" if s["midrun"] else "")
        groups.setdefault(key, []).append(s)
    report["kinds"] = {k: _group_stats(groups[k]) for k in FAULT_GROUPS if k in groups}
    report["trials"] = [{k: v for k, v in s.items() if k != "wall_s"} for s in summaries]
    return report


def _group_key(s: dict) -> str:
    if s["condition"] == "N":
        return "N"
    if s["midrun"]:
        return "lost@midrun"
    return "lost/" + (f"tripedal-{s['stump_pose']}" if s.get("controller") == "tripedal" else "unaware")


def zoo_summary(summaries: Iterable[dict]) -> dict:
    """Per gait: intact, whole-trial lost limb by controller (tripedal with each stump pose, unaware), mid-run.

    The per-gait checks: intact trials stay upright (>= 95 %) and reach their commanded speed on average
    within 30 % (the zoo's ground slopes up to 10 degrees and its robots vary, see docs/simulator.md).
    """
    summaries = list(summaries)
    out: dict = {}
    for gait in dict.fromkeys(s["gait"] for s in summaries):
        items = [s for s in summaries if s["gait"] == gait]
        groups: dict[str, list[dict]] = {}
        for s in items:
            groups.setdefault(_group_key(s), []).append(s)
        per = {k: _group_stats(v) for k, v in sorted(groups.items())}
        n = per.get("N")
        checks = {}
        if n is not None:
            checks.update(intact_checks(n, upright_min=THRESHOLDS["intact_upright_share"],
                                        speed_tolerance=ZOO_SPEED_TOLERANCE))
        out[gait] = {"groups": per, "checks": checks, "ok": all(c["ok"] for c in checks.values())}
    return out


#: A zoo gait's intact trials reach their commanded speed within this share on average.
ZOO_SPEED_TOLERANCE = 0.30


def format_validation(report: dict) -> str:
    """A short table of the validation summary."""
    lines = [f"{'condition':<12} {'n':>3} {'upright':>8} {'v/v_cmd':>8} {'hop Hz':>7}  RMS current A (LF LB RF RB)"]
    for name, g in report["conditions"].items():
        ratio = "-" if g["speed_ratio_mean"] is None else f"{g['speed_ratio_mean']:.2f}"
        hop = "-" if g["hop_frequency_hz_mean"] is None else f"{g['hop_frequency_hz_mean']:.2f}"
        rms = " ".join(f"{g['rms_current_a'][limb.name]:5.1f}" for limb in ARRAY_ORDER)
        lines.append(f"{name:<12} {g['trials']:>3} {g['upright_share']:>8.2f} {ratio:>8} {hop:>7}  {rms}")
    for name, c in report["checks"].items():
        lines.append(f"check {name}: {c['value']} -> {'ok' if c['ok'] else 'FAIL'}")
    if "kinds" in report:
        lines.append(f"{'fault kind':<14} {'n':>3} {'upright':>8} {'v/v_cmd':>8} {'hop Hz':>7}")
        for name, g in report["kinds"].items():
            ratio = "-" if g["speed_ratio_mean"] is None else f"{g['speed_ratio_mean']:.2f}"
            hop = "-" if g["hop_frequency_hz_mean"] is None else f"{g['hop_frequency_hz_mean']:.2f}"
            lines.append(f"{name:<14} {g['trials']:>3} {g['upright_share']:>8.2f} {ratio:>8} {hop:>7}")
    for gait, z in report.get("zoo", {}).items():
        lines.append(f"gait {gait}:")
        for name, g in z["groups"].items():
            ratio = "-" if g["speed_ratio_mean"] is None else f"{g['speed_ratio_mean']:.2f}"
            hop = "-" if g["hop_frequency_hz_mean"] is None else f"{g['hop_frequency_hz_mean']:.2f}"
            lines.append(f"  {name:<22} {g['trials']:>3} upright {g['upright_share']:.2f} v/v_cmd {ratio:>5} "
                         f"cycle Hz {hop}")
        for name, c in z["checks"].items():
            lines.append(f"  check {name}: {c['value']} -> {'ok' if c['ok'] else 'FAIL'}")
    return "\n".join(lines)
