"""Standing and fore-aft pronking, as leg set points for a PD servo on the motor angles.

The Minitaur's low-level controller is a PD loop on the motor angles at 1 kHz;
a gait only moves its set points and gains. Here every leg is commanded in its
polar coordinates: a target extension ``r`` (hip axis to toe) and a target leg
angle ``theta`` (body frame, toe forward positive), each with its own stiffness
and damping. :func:`servo_torques` turns that into the two motors' torques: a PD
on the motors' common mode (the spread ``psi``, i.e. the extension) and on their
differential mode (the leg angle); both are linear in the two motor angles, so
it is a PD on the motor angles with coupled gains, as the robot's SDK does.

Pronking (Kenneally/Koditschek-style, all legs in phase) is a state machine
shared by the legs:

* ``FLIGHT``: legs at the touchdown extension, swung to the touchdown angle
  (world frame, so the body's pitch is compensated). The stepping policy picks
  the angle: ``fixed`` (from the commanded speed, the neutral point) or
  ``raibert`` (neutral point plus a gain on the speed error).
* ``COMPRESSION``: from touchdown (two or more toes in contact) the legs are
  springs at the touchdown extension; the hips sweep the legs back at the
  commanded speed and level the body's pitch.
* ``THRUST``: from the bottom of the stance the legs extend toward ``r_max``
  at full stiffness until they are extended or off the ground.

With a lost limb the controller runs the tripedal gait
(:meth:`PronkController.set_tripedal`, switchable at any time while running:
the hook for closed-loop runs). The default is the *tripod bounce*
(:meth:`PronkController._tripod_bounce`): the three legs bounce in phase on the
ground (brief flights of all toes), lean toward the lost leg's end so the centre
of mass sits inside the support triangle, sweep fore-aft with an amplitude that
follows the speed error, and level roll and pitch by differential extension.

The lost leg's two motors are still there and still driven: what the tripedal
gait does with them is :class:`StumpPose` (``GaitParams.lost_leg``). By default
(``STOW``) it folds them to ``stow_extension_m`` and holds the leg angle at zero,
out of the way, as a recovery gait that knows which leg is gone does.
``TOUCHDOWN`` holds the touchdown extension and swings along with the sweep (the
earlier default: the leg sits in the intact legs' flight pose); ``FOLLOW`` runs the
common bounce set points, unloaded, as a synchronised controller that ignores the
loss would. Mid-run
faults keep the quadrupedal controller, which drives the lost leg's motors like
the others whatever the pose setting. A
true tripedal pronk with a force-controlled stance (the three legs' vertical
forces solved for total force, roll and pitch moments) is
:meth:`PronkController._tripedal_stance`, used when ``tripod_bounce`` is off; it
was not stable enough to ship (see docs/simulator.md).

For a weak motor the controller runs the *spare gait*
(:meth:`PronkController.set_spare`, also switchable while running): the
quadrupedal pronk with a reduced load share on one leg (a softer, shorter
thrust on it and, balanced, on its diagonal; the two other legs thrust more).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

import numpy as np


def _clip(x, lo, hi):
    """``np.clip`` without its overhead (the 1 kHz loop calls this often)."""
    return np.minimum(np.maximum(x, lo), hi)


def _fclip(x, lo, hi) -> float:
    return float(min(max(float(x), lo), hi))

from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.sim import kinematics as kin

#: +1 for the front legs, -1 for the back legs; +1 left, -1 right (array order LF, LB, RF, RB).
FRONT_SIGN = np.array([1.0 if limb in (Limb.LF, Limb.RF) else -1.0 for limb in ARRAY_ORDER])
LEFT_SIGN = np.array([1.0 if limb in (Limb.LF, Limb.LB) else -1.0 for limb in ARRAY_ORDER])
#: Hip axes (fore-aft) and toes (lateral) relative to the body's centre, m (body frame).
HIP_X_M = 0.21 * FRONT_SIGN
TOE_Y_M = 0.11 * LEFT_SIGN


class Policy(enum.Enum):
    """How the touchdown angle is chosen."""

    FIXED = "fixed"
    RAIBERT = "raibert"


class StumpPose(enum.Enum):
    """What the tripedal gait commands to the lost leg's motors (see the module doc)."""

    STOW = "stow"
    TOUCHDOWN = "touchdown"
    FOLLOW = "follow"


class Phase(enum.IntEnum):
    STAND = 0
    FLIGHT = 1
    COMPRESSION = 2
    THRUST = 3


@dataclass(frozen=True)
class GaitParams:
    """Set points and gains of the pronking controller (SI units in the names).

    Stiffnesses are per motor, on the spread (``*_psi``, N·m/rad) and on the
    leg angle (``*_theta``, N·m/rad); near the standing pose 7 N·m/rad on the
    spread is about 1000 N/m radially.
    """

    stand_extension_m: float = 0.17
    touchdown_extension_m: float = 0.20
    thrust_target_m: float = 0.24
    liftoff_extension_m: float = 0.225
    touchdown_min_flight_s: float = 0.05
    max_compression_s: float = 0.10
    max_thrust_s: float = 0.12
    # Servo gains per phase.
    kp_psi_stand: float = 20.0
    kd_psi_stand: float = 0.4
    kp_theta_stand: float = 10.0
    kd_theta_stand: float = 0.2
    kp_psi_flight: float = 12.0
    kd_psi_flight: float = 0.15
    kp_theta_flight: float = 8.0
    kd_theta_flight: float = 0.12
    kp_psi_compression: float = 10.0
    kd_psi_compression: float = 0.10
    kp_psi_thrust: float = 8.0
    kd_psi_thrust: float = 0.05
    kp_theta_stance: float = 20.0
    kd_theta_stance: float = 0.3
    # Body pitch levelling in stance (hip torque, N·m per rad and per rad/s, per motor pair).
    kp_pitch_nm: float = 0.0
    kd_pitch_nm_s: float = 0.0
    # Roll / pitch levelling by differential thrust (m of extension target per rad).
    roll_thrust_m_per_rad: float = 0.5
    pitch_thrust_m_per_rad: float = 0.3
    roll_rate_thrust_m_s: float = 0.1
    pitch_rate_thrust_m_s: float = 0.02
    # Stepping.
    nominal_stance_s: float = 0.03
    raibert_gain_s: float = 0.15
    max_speed_error_mps: float = 0.5
    max_touchdown_angle_rad: float = 0.40
    speed_ramp_s: float = 1.5
    speed_filter_s: float = 0.15
    # Tripedal adaptation.
    tripedal_diagonal_share: float = 0.55
    tripedal_side_share: float = 1.2
    tripedal_lean_rad: float = 0.5
    stand_level_gain: float = 0.3
    stance_theta_from_target: float = 0.0
    tripedal_thrust_target_m: float = 0.24
    # Tripedal stance: force control, the three legs' vertical forces solved for total force, roll and pitch.
    body_mass_kg: float = 6.0
    tri_compression_stiffness_n_m: float = 2500.0
    tri_compression_damping_n_s_m: float = 60.0
    tri_thrust_force_n: float = 110.0
    tri_kp_roll_nm: float = 40.0
    tri_kd_roll_nm_s: float = 2.0
    tri_kp_pitch_nm: float = 40.0
    tri_kd_pitch_nm_s: float = 2.0
    tri_max_leg_force_n: float = 60.0
    tri_max_extension_m: float = 0.26
    # The tripod bounce (the tripedal gait used by default: see the module doc).
    tripod_bounce: bool = True
    bounce_frequency_hz: float = 3.0
    bounce_amplitude_m: float = 0.025
    bounce_efficiency: float = 0.6
    bounce_max_sweep_rad: float = 0.35
    kp_theta_bounce: float = 20.0
    bounce_max_motor_nm: float = 3.3
    bounce_guard_extension_m: float = 0.13
    bounce_pitch_comp_front_lost: float = 1.0
    bounce_pitch_comp_back_lost: float = 0.0
    bounce_kp_rad_s_per_m: float = 0.5
    bounce_ki_rad_per_m: float = 0.5
    kd_theta_bounce: float = 0.3
    tripedal_diagonal_lean_rad: float = 0.0
    # The lost leg's motors under the tripedal gait (see StumpPose).
    lost_leg: StumpPose = StumpPose.STOW
    stow_extension_m: float = 0.12
    # The spare gait (PronkController.set_spare): the spared leg's radial stiffness in stance and its thrust
    # extension scaled by this share; the others raised to keep the total.
    spare_load_share: float = 0.5
    # Balanced sparing: the spared leg's diagonal is spared as much and the other two take up the rest (2 - share
    # each), so the thrust set points keep their sum and put no roll or pitch moment on the body.
    spare_balanced: bool = True


@dataclass
class LegCommand:
    """Per-leg servo set points (arrays of 4, legs in array order)."""

    r_m: np.ndarray
    theta_rad: np.ndarray
    kp_psi: np.ndarray
    kd_psi: np.ndarray
    kp_theta: np.ndarray
    kd_theta: np.ndarray
    torque_theta_nm: np.ndarray = field(default_factory=lambda: np.zeros(4))
    force_r_n: np.ndarray = field(default_factory=lambda: np.zeros(4))  # feed-forward radial force
    #: Give the extension priority: the leg-angle torque only gets what the motor has left (N·m per motor).
    max_motor_nm: np.ndarray | float | None = None


def servo_torques(cmd: LegCommand, q: np.ndarray, dq: np.ndarray, side_sign: np.ndarray,
                  geometry: kin.LegGeometry = kin.DEFAULT_GEOMETRY, max_common_nm: float = 2.6) -> np.ndarray:
    """SDK-sense torques (8,) of the PD servo on the motor angles for the leg set points ``cmd``.

    The common mode (extension) is clipped at ``max_common_nm`` so that the
    differential mode (leg angle) keeps some authority when the legs thrust.
    """
    q_a, q_b = q[0::2], q[1::2]
    dq_a, dq_b = dq[0::2], dq[1::2]
    theta, psi = kin.leg_from_motor_angles(q_a, q_b, side_sign)
    dpsi = -0.5 * (dq_a + dq_b)
    dtheta = side_sign * 0.5 * (dq_b - dq_a)
    psi_des = kin.spread_from_extension(cmd.r_m, geometry)
    # Common mode: q_a + q_b = 2 (pi - psi), so a torque tau_c on both motors drives psi by -2 tau_c.
    tau_c = cmd.kp_psi * (psi - psi_des) + cmd.kd_psi * dpsi - 0.5 * kin.extension_derivative(psi, geometry) * cmd.force_r_n
    tau_c = _clip(tau_c, -max_common_nm, max_common_nm)
    # Differential mode: q_b - q_a = 2 s theta.
    tau_d = side_sign * (cmd.kp_theta * (cmd.theta_rad - theta) - cmd.kd_theta * dtheta + cmd.torque_theta_nm)
    half = 0.5 * tau_d
    if cmd.max_motor_nm is not None:
        room = np.maximum(cmd.max_motor_nm - np.abs(tau_c), 0.0)
        half = _clip(half, -room, room)
    out = np.empty(8)
    out[0::2] = tau_c - half
    out[1::2] = tau_c + half
    return out


@dataclass(frozen=True)
class GaitInput:
    """What the controller reads each tick (legs in array order)."""

    t_s: float
    r_m: np.ndarray
    theta_rad: np.ndarray
    dr_mps: np.ndarray
    contact: np.ndarray  # (4,) bool: toe on the ground
    pitch_rad: float  # positive = nose down
    roll_rad: float  # positive = left side up
    pitch_rate_rad_s: float
    roll_rate_rad_s: float
    forward_speed_mps: float


class PronkController:
    """The pronking state machine; one instance per trial."""

    def __init__(self, params: GaitParams, policy: Policy, speed_mps: float, *, lost: Limb | None = None,
                 spare: Limb | None = None):
        if lost is not None and spare is not None:
            raise ValueError("a pronk controller runs the tripedal gait or the spare gait, not both")
        self.g = params
        self.policy = policy
        self.speed_cmd_mps = float(speed_mps)
        self.phase = Phase.STAND
        self.phase_t0_s = 0.0
        self.running = False
        self.run_t0_s = 0.0
        self.speed_est_mps = 0.0
        self.touchdown_angle_rad = 0.0
        self.stance_theta0 = np.zeros(4)
        self.hops = 0
        self.hop_times_s: list[float] = []
        self.stance_durations_s: list[float] = []
        self.touchdown_t_s = 0.0
        self.lost: Limb | None = None
        self._lost_j: int | None = None
        self.active = np.ones(4, dtype=bool)
        self.thrust_share = np.ones(4)
        self.spare: Limb | None = None
        #: Per leg: the radial stiffness in stance relative to the gait's (the spare gait lowers the spared leg's).
        self.stance_stiffness = np.ones(4)
        self.set_tripedal(lost)
        if spare is not None:
            self.set_spare(spare)

    # -- run-time switches --------------------------------------------------------------------
    def set_tripedal(self, lost: Limb | None) -> None:
        """Run the tripedal pronk without ``lost`` from now on (``None``: the quadrupedal pronk)."""
        g = self.g
        self.lost = lost
        self.spare = None
        self.stance_stiffness = np.ones(4)
        self._lost_j = None if lost is None else ARRAY_ORDER.index(lost)
        self.active = np.ones(4, dtype=bool)
        share = np.ones(4)
        if lost is not None:
            j = ARRAY_ORDER.index(lost)
            self.active[j] = False
            diag = int(np.flatnonzero((FRONT_SIGN == -FRONT_SIGN[j]) & (LEFT_SIGN == -LEFT_SIGN[j]))[0])
            share[:] = g.tripedal_side_share
            share[j] = 0.0
            share[diag] = g.tripedal_diagonal_share
        self.thrust_share = share
        # Toes toward the lost leg's end of the body: the centre of mass moves into the support triangle.
        self.lean_rad = np.zeros(4)
        if lost is not None:
            j = ARRAY_ORDER.index(lost)
            neighbours = self.active & (np.arange(4) != diag)
            self.lean_rad = np.where(neighbours, g.tripedal_lean_rad * FRONT_SIGN[j], 0.0)
            self.lean_rad[diag] = g.tripedal_diagonal_lean_rad * FRONT_SIGN[j]

    def set_spare(self, limb: Limb | None) -> None:
        """Run the quadrupedal pronk sparing ``limb`` from now on (``None``: the plain pronk): the spare gait.

        The pronk's legs are springs in stance (a PD on the extension) that thrust toward a target extension.
        The spare gait scales the spared leg's stance stiffness (compression and thrust) and its thrust
        extension (above the touchdown extension) by ``spare_load_share`` (``s``). Balanced (the default,
        ``spare_balanced``): its diagonal leg is spared as much and the two others take ``2 - s``, so the
        summed set points are the plain pronk's and the uneven share puts no roll or pitch moment on the body;
        otherwise only the spared leg gives up ``1 - s`` and the three others take a third of it each. Flight,
        touchdown angles and standing are the pronk's; the pronk has no heading control, and an uneven load share
        turns the robot (docs/simulator.md measures it). For a weak motor: its leg still works, with less of the
        body's weight on it (:attr:`limbwatch.verdict.Gait.SPARE_LF`...).
        """
        self.set_tripedal(None)
        if limb is None:
            return
        s = float(self.g.spare_load_share)
        if not 0.0 < s <= 1.0:
            raise ValueError(f"spare_load_share must be in (0, 1], got {s}")
        j = ARRAY_ORDER.index(limb)
        self.spare = limb
        if self.g.spare_balanced:
            diag = int(np.flatnonzero((FRONT_SIGN == -FRONT_SIGN[j]) & (LEFT_SIGN == -LEFT_SIGN[j]))[0])
            share = np.full(4, 2.0 - s)
            share[[j, diag]] = s
            self.stance_stiffness = share.copy()
        else:
            share = np.full(4, 1.0 + (1.0 - s) / 3.0)
            share[j] = s
            self.stance_stiffness = np.ones(4)
            self.stance_stiffness[j] = s
        self.thrust_share = share

    def start(self, t_s: float) -> None:
        """Leave standing: the first thrust comes from the standing crouch."""
        self.running = True
        self.run_t0_s = t_s
        self._enter(Phase.THRUST, t_s)

    def stop(self) -> None:
        """Stop pronking at the next touchdown and stand."""
        self.running = False

    # -- the policy ---------------------------------------------------------------------------
    def commanded_speed(self, t_s: float) -> float:
        if not self.running:
            return 0.0
        return self.speed_cmd_mps * min(1.0, (t_s - self.run_t0_s) / self.g.speed_ramp_s)

    def _touchdown_angle(self, t_s: float) -> float:
        g = self.g
        v_cmd = self.commanded_speed(t_s)
        x = v_cmd * g.nominal_stance_s / 2.0
        if self.policy is Policy.RAIBERT:
            err = _fclip(self.speed_est_mps - v_cmd, -g.max_speed_error_mps, g.max_speed_error_mps)
            x += g.raibert_gain_s * err
        a = math.asin(_fclip(x / g.touchdown_extension_m, -0.95, 0.95))
        return _fclip(a, -g.max_touchdown_angle_rad, g.max_touchdown_angle_rad)

    # -- the control law ----------------------------------------------------------------------
    def update(self, s: GaitInput) -> LegCommand:
        """The servo set points for this tick (the lost leg's as :class:`StumpPose` says)."""
        cmd = self._control(s)
        j = self._lost_j
        if j is None or self.g.lost_leg is not StumpPose.STOW:
            return cmd
        return self._stowed(cmd, j)

    def _stowed(self, cmd: LegCommand, j: int) -> LegCommand:
        """``cmd`` with leg ``j`` folded to the stow extension at leg angle 0, no feed-forward."""
        r, theta, torque, force = (np.array(np.broadcast_to(v, (4,)), dtype=float) for v in
                                   (cmd.r_m, cmd.theta_rad, cmd.torque_theta_nm, cmd.force_r_n))
        r[j] = self.g.stow_extension_m
        theta[j] = torque[j] = force[j] = 0.0
        return replace(cmd, r_m=r, theta_rad=theta, torque_theta_nm=torque, force_r_n=force)

    def _control(self, s: GaitInput) -> LegCommand:
        g = self.g
        t = s.t_s
        dt_phase = t - self.phase_t0_s
        act = self.active
        if self.phase in (Phase.FLIGHT, Phase.STAND):
            a = 0.001 / (g.speed_filter_s + 0.001)
            self.speed_est_mps += a * (s.forward_speed_mps - self.speed_est_mps)
        ones = np.ones(4)
        pitch_fix = -(g.kp_pitch_nm * s.pitch_rad + g.kd_pitch_nm_s * s.pitch_rate_rad_s)
        level = (-LEFT_SIGN * (g.roll_thrust_m_per_rad * s.roll_rad + g.roll_rate_thrust_m_s * s.roll_rate_rad_s)
                 + FRONT_SIGN * (g.pitch_thrust_m_per_rad * s.pitch_rad
                                 + g.pitch_rate_thrust_m_s * s.pitch_rate_rad_s))
        phase = self.phase

        if phase is Phase.STAND:
            r_set = g.stand_extension_m + _clip(g.stand_level_gain * level, -0.03, 0.03)
            return LegCommand(r_set, s.pitch_rad + self.lean_rad, g.kp_psi_stand * ones,
                              g.kd_psi_stand * ones, g.kp_theta_stand * ones, g.kd_theta_stand * ones)

        if self.lost is not None and g.tripod_bounce and self.running:
            return self._tripod_bounce(s, level)

        if phase is Phase.FLIGHT:
            td = self._touchdown_angle(t)
            self.touchdown_angle_rad = td
            r_set = g.touchdown_extension_m if self.running else g.stand_extension_m
            n_contact = int((s.contact & act).sum())
            if dt_phase > g.touchdown_min_flight_s and n_contact >= 2:
                target = td + s.pitch_rad + self.lean_rad
                self.stance_theta0 = (1 - g.stance_theta_from_target) * s.theta_rad + g.stance_theta_from_target * target
                if self.running:
                    self.touchdown_t_s = t
                    self._enter(Phase.COMPRESSION, t)
                else:
                    self._enter(Phase.STAND, t)
                return self._control(s)
            return LegCommand(r_set * ones, td + s.pitch_rad + self.lean_rad, g.kp_psi_flight * ones,
                              g.kd_psi_flight * ones, g.kp_theta_flight * ones, g.kd_theta_flight * ones)

        # Stance: the hips sweep the legs back at the commanded speed and level the pitch.
        v_cmd = self.commanded_speed(t)
        sweep = v_cmd / g.touchdown_extension_m * dt_phase if phase is Phase.COMPRESSION else 0.0
        theta_ref = self.stance_theta0 - sweep
        if phase is Phase.THRUST:
            theta_ref = self.stance_theta0 - v_cmd / g.touchdown_extension_m * (
                dt_phase + self._compression_s)
        if self.lost is not None:
            return self._tripedal_stance(s, phase, dt_phase, theta_ref)
        stiff = ones
        if self.spare is not None:
            stiff = self.stance_stiffness
        if phase is Phase.COMPRESSION:
            r_set = g.touchdown_extension_m * ones
            cmd = LegCommand(r_set, theta_ref, g.kp_psi_compression * stiff, g.kd_psi_compression * ones,
                             g.kp_theta_stance * ones, g.kd_theta_stance * ones, pitch_fix * ones)
            bottom = float(np.mean(s.dr_mps[act])) >= 0.0 and dt_phase > 0.01
            if bottom or dt_phase > g.max_compression_s:
                self._compression_s = dt_phase
                self._enter(Phase.THRUST, t)
            return cmd
        # THRUST
        top = g.thrust_target_m if self.lost is None else g.tripedal_thrust_target_m
        r_top = g.touchdown_extension_m + (top - g.touchdown_extension_m) * self.thrust_share
        r_set = np.where(act, r_top + level, g.touchdown_extension_m)
        kp = np.where(act, g.kp_psi_thrust, g.kp_psi_flight)
        if self.spare is not None:
            kp = kp * stiff
        cmd = LegCommand(r_set, theta_ref, kp, g.kd_psi_thrust * ones, g.kp_theta_stance * ones,
                         g.kd_theta_stance * ones, pitch_fix * ones)
        self._lift_off_when(float(np.mean(s.r_m[act])) >= g.liftoff_extension_m, s, dt_phase)
        return cmd

    _compression_s = 0.0
    _bounce_i = 0.0

    def _tripod_bounce(self, s: GaitInput, level: np.ndarray) -> LegCommand:
        """The three legs bounce in phase on the ground, sweeping back while extended (see the module doc)."""
        g = self.g
        ones = np.ones(4)
        t = s.t_s - self.run_t0_s
        w = 2 * math.pi * g.bounce_frequency_hz
        prev = math.sin(w * (t - 0.001))
        now = math.sin(w * t)
        if prev < 0.0 <= now:  # one bounce per cycle
            self.hops += 1
            self.hop_times_s.append(s.t_s)
        v = self.commanded_speed(s.t_s)
        amp = min(v / (2 * g.stand_extension_m * g.bounce_frequency_hz * g.bounce_efficiency), g.bounce_max_sweep_rad)
        r_set = g.stand_extension_m + g.bounce_amplitude_m * now + _clip(g.stand_level_gain * level, -0.03, 0.03)
        # Speed feedback on the sweep amplitude (PI on the filtered forward speed).
        a = 0.001 / (g.speed_filter_s + 0.001)
        self.speed_est_mps += a * (s.forward_speed_mps - self.speed_est_mps)
        err = v - self.speed_est_mps
        self._bounce_i = _fclip(self._bounce_i + g.bounce_ki_rad_per_m * err * 0.001,
                                       -g.bounce_max_sweep_rad, g.bounce_max_sweep_rad)
        amp = _fclip(amp + g.bounce_kp_rad_s_per_m * err + self._bounce_i,
                            -g.bounce_max_sweep_rad, g.bounce_max_sweep_rad)
        front_lost = self.lost in (Limb.LF, Limb.RF)
        comp = g.bounce_pitch_comp_front_lost if front_lost else g.bounce_pitch_comp_back_lost
        theta = self.lean_rad + comp * s.pitch_rad + amp * math.cos(w * t)
        if g.lost_leg is StumpPose.TOUCHDOWN:
            r_set = np.where(self.active, r_set, g.touchdown_extension_m)
        # FOLLOW: the common set point; STOW: update() folds the leg.
        return LegCommand(r_set, theta, g.kp_psi_stand * ones, g.kd_psi_stand * ones, g.kp_theta_bounce * ones,
                          g.kd_theta_bounce * ones,
                          max_motor_nm=np.where(s.r_m < g.bounce_guard_extension_m, g.bounce_max_motor_nm, 1e9))

    def _tripedal_stance(self, s: GaitInput, phase: Phase, dt_phase: float, theta_ref: np.ndarray) -> LegCommand:
        """Stance on three legs: their vertical forces give the total force and the levelling moments."""
        g = self.g
        act = self.active
        ones = np.ones(4)
        t = s.t_s
        r_mean = float(np.mean(s.r_m[act]))
        dr_mean = float(np.mean(s.dr_mps[act]))
        if phase is Phase.COMPRESSION:
            total = g.tri_compression_stiffness_n_m * (g.touchdown_extension_m - r_mean) \
                - g.tri_compression_damping_n_s_m * dr_mean
            total = max(total, 0.3 * g.body_mass_kg * 9.81)
        else:
            total = g.tri_thrust_force_n
        m_roll = -(g.tri_kp_roll_nm * s.roll_rad + g.tri_kd_roll_nm_s * s.roll_rate_rad_s)
        m_pitch_sum_xf = g.tri_kp_pitch_nm * s.pitch_rad + g.tri_kd_pitch_nm_s * s.pitch_rate_rad_s
        x = HIP_X_M + s.r_m * np.sin(s.theta_rad)
        idx = np.flatnonzero(act)
        a = np.vstack([np.ones(idx.size), TOE_Y_M[idx], x[idx]])
        try:
            f_act = np.linalg.solve(a, np.array([total, m_roll, m_pitch_sum_xf]))
        except np.linalg.LinAlgError:
            f_act = np.full(idx.size, total / idx.size)
        f = np.zeros(4)
        f[idx] = _clip(f_act, 0.0, g.tri_max_leg_force_n)
        force_r = f / np.maximum(np.cos(s.theta_rad - s.pitch_rad), 0.5)
        zero = np.zeros(4)
        # Legs past the cap (near the stretched-leg singularity) are pulled back instead.
        over = s.r_m > g.tri_max_extension_m
        force_r = np.where(over, 0.0, force_r)
        kp_psi = np.where(act & ~over, 0.0, g.kp_psi_flight)
        kd_psi = np.where(act & ~over, 0.02, g.kd_psi_flight)
        r_hold = np.where(over, g.tri_max_extension_m - 0.01, g.touchdown_extension_m)
        cmd = LegCommand(r_hold, theta_ref, kp_psi, kd_psi, g.kp_theta_stance * ones,
                         g.kd_theta_stance * ones, zero, force_r)
        if phase is Phase.COMPRESSION:
            if (dr_mean >= 0.0 and dt_phase > 0.01) or dt_phase > g.max_compression_s:
                self._compression_s = dt_phase
                self._enter(Phase.THRUST, t)
            return cmd
        self._lift_off_when(r_mean >= g.liftoff_extension_m, s, dt_phase)
        return cmd

    def _lift_off_when(self, extended: bool, s: GaitInput, dt_phase: float) -> None:
        """End the thrust (one hop more) when the legs are extended, all off the ground, or out of time."""
        airborne = not bool((s.contact & self.active).any()) and dt_phase > 0.02
        if extended or airborne or dt_phase > self.g.max_thrust_s:
            self.hops += 1
            self.hop_times_s.append(s.t_s)
            self.stance_durations_s.append(s.t_s - self.touchdown_t_s)
            self._enter(Phase.FLIGHT, s.t_s)

    def _enter(self, phase: Phase, t_s: float) -> None:
        self.phase = phase
        self.phase_t0_s = t_s
