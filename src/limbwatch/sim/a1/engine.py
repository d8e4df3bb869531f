"""One simulated A1 trial: standing, a gait, standing again; logged as a JointState CSV at 500 Hz.

Control and physics run at 1 kHz: the gait (:mod:`limbwatch.sim.a1.gait`) gives
joint targets, a PD servo the torque commands, the motor model
(:mod:`limbwatch.sim.a1.motor`: current limit, back-EMF, battery voltage) the
winding currents and the shaft torques applied. Every second step is logged
(500 Hz, the rate of Unitree's ``legged_sdk`` low-level loop, ``dt = 0.002``) with
sensor noise: encoder noise and quantisation, velocity noise, a per-motor current
offset and noise; the effort is the driver's estimate from the measured current
(``k_t G i``, nominal constants), as Unitree's ``tauEst``. Unless ``clean``: time-stamp
jitter and lost messages (missing rows), as in a recorded topic. The Minitaur
simulator's serial artefacts (banners, partial and garbled lines) have no
counterpart in a CSV export and are not made.

All randomness comes from ``numpy.random.default_rng([seed, index, stream])``:
same spec, same bytes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from limbwatch.errors import SimulationError
from limbwatch.jointcsv import LEG_ORDER, format_joint_csv, parse_joint_csv
from limbwatch.limbs import FaultKind, Limb
from limbwatch.sim.a1 import gait as gt
from limbwatch.sim.a1 import motor as mot
from limbwatch.sim.a1.robot import JOINTS, LEG_LIMB, LEGS, LIMB_LEG, A1Physics, A1Robot
from limbwatch.sim.legs import CpgGait, CpgParams, LegGeometry
from limbwatch.sim.runs import (GaitStats, JointRun, Plant, TrialPlan, TrialTimeline, WeakTruth, joint_sensors,
                                run_steps, topic_artefacts)
from limbwatch.trial import Trial

CONTROL_RATE_HZ = 1000.0
LOG_RATE_HZ = 500.0
SETTLE_S = 0.3
FALLEN_UP_Z = 0.5
#: Integral gain of the speed loop (step speed corrected by the body's measured speed), 1/s.
SPEED_KI_PER_S = 1.5
#: Tripod gait: foot offsets that move the body away from the lost corner (m), and hop height (m).
#: Chosen among a few settings on the quick preset's four lost-leg specs (4 s of gait) for staying
#: upright (docs/simulator.md); the speed loop is off in the tripod gait (it pushed the hops over).
TRIPOD_SHIFT_M = 0.05
#: With only the lower leg gone the 1 kg thigh link (it carries the knee motor) stays at the
#: corner: the body moves further away (chosen as the smallest of 0.05/0.07/0.09 that stands).
TRIPOD_SHIFT_LOWER_M = 0.07
TRIPOD_STEP_HEIGHT_M = 0.015
TRIPOD_ATTITUDE_GAIN_M_PER_RAD = 0.3
#: The controller families (issue 28): ``closed``, the gaits above; ``cpg``, the open-loop CPG trot of
#: :mod:`limbwatch.sim.legs` (unaware of faults: no tripod gait). The CPG's settings on the A1: its stance
#: height, a knee lift of 0.45 rad in the swing, softer servo gains than the closed loop's.
CONTROLLERS = ("closed", "cpg")
A1_CPG = CpgParams(body_height_m=0.27, calf_lift_rad=0.45, kp_nm_per_rad=100.0, kd_nm_s_per_rad=1.5)
#: The A1's legs for the CPG: 0.2 m links, joint angles as the URDF's (the A1's own IK, gait.leg_ik).
A1_LEG_GEOMETRY = tuple(LegGeometry(l1=gt.THIGH_M, l2=gt.CALF_M, a1=0.0, a2=0.0, s1=1.0, s2=1.0, hip_sign=1.0,
                                    fore=float(gt.FORE[k]), left=float(gt.LEFT[k]), knee_sign=-1.0) for k in range(4))


@dataclass(frozen=True)
class A1Noise:
    encoder_rad: float = 1e-4
    encoder_lsb_rad: float = 2 * math.pi / (2**15 * mot.GEAR_RATIO)  # 15-bit rotor encoder through the gear
    velocity_rad_s: float = 0.02
    current_a: float = 0.08
    current_offset_a: float = 0.05
    current_lsb_a: float = 0.01


@dataclass(frozen=True)
class A1Artefacts:
    jitter_ms: float = 0.25
    drop_row_prob: float = 0.002


@dataclass(frozen=True)
class A1TrialSpec(TrialTimeline):
    """Everything that defines one A1 trial; the CSV is a pure function of it."""

    index: int
    seed: int
    limb: Limb | None = None  # the faulty limb (None: intact)
    fault: FaultKind | None = None
    fault_joint: str | None = None  # hip, thigh or calf, for locked and weak
    weak_scale: float = 0.4  # a weak motor's current limit, share of nominal
    fault_time_s: float | None = None  # gait time of a mid-run fault; None: the whole trial
    gait: gt.Gait = gt.Gait.TROT
    speed_mps: float = 0.3
    gait_s: float = 8.0
    stand_before_s: float = 1.0
    stand_after_s: float = 1.0
    friction: float = 0.9
    payload_kg: float = 0.0
    battery_v: float = mot.BATTERY_V
    motor_strength: tuple[float, ...] = (1.0,) * 12
    start_yaw_rad: float = 0.0
    boot_ms: int = 3000
    clean: bool = False
    physics: A1Physics = A1Physics()
    noise: A1Noise = A1Noise()
    artefacts: A1Artefacts = A1Artefacts()
    params: gt.GaitParams = gt.GaitParams(kp_nm_per_rad=150.0, hip_kp_nm_per_rad=150.0)
    controller: str = "closed"  # closed | cpg
    cpg_freq_hz: float = 2.4
    cpg_thigh_amp_rad: float = 0.15

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise SimulationError(f"an A1 controller is one of {', '.join(CONTROLLERS)}, not {self.controller!r}")
        if (self.limb is None) != (self.fault is None):
            raise SimulationError("an A1 trial has both a faulty limb and a fault kind, or neither")
        if self.fault in (FaultKind.LOCKED, FaultKind.WEAK) and self.fault_joint not in JOINTS:
            raise SimulationError(f"fault {self.fault} needs a joint ({', '.join(JOINTS)})")

    @property
    def has_fault(self) -> bool:
        return self.fault is not None

    @property
    def tripod(self) -> bool:
        """The controller knows a leg is gone (whole-trial lost or lower leg) and runs the tripod gait (the closed
        loop only: the CPG knows of no fault)."""
        return self.fault in (FaultKind.LOST, FaultKind.LOWER) and not self.is_midrun and self.controller == "closed"

    @property
    def speed_cmd_mps(self) -> float:
        """The closed loop's command; the CPG's nominal speed (it has no speed loop)."""
        if self.controller == "cpg":
            return CpgGait.nominal_speed_mps(A1_CPG.body_height_m, self.cpg_freq_hz, self.cpg_thigh_amp_rad)
        return self.speed_mps

    @property
    def gait_name(self) -> str:
        return "cpg-trot" if self.controller == "cpg" else self.gait.value


@dataclass(kw_only=True)
class A1Run(JointRun):
    spec: A1TrialSpec
    csv: bytes
    rms_current_a: dict = field(default_factory=dict)

    @property
    def trial(self) -> Trial:
        return parse_joint_csv(self.csv, source=f"sim-a1:{self.spec.seed}:{self.spec.index}")

    def summary(self) -> dict:
        s = self.spec
        return {"index": s.index, "condition": "N" if s.limb is None else s.limb.name,
                "fault": "" if s.fault is None else s.fault.value, "midrun": s.is_midrun, "gait": s.gait_name,
                "controller": s.controller, "speed_cmd_mps": s.speed_cmd_mps, "speed_mps": round(self.forward_speed_mps, 4),
                "upright": self.upright, "distance_m": round(self.distance_m, 4),
                "gait_frequency_hz": round(self.gait_frequency_hz, 4), "tripod": s.tripod,
                "fell_at_s": None if self.fell_at_s is None else round(self.fell_at_s, 3),
                "rms_current_a": self.rms_current_a, "steps": self.steps,
                "weak_fault_s": self.weak_fault_s, "weak_limited_s": self.weak_limited_s}


def run_a1_trial(spec: A1TrialSpec) -> A1Run:
    """Simulate ``spec`` in a fresh PyBullet client (DIRECT)."""
    import pybullet as p

    cid = p.connect(p.DIRECT)
    if cid < 0:
        raise SimulationError("cannot start a PyBullet client")
    try:
        return _run(p, cid, spec)
    finally:
        p.disconnect(cid)


def _run(p, cid: int, spec: A1TrialSpec) -> A1Run:
    dt = spec.physics.dt_s
    plan = TrialPlan.of(spec, dt_s=dt, log_every=int(round(CONTROL_RATE_HZ / LOG_RATE_HZ)), settle_s=SETTLE_S)
    stand_q = gt.stand_pose(spec.params)
    robot = A1Robot(p, cid, friction=spec.friction, stand_q=stand_q, payload_kg=spec.payload_kg,
                    start_yaw_rad=spec.start_yaw_rad, physics=spec.physics)
    if spec.fault is not None and not spec.is_midrun and spec.fault is not FaultKind.LOCKED:
        robot.apply_fault(spec.limb, spec.fault, spec.fault_joint)
    ctl = _A1Controller(spec)
    stats = GaitStats(plan.gait_start, plan.gait_stop, ctl.ramp_steps, dt, FALLEN_UP_Z)
    weak = WeakTruth(3 * ctl.lost_leg + JOINTS.index(spec.fault_joint) if spec.fault is FaultKind.WEAK else None, dt)
    log = run_steps(plan, _A1Plant(spec, robot, ctl), ctl.targets, ramp_from=stand_q, stand_ramp=ctl.stand_ramp,
                    stats=stats, weak=weak, fault_before_state=False)
    freq = log.gait_frequency(ctl.lost_leg, LOG_RATE_HZ)
    t_ms, values = _sensors(spec, log.true)
    comments = [f"limbwatch simulated Unitree A1 (pybullet_data/a1/a1.urdf), log {LOG_RATE_HZ:.0f} Hz, "
                f"seed {spec.seed}, trial {spec.index}"]
    csv = format_joint_csv(t_ms, values, JOINTS, comments=comments)
    rms = stats.rms_current_a
    return A1Run(spec=spec, csv=csv, upright=stats.upright, forward_speed_mps=stats.forward_speed_mps,
                 gait_frequency_hz=freq, distance_m=stats.distance_m, steps=plan.settle + plan.n_steps,
                 fell_at_s=stats.fell_at_s,
                 rms_current_a={LEG_LIMB[leg].name: round(float(v), 4) for leg, v in zip(LEGS, rms, strict=True)},
                 **weak.fields())


class _A1Controller:
    """The gait's joint targets: feet on the gait's phases at the commanded speed (ramped, then corrected by an
    integral speed loop), or, when the controller knows a leg is gone, the tripod gait with that leg tucked."""

    def __init__(self, spec: A1TrialSpec):
        self.spec = spec
        self.lost_leg = LEGS.index(LIMB_LEG[spec.limb]) if spec.limb is not None else None
        gp = spec.params
        self.gait = gt.Gait.TRIPOD if spec.tripod else spec.gait
        if spec.tripod:
            gp = dataclasses.replace(gp, step_height_m=TRIPOD_STEP_HEIGHT_M,
                                     attitude_gain_m_per_rad=TRIPOD_ATTITUDE_GAIN_M_PER_RAD)
            self.dx, self.dy = gt.tripod_offsets(self.lost_leg, TRIPOD_SHIFT_LOWER_M if spec.fault is FaultKind.LOWER
                                                 else TRIPOD_SHIFT_M)
        else:
            self.dx, self.dy = np.zeros(4), np.zeros(4)
        self.cpg = None
        if spec.controller == "cpg":
            gp = dataclasses.replace(gp, kp_nm_per_rad=A1_CPG.kp_nm_per_rad, hip_kp_nm_per_rad=A1_CPG.kp_nm_per_rad,
                                     kd_nm_s_per_rad=A1_CPG.kd_nm_s_per_rad)
            self.cpg = CpgGait(A1_CPG, A1_LEG_GEOMETRY, spec.cpg_freq_hz, spec.cpg_thigh_amp_rad, spec.rng(5).random(4),
                               spec.physics.dt_s)
        self.gp = gp
        self.ramp_steps = int(round(gp.speed_ramp_s / spec.physics.dt_s))
        self.stand_ramp = int(round(gp.stand_ramp_s / spec.physics.dt_s))
        self.v_int = 0.0

    def targets(self, k_gait: int | None, b) -> np.ndarray:
        """The joint targets (12,) at gait step ``k_gait`` (``None``: standing) for the body state ``b``."""
        spec, gp, dt = self.spec, self.gp, self.spec.physics.dt_s
        if self.cpg is not None:
            return self.cpg.targets(k_gait, b)
        if k_gait is None or k_gait < 0:
            x, z = np.zeros(4), np.full(4, -gp.body_height_m)
        else:
            v_cmd = spec.speed_mps * min(1.0, k_gait / max(self.ramp_steps, 1))
            if k_gait >= self.ramp_steps and not spec.tripod:
                self.v_int = float(np.clip(self.v_int + SPEED_KI_PER_S * (spec.speed_mps - b.forward_velocity_mps)
                                           * dt, -spec.speed_mps, spec.speed_mps))
            x, z = gt.foot_targets(gt.gait_phases(k_gait * dt, self.gait), self.gait, v_cmd + self.v_int, gp)
        qd = gt.joint_targets(x + self.dx, z, b.pitch_rad, b.roll_rad, gp, y=self.dy)
        if spec.tripod:
            qd[3 * self.lost_leg + 1] = gt.tucked_thigh_rad(self.lost_leg)
            qd[3 * self.lost_leg + 2] = gt.TUCKED_CALF_RAD
        return qd


class _A1Plant(Plant):
    """The A1 as the trial's loop drives it: the PD servo, the motor model (current limit, back-EMF, battery), the
    fault's step (a weak motor's current limit drops; a locked joint locks, a mid-run loss happens)."""

    def __init__(self, spec: A1TrialSpec, robot: A1Robot, ctl: _A1Controller):
        self.spec, self.robot, self.ctl = spec, robot, ctl
        self.limit_scale = np.ones(12)
        self.strength = np.asarray(spec.motor_strength, dtype=float)

    def start_fault(self) -> None:
        spec = self.spec
        if spec.fault is FaultKind.WEAK:
            self.limit_scale[3 * self.ctl.lost_leg + JOINTS.index(spec.fault_joint)] = spec.weak_scale
        elif spec.fault is FaultKind.LOCKED or spec.is_midrun:
            self.robot.apply_fault(spec.limb, spec.fault, spec.fault_joint)

    def actuate(self, qd, q, dq):
        tau_cmd = gt.servo(qd, q, dq, self.ctl.gp)
        current, torque = mot.motor_step(tau_cmd, dq, battery_v=self.spec.battery_v,
                                         current_limit_scale=self.limit_scale, strength=self.strength)
        self.robot.apply_torques(torque)
        self.robot.step()
        return tau_cmd, current

    def clips(self, j: int, tau_cmd) -> bool:
        return bool(mot.driver_clips(tau_cmd[j], self.limit_scale[j]))


def _sensors(spec: A1TrialSpec, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The logged rows: ``(time_ms (T,), values (T, 4 legs, 3 joints x 4 signals))`` after noise and artefacts."""
    n = spec.noise
    q, dq, cur = joint_sensors(true, spec.rng(1), encoder_rad=n.encoder_rad, encoder_lsb_rad=n.encoder_lsb_rad,
                               velocity_rad_s=n.velocity_rad_s, x_offset=n.current_offset_a, x_noise=n.current_a,
                               x_lsb=n.current_lsb_a)
    tau = mot.A1_MOTOR.joint_torque_per_amp * cur  # the driver's estimate, nominal constants
    values = np.stack([q, dq, tau, cur], axis=-1).reshape(true.shape[0], 4, 12)
    a = spec.artefacts
    return topic_artefacts(spec, values, rate_hz=LOG_RATE_HZ, jitter_ms=a.jitter_ms, jitter_clip_ms=1.0,
                           drop_prob=a.drop_row_prob)


if tuple(LEG_ORDER) != LEGS:  # the CSV's leg order is the simulator's
    raise ImportError("jointcsv.LEG_ORDER and sim.a1.robot.LEGS differ")
