"""One simulated trial: standing, pronking, standing again, logged at 60 Hz.

:func:`run_trial` runs a :class:`TrialSpec` in its own PyBullet client (DIRECT)
and returns a :class:`TrialRun`: the :class:`~limbwatch.trial.Trial` of the
60 Hz records (sensor noise, and timing jitter and dropped ticks unless
``clean``) plus what the validation needs (upright, speed, hops, currents).
All randomness comes from ``numpy.random.default_rng([seed, index])``.

Control runs at 1 kHz (the physics step): the gait state machine
(:mod:`limbwatch.sim.gaits`) sets the legs' set points, a PD servo on the motor
angles gives torques, the controller turns them into PWM duties with its
nominal motor model, and the plant's DC motor model (the trial's battery
voltage and motor strengths, back-EMF, current-torque saturation) gives the
winding current (logged) and the shaft torque (applied).

Faults (``TrialSpec.fault``, whole-trial or from ``fault_time_s``): a lost limb (the
leg below its motors gone, :meth:`MinitaurRobot.lose_leg`), a weak motor (its
driver's current limit at ``weak_scale`` of the rating: the plant clips its
winding current) or a locked motor (its shaft seized by a stiff position
constraint, :meth:`MinitaurRobot.lock_motor`; the driver still runs its PD into
it, so its current is the motor model's for a stalled shaft).

Standing is cheap: only the last ``PHYSICAL_STAND_S`` seconds before the gait
and the first ``PHYSICAL_STAND_S`` after it are integrated; the rest of each
standing period repeats the robot's settled state (averaged over 0.2 s) with
fresh sensor noise. A standing robot on direct-drive motors is static up to
that noise, so this changes nothing a detector can use, at a fraction of the
cost (see docs/simulator.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from limbwatch.errors import SimulationError
from limbwatch.limbs import ARRAY_ORDER, Condition, FaultKind, Limb
from limbwatch.sim import kinematics as kin
from limbwatch.sim import motor as mot
from limbwatch.sim.cyclic import CYCLIC_GAITS, CyclicGaitController, GaitKind
from limbwatch.sim.gaits import GaitInput, GaitParams, Policy, PronkController, servo_torques
from limbwatch.sim.robot import SIDE_SIGN, MinitaurRobot, PhysicsConfig, Terrain
from limbwatch.sim.runs import GaitStats, TrialTimeline
from limbwatch.trial import LOG_V1_CHANNELS, Channel, Trial
from limbwatch.verdict import Tick

LOG_RATE_HZ = 60.0
CONTROL_RATE_HZ = 1000.0
#: Physically integrated standing before and after the gait (s).
PHYSICAL_STAND_S = 0.75
#: The initial settling after the robot is dropped onto its feet (s, not logged).
SETTLE_S = 0.3
#: The motors' state as measured, per limb (what a rosbag2 trial's JointState adds; not in the text log). The
#: names say the JointState joint role and field they fill (:func:`limbwatch.bags.write_joint_bag`).
MOTOR_CHANNELS: tuple[Channel, ...] = (
    Channel("motor_alpha.position", "rad", "angle of the first hip motor (SDK sense)"),
    Channel("motor_beta.position", "rad", "angle of the second hip motor (SDK sense)"),
    Channel("motor_alpha.velocity", "rad/s", "velocity of the first hip motor"),
    Channel("motor_beta.velocity", "rad/s", "velocity of the second hip motor"),
)
#: Body "up" component below which the robot counts as fallen.
FALLEN_UP_Z = 0.5
#: The fault kinds of the Minitaur (a leg has no lower link of its own to lose apart from its knee closure).
MINITAUR_FAULT_KINDS = (FaultKind.LOST, FaultKind.WEAK, FaultKind.LOCKED)
#: A leg's two hip motors, in the order of the motor arrays (``2 * leg + k``).
MOTOR_NAMES = ("alpha", "beta")


@dataclass(frozen=True)
class SensorNoise:
    """Noise of the robot's sensors as logged."""

    encoder_rad: float = 4e-4  # white noise on each motor angle
    encoder_lsb_rad: float = 2 * math.pi / 16384  # 14-bit encoders
    velocity_mps: float = 0.004  # on the extension rate
    current_a: float = 0.12  # white noise on each current
    current_offset_a: float = 0.08  # per-motor offset per trial (sigma)
    current_lsb_a: float = 0.01
    #: White noise on each motor's velocity (rad/s; the bag's JointState only, the text log has no motor
    #: velocity): the extension rate's ``velocity_mps`` through the standing leg's |dr/dpsi| ~ 0.12 m/rad,
    #: each motor carrying half of dpsi: 0.004 / 0.12 * sqrt(2) ~ 0.05.
    motor_velocity_rad_s: float = 0.05


@dataclass(frozen=True)
class SerialArtefacts:
    """What a serial capture adds (off with ``--clean``)."""

    banner: bool = True
    truncated_edges: bool = True
    garbled_per_min: float = 4.0
    jitter_ms: float = 1.2
    drop_tick_prob: float = 0.002  # a whole tick lost
    drop_record_prob: float = 0.001  # one limb's record lost


@dataclass(frozen=True)
class TrialSpec(TrialTimeline):
    """Everything that defines one trial; the file is a pure function of it."""

    index: int
    seed: int
    condition: Condition = Condition.N
    fault_time_s: float | None = None  # gait time (s from the gait start) of a mid-run fault
    policy: Policy = Policy.FIXED
    speed_mps: float = 0.4
    gait_s: float = 15.0
    stand_before_s: float = 2.0
    stand_after_s: float = 2.0
    friction: float = 0.9
    payload_kg: float = 0.0
    battery_v: float = 16.0
    motor_strength: tuple[float, ...] = (1.0,) * 8
    start_leg_angles_rad: tuple[float, ...] = (0.0,) * 4
    start_yaw_rad: float = 0.0
    stand_extension_m: float = 0.17
    boot_ms: int = 3000  # controller clock at the first logged tick
    clean: bool = False
    #: The controller knows the lost limb (tripedal gait); False for mid-run faults.
    tripedal: bool = True
    physics: PhysicsConfig = PhysicsConfig()
    noise: SensorNoise = SensorNoise()
    artefacts: SerialArtefacts = SerialArtefacts()
    gait: GaitParams = GaitParams()
    #: Which gait runs (the pronk uses ``gait`` and ``policy``; the others :data:`CYCLIC_GAITS`).
    gait_kind: GaitKind = GaitKind.PRONK
    terrain: Terrain = Terrain()
    #: The body's (base link's) mass relative to the URDF's, on top of ``payload_kg``.
    body_mass_scale: float = 1.0
    #: Delay of the gait controller's feedback (leg and body state), in control periods (ms); the joint PD
    #: servo is not delayed.
    latency_steps: int = 0
    #: The manifest's ``policy`` column; ``None``: the pronk's stepping policy (``fixed``/``raibert``).
    label: str | None = None
    #: What is wrong with the condition's limb (:data:`MINITAUR_FAULT_KINDS`); ``None``: it is lost (the presets
    #: from before fault kinds, whose manifest has no ``fault`` column).
    fault: FaultKind | None = None
    #: The faulty motor of a ``weak`` or ``locked`` fault: ``alpha`` or ``beta`` (:data:`MOTOR_NAMES`).
    fault_motor: str | None = None
    #: A ``weak`` motor's driver current limit, as a share of its rating (:data:`limbwatch.sim.motor.RATED_CURRENT_A`).
    weak_scale: float = 0.4
    #: The pronk runs the spare gait for this limb from the start (``PronkController.set_spare``).
    spare: Limb | None = None

    def __post_init__(self):
        if self.fault is not None:
            if self.condition.limb is None:
                raise SimulationError(f"an intact trial has no fault kind (got {self.fault.value})")
            if self.fault not in MINITAUR_FAULT_KINDS:
                raise SimulationError(f"the Minitaur has the fault kinds "
                                      f"{', '.join(k.value for k in MINITAUR_FAULT_KINDS)}, not {self.fault.value}")
            if self.fault is not FaultKind.LOST and self.fault_motor not in MOTOR_NAMES:
                raise SimulationError(f"a {self.fault.value} fault needs fault_motor alpha or beta, "
                                      f"got {self.fault_motor!r}")
        if not 0.0 < self.weak_scale <= 1.0:
            raise SimulationError(f"weak_scale must be in (0, 1], got {self.weak_scale}")
        if self.spare is not None and (self.gait_kind is not GaitKind.PRONK or self.controller_aware):
            raise SimulationError("the spare gait is the quadrupedal pronk's: it needs gait_kind pronk and no "
                                  "tripedal gait")
        if self.gait_kind is not GaitKind.PRONK and self.tripedal and self.lost_limb is not None \
                and not self.is_midrun:
            raise SimulationError(f"the {self.gait_kind.value} gait has no tripedal recovery gait: a lost-limb "
                                  "trial of it must be controller-unaware (tripedal=False)")
        if self.latency_steps < 0:
            raise SimulationError(f"latency_steps must be >= 0, got {self.latency_steps}")

    @property
    def policy_label(self) -> str:
        """What the manifest's ``policy`` column says of this trial."""
        return self.label if self.label is not None else self.policy.value

    @property
    def controller_aware(self) -> bool:
        """The controller runs a gait for the lost limb (the tripedal gait) from the start."""
        return self.lost_limb is not None and self.tripedal and not self.is_midrun

    @property
    def fault_kind(self) -> FaultKind | None:
        """The fault of the condition's limb (``lost`` unless ``fault`` says otherwise); ``None`` when intact."""
        if self.condition.limb is None:
            return None
        return FaultKind.LOST if self.fault is None else self.fault

    @property
    def lost_limb(self) -> Limb | None:
        return self.condition.limb if self.fault_kind is FaultKind.LOST else None

    @property
    def fault_motor_index(self) -> int | None:
        """Index of the weak or locked motor in the (8,) motor arrays (legs in array order, alpha, beta)."""
        if self.fault_kind not in (FaultKind.WEAK, FaultKind.LOCKED):
            return None
        return 2 * ARRAY_ORDER.index(self.condition.limb) + MOTOR_NAMES.index(self.fault_motor)

    @property
    def has_fault(self) -> bool:
        return self.condition.limb is not None

    @property
    def gait_start_s(self) -> float:
        """Trial time (s from the first logged tick) at which the gait starts."""
        return self.stand_before_s


def random_spec(index: int, seed: int, condition: Condition, *, gait_s: float, stand_s: tuple[float, float],
                clean: bool, midrun: bool = False, policy: Policy | None = None,
                speed_range_mps: tuple[float, float] = (0.25, 0.6)) -> TrialSpec:
    """A trial with what differs between real runs drawn from ``default_rng([seed, index])``."""
    rng = np.random.default_rng([seed, index])
    pol = policy if policy is not None else (Policy.FIXED if rng.random() < 0.5 else Policy.RAIBERT)
    speed = float(np.round(rng.uniform(*speed_range_mps), 2))
    before = float(np.round(rng.uniform(*stand_s), 2))
    after = float(np.round(rng.uniform(*stand_s), 2))
    fault = float(np.round(rng.uniform(0.3, 0.6) * gait_s, 3)) if midrun else None
    return TrialSpec(
        index=index, seed=seed, condition=condition, fault_time_s=fault, policy=pol, speed_mps=speed,
        gait_s=float(gait_s), stand_before_s=before, stand_after_s=after,
        friction=float(rng.uniform(0.7, 1.1)), payload_kg=float(rng.uniform(0.0, 0.8)),
        battery_v=float(rng.uniform(15.2, 16.8)),
        motor_strength=tuple(float(x) for x in rng.uniform(0.97, 1.03, 8)),
        start_leg_angles_rad=tuple(float(x) for x in rng.uniform(-0.03, 0.03, 4)),
        start_yaw_rad=float(rng.uniform(-0.1, 0.1)),
        stand_extension_m=float(rng.uniform(0.165, 0.175)),
        boot_ms=int(rng.integers(1500, 9000)), clean=clean, tripedal=not midrun,
    )


def make_controller(spec: TrialSpec):
    """The gait controller of ``spec`` (the pronk's tripedal gait when the controller knows the lost limb)."""
    if spec.gait_kind is GaitKind.PRONK:
        return PronkController(spec.gait, spec.policy, spec.speed_mps,
                               lost=spec.lost_limb if spec.controller_aware else None, spare=spec.spare)
    return CyclicGaitController(CYCLIC_GAITS[spec.gait_kind], spec.speed_mps)


class TrialControl:
    """What a per-tick callback may do to the running trial (closed-loop runs)."""

    def __init__(self, controller: PronkController):
        self._controller = controller
        self.switches: list[tuple[float, Limb | None]] = []
        self.spare_switches: list[tuple[float, Limb | None]] = []
        self._time_s = 0.0
        #: The body's position (world frame, m) at the current tick (read-only, for closed-loop reports).
        self.body_position_m: np.ndarray | None = None

    def set_tripedal(self, limb: Limb | None) -> None:
        """Switch the gait to tripedal pronking without ``limb`` now (``None``: quadrupedal)."""
        self._controller.set_tripedal(limb)
        self.switches.append((self._time_s, limb))

    def set_spare(self, limb: Limb | None) -> None:
        """Switch to the spare gait for ``limb`` now (the quadrupedal pronk with a reduced load share on it;
        ``None``: the plain pronk). Recorded in :attr:`spare_switches`, not in :attr:`switches` (the tripedal
        switches)."""
        self._controller.set_spare(limb)
        self.spare_switches.append((self._time_s, limb))

    @property
    def spared_limb_assumed(self) -> Limb | None:
        return getattr(self._controller, "spare", None)

    def set_speed_scale(self, scale: float) -> None:
        """Command ``scale`` (0 < scale <= 1) times the trial's forward speed from now on.

        A slower pronk is the safe action when a loss is detected but the limb is not yet
        known: the touchdown angle (Raibert's foot placement) and the thrust needed to keep
        the speed shrink with it, so the body pitches less on whichever leg fails to push.
        It folds no leg. (The speed ramp of the start is unchanged.)"""
        if not 0.0 < scale <= 1.0:
            raise ValueError("scale must be in (0, 1]")
        if not hasattr(self, "_speed0_mps"):
            self._speed0_mps = float(self._controller.speed_cmd_mps)
        self._controller.speed_cmd_mps = self._speed0_mps * float(scale)

    @property
    def lost_limb_assumed(self) -> Limb | None:
        return self._controller.lost


#: ``on_tick(tick, control)``: called with every 60 Hz record (as logged, before serial artefacts).
TickCallback = Callable[[Tick, TrialControl], None]


@dataclass
class TrialRun:
    """The trial's records and what the validation reads from the run."""

    spec: TrialSpec
    trial: Trial
    upright: bool
    distance_m: float
    forward_speed_mps: float  # mean over the gait after the speed ramp
    hop_frequency_hz: float
    rms_current_a: np.ndarray  # (4,) per limb, over the gait, alpha and beta together
    steps: int
    fell_at_s: float | None = None
    switches: list = field(default_factory=list)
    #: The motors' angles and velocities (:data:`MOTOR_CHANNELS`) on the ticks of ``trial``'s records (the same
    #: times, the same records dropped), with the encoders' noise; the text log does not hold them.
    motors: Trial | None = None

    def summary(self) -> dict:
        out = {
            "index": self.spec.index, "condition": self.spec.condition.name,
            "midrun": self.spec.is_midrun, "policy": self.spec.policy_label,
            "speed_cmd_mps": self.spec.speed_mps, "speed_mps": round(self.forward_speed_mps, 4),
            "upright": self.upright, "distance_m": round(self.distance_m, 4),
            "hop_frequency_hz": round(self.hop_frequency_hz, 4),
            "rms_current_a": {limb.name: round(float(v), 4) for limb, v in zip(ARRAY_ORDER, self.rms_current_a)},
            "fell_at_s": None if self.fell_at_s is None else round(self.fell_at_s, 3),
            "steps": self.steps,
        }
        if self.spec.fault is not None or self.spec.spare is not None:
            out.update(fault_fields(self.spec))
        if self.spec.label is None:
            return out
        sp = self.spec
        out.update({
            "gait": sp.gait_kind.value, "label": sp.label, "stepping": sp.policy.value,
            "controller": ("tripedal" if sp.controller_aware else "unaware") if sp.lost_limb else "intact",
            "stump_pose": sp.gait.lost_leg.value if sp.controller_aware else None,
            "slope_deg": round(sp.terrain.slope_deg, 3), "roughness_m": round(sp.terrain.roughness_m, 4),
            "body_mass_scale": round(sp.body_mass_scale, 4), "payload_kg": round(sp.payload_kg, 4),
            "friction": round(sp.friction, 4),
            "motor_strength_mean": round(float(np.mean(sp.motor_strength)), 4),
            "noise_scale": round(sp.noise.current_a / SensorNoise().current_a, 4),
            "latency_ms": round(sp.latency_steps * sp.physics.dt_s * 1000.0, 3),
        })
        return out


def fault_fields(spec: TrialSpec) -> dict:
    """What a trial's summary says of its fault kind (empty strings when intact, as the manifest writes them)."""
    kind = spec.fault_kind
    return {"fault": "" if kind is None else kind.value,
            "fault_motor": spec.fault_motor if kind in (FaultKind.WEAK, FaultKind.LOCKED) else "",
            "weak_scale": spec.weak_scale if kind is FaultKind.WEAK else None,
            "spare": "" if spec.spare is None else spec.spare.name}


class _Sensors:
    """Turns the true motor state into the logged 60 Hz record of each limb."""

    def __init__(self, spec: TrialSpec):
        self.n = spec.noise
        self.rng = spec.rng(1)
        self.offset = self.rng.normal(0.0, self.n.current_offset_a, 8)
        # The motor velocities' noise has its own stream: the logged channels draw exactly as before.
        self.rng_motor = spec.rng(5)

    def record(self, q: np.ndarray, dq: np.ndarray, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(record (4, 4) of LOG_V1_CHANNELS, motors (4, 4) of MOTOR_CHANNELS)``: the extension is computed
        from the same noisy, quantised encoder angles the motors report."""
        n, rng = self.n, self.rng
        qn = q + rng.normal(0.0, n.encoder_rad, 8)
        qn = np.round(qn / n.encoder_lsb_rad) * n.encoder_lsb_rad
        r, _, dr, _ = kin.leg_state(qn[0::2], qn[1::2], dq[0::2], dq[1::2], SIDE_SIGN)
        dr = dr + rng.normal(0.0, n.velocity_mps, 4)
        cur = current + self.offset + rng.normal(0.0, n.current_a, 8)
        cur = np.round(cur / n.current_lsb_a) * n.current_lsb_a
        dqn = dq + self.rng_motor.normal(0.0, n.motor_velocity_rad_s, 8)
        motors = np.column_stack([qn[0::2], qn[1::2], dqn[0::2], dqn[1::2]])
        return np.column_stack([r, dr, cur[0::2], cur[1::2]]), motors


#: ``on_step(step_from_gait_start, robot, controller, body, q, dq, current)``: after every physics step.
StepCallback = Callable[..., None]


def run_trial(spec: TrialSpec, on_tick: TickCallback | None = None, on_step: StepCallback | None = None) -> TrialRun:
    """Simulate ``spec`` in a fresh PyBullet client (DIRECT).

    ``on_tick(tick, control)`` receives every 60 Hz record (a
    :class:`~limbwatch.verdict.Tick`, as the robot prints it, before serial
    artefacts) and may switch the gait through ``control`` (closed-loop runs);
    ``on_step`` is called after every 1 kHz physics step (previews, debugging).
    """
    import pybullet as p

    cid = p.connect(p.DIRECT)
    if cid < 0:
        raise SimulationError("cannot start a PyBullet client")
    try:
        return _run(p, cid, spec, on_tick, on_step)
    finally:
        p.disconnect(cid)


def _run(p, cid: int, spec: TrialSpec, on_tick: TickCallback | None, on_step: StepCallback | None) -> TrialRun:
    plan = _step_plan(spec)
    ctl = make_controller(spec)
    robot = _place_robot(cid, spec, ctl)
    control = TrialControl(ctl)
    plant = mot.MotorParams(battery_v=spec.battery_v, strength=np.asarray(spec.motor_strength))
    stepper = _Stepper(robot, ctl, plant, int(spec.latency_steps))
    if spec.fault_kind is FaultKind.WEAK and not spec.is_midrun:
        _start_fault(spec, stepper)  # a weak motor for the whole trial: weak from the first step
    values, motors, stats, hops = _integrate(spec, plan, stepper, _Sensors(spec), control, on_tick, on_step)
    _fill_standing(spec, plan, values, motors)
    times, present = _log_times(spec, plan.tick_t)
    source = f"sim:{spec.seed}:{spec.index}"
    trial = Trial.from_arrays(times, values, limbs=ARRAY_ORDER, channels=LOG_V1_CHANNELS, present=present,
                              source=source)
    motor_trial = Trial.from_arrays(times, motors, limbs=ARRAY_ORDER, channels=MOTOR_CHANNELS, present=present,
                                    source=source)
    return TrialRun(spec=spec, trial=trial, upright=stats.upright, distance_m=stats.distance_m,
                    forward_speed_mps=stats.forward_speed_mps,
                    hop_frequency_hz=hops / spec.gait_s if spec.gait_s else 0.0, rms_current_a=stats.rms_current_a,
                    steps=plan.settle_steps + plan.n_steps, fell_at_s=stats.fell_at_s,
                    switches=list(control.switches), motors=motor_trial)


@dataclass(frozen=True)
class _StepPlan:
    """Where a trial's 60 Hz ticks and its 1 kHz physics steps fall. Steps count from the start of the physically
    integrated window (trial time ``phys_t0_s`` to ``phys_t1_s``), after ``settle_steps`` of settling."""

    tick_t: np.ndarray  # trial time of each tick (s)
    phys_t0_s: float
    phys_t1_s: float
    settle_steps: int
    n_steps: int
    gait_start_step: int
    gait_stop_step: int
    fault_step: int | None
    ramp_steps: int
    in_window: np.ndarray  # (ticks,) bool: the tick is inside the integrated window
    step_to_tick: dict[int, int]  # the physics step each tick inside the window samples

    @property
    def before(self) -> np.ndarray:
        """The ticks of the standing before the window."""
        return self.tick_t < self.phys_t0_s - 1e-9

    @property
    def after(self) -> np.ndarray:
        """The ticks of the standing after the window."""
        return self.tick_t >= self.phys_t1_s - 1e-9


def _step_plan(spec: TrialSpec) -> _StepPlan:
    dt = spec.physics.dt_s
    n_ticks = int(math.floor(spec.duration_s * LOG_RATE_HZ)) + 1
    tick_t = np.arange(n_ticks) * ((1000.0 / LOG_RATE_HZ) / 1000.0)
    phys_t0 = max(spec.gait_start_s - PHYSICAL_STAND_S, 0.0)
    phys_t1 = min(spec.gait_start_s + spec.gait_s + PHYSICAL_STAND_S, spec.duration_s)
    gait_start_step = int(round((spec.gait_start_s - phys_t0) / dt))
    fault_step = None
    if spec.is_midrun:
        fault_step = gait_start_step + int(round(float(spec.fault_time_s) / dt))
    in_window = (tick_t >= phys_t0 - 1e-9) & (tick_t < phys_t1 - 1e-9)
    tick_step = np.full(n_ticks, -1, dtype=np.int64)
    tick_step[in_window] = np.rint((tick_t[in_window] - phys_t0) / dt).astype(np.int64)
    return _StepPlan(tick_t=tick_t, phys_t0_s=phys_t0, phys_t1_s=phys_t1, settle_steps=int(round(SETTLE_S / dt)),
                     n_steps=int(round((phys_t1 - phys_t0) / dt)), gait_start_step=gait_start_step,
                     gait_stop_step=gait_start_step + int(round(spec.gait_s / dt)), fault_step=fault_step,
                     ramp_steps=int(round(spec.gait.speed_ramp_s / dt)), in_window=in_window,
                     step_to_tick={int(s): k for k, s in enumerate(tick_step) if s >= 0})


def _place_robot(cid: int, spec: TrialSpec, ctl) -> MinitaurRobot:
    """The robot of ``spec`` on its ground; a robot that knows it stands on three legs starts from its tripod
    stance (``ctl.lean_rad``), a leg lost for the whole trial is gone from the start."""
    start_angles = np.asarray(spec.start_leg_angles_rad) + ctl.lean_rad
    robot = MinitaurRobot(cid, friction=spec.friction, payload_kg=spec.payload_kg,
                          stand_extension_m=spec.stand_extension_m,
                          start_leg_angles_rad=tuple(float(a) for a in start_angles),
                          start_yaw_rad=spec.start_yaw_rad, physics=spec.physics, terrain=spec.terrain,
                          body_mass_scale=spec.body_mass_scale)
    if spec.lost_limb is not None and not spec.is_midrun:
        robot.lose_leg(spec.lost_limb)
    if spec.fault_kind is FaultKind.LOCKED and not spec.is_midrun:
        # A motor seized before the trial holds the angle it seized at: the robot is placed in its stand pose
        # (and settles, stands, pronks) with that shaft fixed at the stand pose's angle.
        robot.lock_motor(spec.fault_motor_index)
    return robot


def weak_current_limits(spec: TrialSpec) -> np.ndarray:
    """The (8,) driver current limits (A) of a trial with a weak motor: ``weak_scale`` of the rating on it, none
    (infinite) on the others."""
    lim = np.full(8, np.inf)
    lim[spec.fault_motor_index] = spec.weak_scale * mot.RATED_CURRENT_A
    return lim


def _start_fault(spec: TrialSpec, stepper: _Stepper) -> None:
    """The fault strikes now (a mid-run fault's step, or a whole-trial weak motor's first): the leg is lost, the
    motor seizes at its angle of the moment, or the weak motor's driver limit drops to ``weak_scale``."""
    kind = spec.fault_kind
    if kind is FaultKind.LOST:
        stepper.robot.lose_leg(spec.lost_limb)
    elif kind is FaultKind.LOCKED:
        stepper.robot.lock_motor(spec.fault_motor_index)
    elif kind is FaultKind.WEAK:
        stepper.plant = replace(stepper.plant, current_limit_a=weak_current_limits(spec))


class _Stepper:
    """One 1 kHz control and physics step: the gait controller on its view of the robot ``delay`` steps old, the
    joint PD servo, the controller's PWM duties, the plant's motors (``current``: the last step's currents)."""

    def __init__(self, robot: MinitaurRobot, ctl, plant: mot.MotorParams, delay: int):
        self.robot, self.ctl, self.plant, self.delay = robot, ctl, plant, delay
        self.seen: list = []  # the controller's delayed view: (q, dq, body, contacts) of past steps
        self.current = np.zeros(8)

    def _view(self, q, dq, b, contacts) -> tuple:
        if not self.delay:
            return q, dq, b, contacts
        self.seen.append((q, dq, b, contacts))
        if len(self.seen) > self.delay + 1:
            del self.seen[0]
        return self.seen[0]

    def step(self, t_s: float) -> tuple[np.ndarray, np.ndarray, object]:
        """Step at controller time ``t_s``: ``(q, dq, body)`` as they were before it."""
        robot = self.robot
        q, dq = robot.motor_state()
        b = robot.body_state()
        qc, dqc, bc, cc = self._view(q, dq, b, robot.toe_contacts())
        r, th, dr, _ = kin.leg_state(qc[0::2], qc[1::2], dqc[0::2], dqc[1::2], SIDE_SIGN)
        gi = GaitInput(t_s, r, th, dr, cc, bc.pitch_rad, bc.roll_rad,
                       float(bc.angular_velocity_rad_s[1]), float(bc.angular_velocity_rad_s[0]),
                       bc.forward_velocity_mps)
        cmd = self.ctl.update(gi)
        # The joint PD runs on the encoders without the gait's delay (on the robot it closes the loop at the
        # motor drivers' rate); a delayed PD on a lost leg's near-massless links chatters at 15-28 A RMS.
        tau = servo_torques(cmd, q, dq, SIDE_SIGN)
        duty = mot.duty_for_torque(tau, dq)  # the controller's nominal motor model
        self.current, torque = mot.motor_step(duty, dq, self.plant)
        robot.apply_motor_torques(torque)
        robot.step()
        return q, dq, b


def _integrate(spec: TrialSpec, plan: _StepPlan, stepper: _Stepper, sensors: _Sensors, control: TrialControl,
               on_tick: TickCallback | None, on_step: StepCallback | None):
    """Settle, then integrate the window: ``(values, motors, stats, hops)``, the window's ticks of ``values``
    (LOG_V1_CHANNELS) and ``motors`` (MOTOR_CHANNELS) filled, the gait's :class:`GaitStats` and hop count."""
    dt, robot, ctl = spec.physics.dt_s, stepper.robot, stepper.ctl
    n_ticks = plan.tick_t.shape[0]
    values, motors = np.zeros((n_ticks, 4, 4)), np.zeros((n_ticks, 4, 4))
    stats = GaitStats(plan.gait_start_step, plan.gait_stop_step, plan.ramp_steps, dt, FALLEN_UP_Z)
    t_ctl = 0.0
    for _ in range(plan.settle_steps):  # onto the feet (not logged)
        stepper.step(t_ctl)
        t_ctl += dt
    hops_at_start = 0
    for k in range(plan.n_steps):
        if k == plan.gait_start_step:
            ctl.start(t_ctl)
            hops_at_start = ctl.hops
        if k == plan.gait_stop_step:
            ctl.stop()
        if k == plan.fault_step:
            _start_fault(spec, stepper)
        q, dq, b = stepper.step(t_ctl)
        t_ctl += dt
        current = stepper.current
        if on_step is not None:
            on_step(k - plan.gait_start_step, robot, ctl, b, q, dq, current)
        stats.observe(k, b, lambda: current[0::2] ** 2 + current[1::2] ** 2, 2)
        kt = plan.step_to_tick.get(k)
        if kt is not None:
            values[kt], motors[kt] = sensors.record(q, dq, current)
            if on_tick is not None:
                _call_on_tick(on_tick, control, spec, float(plan.tick_t[kt]), values[kt], b)
    stats.finish(robot.body_state())
    return values, motors, stats, ctl.hops - hops_at_start


def _call_on_tick(on_tick: TickCallback, control: TrialControl, spec: TrialSpec, t_s: float, values: np.ndarray,
                  body) -> None:
    control._time_s = t_s
    control.body_position_m = body.position_m.copy()
    on_tick(Tick(time_ms=spec.boot_ms + t_s * 1000.0, values=values.copy(), present=np.ones(4, dtype=bool),
                 limbs=ARRAY_ORDER), control)


def _fill_standing(spec: TrialSpec, plan: _StepPlan, values: np.ndarray, motors: np.ndarray) -> None:
    """Standing outside the window: the settled state (the window's first or last 12 ticks) with fresh sensor
    noise, in place."""
    idx = np.flatnonzero(plan.in_window)
    rng = spec.rng(2)
    rng_motor = spec.rng(6)
    for sel, ref in ((plan.before, idx[:12]), (plan.after, idx[-12:])):
        if not sel.any():
            continue
        vals = _standing_values(spec, values[ref], int(sel.sum()), rng)
        values[sel] = vals
        motors[sel] = _standing_motors(spec, vals, motors[ref], rng_motor)


def _standing_values(spec: TrialSpec, ref: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """``m`` standing ticks (m, 4, 4) of LOG_V1_CHANNELS: the mean of the settled ticks ``ref`` (no extension
    rate) with the sensors' noise, the currents quantised."""
    n = spec.noise
    mean = ref.mean(axis=0)
    mean[:, 1] = 0.0
    noise = np.stack([
        rng.normal(0.0, n.encoder_rad * 0.12, (m, 4)),
        rng.normal(0.0, n.velocity_mps, (m, 4)),
        rng.normal(0.0, n.current_a, (m, 4)),
        rng.normal(0.0, n.current_a, (m, 4)),
    ], axis=-1)
    vals = mean[None] + noise
    vals[..., 2:] = np.round(vals[..., 2:] / n.current_lsb_a) * n.current_lsb_a
    return vals


def _standing_motors(spec: TrialSpec, vals: np.ndarray, ref: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The motors of the repeated standing ticks (``vals`` (m, 4, 4) of LOG_V1_CHANNELS), consistent with them:
    the spread from each tick's logged extension, the leg angle the settled ticks ``ref`` measured with the
    encoders' noise, quantised like the encoders; the velocities those of a standing leg (zero) with their
    noise."""
    n = spec.noise
    m = vals.shape[0]
    theta_ref, _ = kin.leg_from_motor_angles(ref[..., 0], ref[..., 1], SIDE_SIGN)
    theta = theta_ref.mean(axis=0)[None] + rng.normal(0.0, n.encoder_rad / math.sqrt(2.0), (m, 4))
    psi = kin.spread_from_extension(vals[..., 0])
    q_a, q_b = kin.motor_angles_from_leg(theta, psi, SIDE_SIGN)
    q_a = np.round(q_a / n.encoder_lsb_rad) * n.encoder_lsb_rad
    q_b = np.round(q_b / n.encoder_lsb_rad) * n.encoder_lsb_rad
    dq = rng.normal(0.0, n.motor_velocity_rad_s, (m, 4, 2))
    return np.stack([q_a, q_b, dq[..., 0], dq[..., 1]], axis=-1)


def _log_times(spec: TrialSpec, tick_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(time_ms (T, 4), present (T, 4))`` of the records as the robot prints them: controller clock (ms),
    jitter and drops unless clean."""
    n_ticks = tick_t.shape[0]
    t_ms = spec.boot_ms + tick_t * 1000.0
    present = np.ones((n_ticks, 4), dtype=bool)
    if spec.clean:
        times = np.repeat(np.rint(t_ms)[:, None], 4, axis=1)
    else:
        a = spec.artefacts
        rng = spec.rng(3)
        jitter = np.clip(rng.normal(0.0, a.jitter_ms, (n_ticks, 4)), -4.0, 4.0)
        times = np.rint(t_ms[:, None] + jitter)
        times = np.maximum.accumulate(times, axis=0)
        drop_tick = rng.random(n_ticks) < a.drop_tick_prob
        drop_rec = rng.random((n_ticks, 4)) < a.drop_record_prob
        present &= ~(drop_tick[:, None] | drop_rec)
        present[0] = present[-1] = True
    return times, present


def simulate_trial(spec: TrialSpec) -> Trial:
    """The 60 Hz records of one simulated trial (see :func:`run_trial`)."""
    return run_trial(spec).trial


__all__ = ["MINITAUR_FAULT_KINDS", "MOTOR_CHANNELS", "MOTOR_NAMES", "TrialSpec", "TrialRun", "TrialControl",
           "SensorNoise", "SerialArtefacts", "run_trial", "simulate_trial", "random_spec", "fault_fields",
           "weak_current_limits"]
