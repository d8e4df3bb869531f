"""One simulated MuJoCo trial: standing, a gait, standing again; logged as a JointState bag.

Physics and control run every ``dt_s`` (2 ms: the models' own step, 500 Hz): the controller (:mod:`limbwatch.sim.mujoco.control`)
gives joint targets, a PD servo the torque commands, the driver clips them at the actuator's limit
(the XML's ``ctrlrange``; a weak knee's at ``weak_scale`` of it) and the motor applies
``strength`` times the clipped torque (a per-motor spread the driver does not know). Logged at
the robot's rate (``log_rate_hz``): position with encoder noise and quantisation, velocity with
noise, effort = the driver's torque estimate (the clipped command) with a per-motor offset, noise
and quantisation; unless ``clean``, time-stamp jitter and lost messages (a whole message lost, as
on a recorded topic). Every message carries all 12 joints.

All randomness comes from ``numpy.random.default_rng([seed, index, stream])``: same spec, same bytes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from limbwatch.errors import SimulationError
from limbwatch.limbs import FaultKind, Limb
from limbwatch.sim.mujoco import control as ctl
from limbwatch.sim.mujoco.models import MjRobot, robot as robot_config
from limbwatch.sim.mujoco.robot import JOINTS, LEG_LIMB, LIMB_LEG, MjQuadruped
from limbwatch.sim.runs import (GaitStats, JointRun, Plant, TrialPlan, TrialTimeline, WeakTruth, joint_sensors,
                                run_steps, topic_artefacts)

SETTLE_S = 0.5
FALLEN_UP_Z = 0.5
STAND_RAMP_S = 0.3
#: The fault kinds of the MuJoCo robots (the knee for locked and weak).
MJ_FAULT_KINDS = (FaultKind.LOST, FaultKind.LOCKED, FaultKind.WEAK)


@dataclass(frozen=True)
class MjTrialSpec(TrialTimeline):
    """Everything that defines one MuJoCo trial; the bag is a pure function of it."""

    index: int
    seed: int
    robot: str = "aliengo"
    limb: Limb | None = None
    fault: FaultKind | None = None
    weak_scale: float = 0.4  # a weak knee's torque limit, share of the XML's
    stump_fraction: float = 0.4  # a lost lower leg: the share of the calf left
    fault_time_s: float | None = None  # gait time of a mid-run fault; None: the whole trial
    controller: ctl.Controller = ctl.Controller.CLOSED
    gait: ctl.MjGait = ctl.MjGait.TROT  # the closed-loop family's gait (the CPG always trots)
    speed_mps: float = 0.4  # the closed loop's command
    cpg_freq_hz: float = 2.2
    cpg_thigh_amp_rad: float = 0.15
    gait_s: float = 8.0
    stand_before_s: float = 1.0
    stand_after_s: float = 1.0
    friction: float = 0.9
    payload_kg: float = 0.0
    motor_strength: tuple[float, ...] = (1.0,) * 12
    start_yaw_rad: float = 0.0
    boot_ms: int = 3000
    clean: bool = False

    def __post_init__(self):
        robot_config(self.robot)
        if (self.limb is None) != (self.fault is None):
            raise SimulationError("a trial has both a faulty limb and a fault kind, or neither")
        if self.fault is not None and self.fault not in MJ_FAULT_KINDS:
            raise SimulationError(f"the MuJoCo robots' faults are {', '.join(k.value for k in MJ_FAULT_KINDS)}, "
                                  f"not {self.fault.value}")

    @property
    def has_fault(self) -> bool:
        return self.fault is not None

    @property
    def cfg(self) -> MjRobot:
        return robot_config(self.robot)

    @property
    def fault_joint(self) -> str | None:
        return "calf" if self.fault in (FaultKind.LOCKED, FaultKind.WEAK) else None

    @property
    def gait_name(self) -> str:
        return "cpg-trot" if self.controller is ctl.Controller.CPG else self.gait.value

    @property
    def speed_cmd_mps(self) -> float:
        if self.controller is ctl.Controller.CPG:
            return ctl.CpgGait.nominal_speed_mps(self.cfg.body_height_m, self.cpg_freq_hz, self.cpg_thigh_amp_rad)
        return self.speed_mps


@dataclass(kw_only=True)
class MjRun(JointRun):
    spec: MjTrialSpec
    time_ms: np.ndarray  # (T,) the messages' stamps
    values: np.ndarray  # (T, 4 legs (XML order), 3 joints, 3: position, velocity, effort)
    joint_names: tuple[str, ...]
    rms_effort_nm: dict = field(default_factory=dict)
    locked_angle_rad: float | None = None

    def summary(self) -> dict:
        s = self.spec
        return {"index": s.index, "robot": s.robot, "condition": "N" if s.limb is None else s.limb.name,
                "fault": "" if s.fault is None else s.fault.value, "midrun": s.is_midrun,
                "controller": s.controller.value, "gait": s.gait_name,
                "speed_cmd_mps": round(s.speed_cmd_mps, 4), "speed_mps": round(self.forward_speed_mps, 4),
                "upright": self.upright, "distance_m": round(self.distance_m, 4),
                "gait_frequency_hz": round(self.gait_frequency_hz, 4),
                "fell_at_s": None if self.fell_at_s is None else round(self.fell_at_s, 3),
                "rms_effort_nm": self.rms_effort_nm, "steps": self.steps,
                "stump_fraction": s.stump_fraction if s.fault is FaultKind.LOST else None,
                "weak_fault_s": self.weak_fault_s, "weak_limited_s": self.weak_limited_s}

    def trial(self, profile):
        """The logged records as a :class:`~limbwatch.trial.Trial` of ``profile`` (hip/thigh/calf q, dq, tau)."""
        from limbwatch.profiles import load_profile
        from limbwatch.trial import LimbRecords, Trial

        prof = load_profile(profile)
        legs = [n.split("_")[0] for n in self.joint_names[::3]]
        records = {}
        for m in prof.limbs:
            leg = legs.index(LIMB_LEG[m.limb])
            cols = []
            for src in prof.sources:
                cols.append(self.values[:, leg, JOINTS.index(src.role), ("position", "velocity", "effort")
                                        .index(src.field)])
            records[m.limb] = LimbRecords(self.time_ms.copy(), np.column_stack(cols))
        return Trial(records=records, channels=prof.channels, source=f"sim-{self.spec.robot}:{self.spec.seed}:"
                     f"{self.spec.index}", motion=prof.motion, limb_names={m.limb: m.name for m in prof.limbs})

    def messages(self):
        """``(time_ms, names, position, velocity, effort)`` per message: all 12 joints in the XML's order."""
        names = list(self.joint_names)
        flat = self.values.reshape(self.values.shape[0], 12, 3)
        for k, t in enumerate(self.time_ms.tolist()):
            yield t, names, flat[k, :, 0].copy(), flat[k, :, 1].copy(), flat[k, :, 2].copy()

    def write_bag(self, path: str | Path, profile=None) -> Path:
        """The trial as a rosbag2 (MCAP) bag, topic ``/joint_states`` (``profile``: unused, the joints are the XML's;
        :meth:`trial` maps them onto a profile)."""
        from limbwatch.bags import write_joint_state_messages

        return write_joint_state_messages(self.messages(), path, storage="mcap", topic="/joint_states",
                                          frame_id="base")


def _log_every(cfg: MjRobot) -> int:
    """The physics steps per logged message."""
    every = (1.0 / cfg.dt_s) / cfg.log_rate_hz
    if abs(every - round(every)) > 1e-9:
        raise SimulationError(f"{cfg.name}: the log rate {cfg.log_rate_hz} Hz does not divide the physics rate")
    return int(round(every))


def make_controller(spec: MjTrialSpec, geom):
    cfg = spec.cfg
    if spec.controller is ctl.Controller.CPG:
        phase0 = spec.rng(5).random(4)
        return ctl.CpgGait(ctl.cpg_params(cfg), geom, spec.cpg_freq_hz, spec.cpg_thigh_amp_rad, phase0, cfg.dt_s)
    return ctl.ClosedLoopGait(cfg, geom, spec.gait, spec.speed_mps, cfg.dt_s)


class _MjPlant(Plant):
    """A MuJoCo robot as the trial's loop drives it: the PD servo, the driver's clip at the actuator's limit (a weak
    knee's at ``weak_scale`` of it), the motor's ``strength``; the fault's step (a weak knee's limit drops, a knee
    locks, a mid-run loss breaks the calf)."""

    def __init__(self, spec: MjTrialSpec, robot: MjQuadruped, control):
        self.spec, self.robot, self.control = spec, robot, control
        self.limit = robot.ctrl_limit_nm.copy()
        self.limit_scale = np.ones(12)
        self.strength = np.asarray(spec.motor_strength, dtype=float)
        self.knee = None if spec.limb is None else 3 * robot.legs.index(LIMB_LEG[spec.limb]) + 2
        self.locked_angle: float | None = None
        self.lim = self.limit  # the drivers' limits at the last step (N m)

    def start_fault(self) -> None:
        spec = self.spec
        if spec.fault is FaultKind.WEAK:
            self.limit_scale[self.knee] = spec.weak_scale
        elif spec.fault is FaultKind.LOCKED:
            self.locked_angle = self.robot.lock_knee(spec.limb)
        elif spec.fault is FaultKind.LOST and spec.is_midrun:
            self.robot.lose_lower_leg(spec.limb, spec.stump_fraction)

    def actuate(self, qd, q, dq):
        tau_cmd = ctl.servo(qd, q, dq, self.control.kp, self.control.kd)
        self.lim = self.limit * self.limit_scale
        tau = np.minimum(np.maximum(tau_cmd, -self.lim), self.lim)
        self.robot.step(self.strength * tau)
        return tau_cmd, tau

    def clips(self, j: int, tau_cmd) -> bool:
        return bool(abs(tau_cmd[j]) > self.lim[j])


def run_mj_trial(spec: MjTrialSpec) -> MjRun:
    """Simulate ``spec`` (a fresh model and data)."""
    cfg = spec.cfg
    dt = cfg.dt_s
    plan = TrialPlan.of(spec, dt_s=dt, log_every=_log_every(cfg), settle_s=SETTLE_S)
    probe = MjQuadruped(cfg)
    stand_q = ctl.stand_pose(probe.geometry, cfg.body_height_m)
    robot = MjQuadruped(cfg, friction=spec.friction, payload_kg=spec.payload_kg, start_yaw_rad=spec.start_yaw_rad,
                        stand_q=stand_q)
    if spec.fault is FaultKind.LOST and not spec.is_midrun:
        robot.lose_lower_leg(spec.limb, spec.stump_fraction)
    control = make_controller(spec, robot.geometry)
    plant = _MjPlant(spec, robot, control)
    stats = GaitStats(plan.gait_start, plan.gait_stop, int(round(ctl.SPEED_RAMP_S / dt)), dt, FALLEN_UP_Z)
    weak = WeakTruth(plant.knee if spec.fault is FaultKind.WEAK else None, dt)
    q0, _ = robot.joint_state()
    log = run_steps(plan, plant, control.targets, ramp_from=q0, stand_ramp=int(round(STAND_RAMP_S / dt)),
                    stats=stats, weak=weak, fault_before_state=True)
    t_ms, values = _sensors(spec, log.true)
    freq = log.gait_frequency(None if plant.knee is None else plant.knee // 3, cfg.log_rate_hz)
    rms = stats.rms_current_a  # the per-limb RMS of what GaitStats was given: the torques (N m)
    return MjRun(spec=spec, time_ms=t_ms, values=values, joint_names=robot.joint_names, upright=stats.upright,
                 forward_speed_mps=stats.forward_speed_mps, gait_frequency_hz=freq, distance_m=stats.distance_m,
                 steps=plan.settle + plan.n_steps, fell_at_s=stats.fell_at_s,
                 rms_effort_nm={LEG_LIMB[leg].name: round(float(v), 4) for leg, v in zip(robot.legs, rms, strict=True)},
                 locked_angle_rad=plant.locked_angle, **weak.fields())


def _sensors(spec: MjTrialSpec, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cfg = spec.cfg
    q, dq, tau = joint_sensors(true, spec.rng(1), encoder_rad=cfg.encoder_rad, encoder_lsb_rad=cfg.encoder_lsb_rad,
                               velocity_rad_s=cfg.velocity_rad_s, x_offset=cfg.effort_offset_nm, x_noise=cfg.effort_nm,
                               x_lsb=cfg.effort_lsb_nm)
    t_ms, values = topic_artefacts(spec, np.stack([q, dq, tau], axis=-1), rate_hz=cfg.log_rate_hz,
                                   jitter_ms=cfg.jitter_ms, jitter_clip_ms=2 * cfg.jitter_ms,
                                   drop_prob=cfg.drop_message_prob)
    return np.round(t_ms, 6), values


def with_spec(spec: MjTrialSpec, **changes) -> MjTrialSpec:
    return dataclasses.replace(spec, **changes)
