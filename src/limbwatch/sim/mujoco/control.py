"""The MuJoCo robots' two controller families; neither knows of a fault.

* ``closed``: this project's closed-loop gaits, the A1's (:mod:`limbwatch.sim.a1.gait`) ported to any
  12-joint leg geometry: a trot or a walk as foot paths per leg (stance: the foot moves back at the
  commanded speed; swing: a half-cosine forward, a half-sine up), two-link inverse kinematics to
  joint targets, leg lengths corrected for body pitch and roll, an integral speed loop on the body's
  measured forward speed, a PD servo on every joint.
* ``cpg``: an open-loop central pattern generator: four phase oscillators coupled (Kuramoto) towards
  the trot's phase offsets from random initial phases; each leg's thigh swings as a sine of its phase,
  its knee bends in the swing half (the thigh moving forward); a levelling reflex changes the leg
  lengths against body roll and pitch (the only feedback: no speed loop, no foot paths, its own
  frequency, amplitudes and softer servo gains).

Pure functions and small classes: joint targets from the time and the body state.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np

from limbwatch.sim.mujoco.models import MjRobot
from limbwatch.sim.mujoco.robot import LegGeometry


class Controller(enum.Enum):
    CLOSED = "closed"
    CPG = "cpg"

    def __str__(self) -> str:
        return self.value


class MjGait(enum.Enum):
    TROT = "trot"
    WALK = "walk"

    def __str__(self) -> str:
        return self.value


#: Per gait: duty factor and phase offsets per leg (FL, FR, RL, RR: the XML's order). The trot pairs the
#: diagonals FL+RR and FR+RL; the walk is the A1's lateral sequence FR, RL, FL, RR.
GAIT_DUTY_OFFSETS = {MjGait.TROT: (0.55, (0.5, 0.0, 0.0, 0.5)), MjGait.WALK: (0.78, (0.5, 0.0, 0.25, 0.75))}
SPEED_KI_PER_S = 1.5
SPEED_RAMP_S = 1.0
#: Leg-length change against body pitch and roll, per metre of standing height (m/rad per m). Chosen among
#: 0.55, 1.0 and 2.0 on hand-run trials: 2.0 slows the intact trot to ~60 % of its command, 0.55 lets
#: a robot with a short stump roll over while it stands; 1.0 keeps the intact trot within 10 % of its command.
ATTITUDE_GAIN_PER_M = 1.0
#: The CPG's coupling (1/s) and its levelling reflex (leg length per rad of tilt, per metre of height).
CPG_COUPLING_PER_S = 4.0
CPG_REFLEX_PER_M = 0.8


def stacked(geom: tuple[LegGeometry, ...]) -> LegGeometry:
    """The legs' geometries as one :class:`LegGeometry` of (4,) arrays (for :func:`leg_ik` on all legs at once)."""
    return LegGeometry(*(np.array([getattr(g, f.name) for g in geom]) for f in dataclasses.fields(LegGeometry)))


def leg_ik(x: np.ndarray, z: np.ndarray, g: LegGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Thigh and calf joint angles (rad) that put the foot at ``(x, z)`` (m) below the thigh joint (``g``: one
    leg's geometry, or :func:`stacked` for arrays of legs)."""
    c = np.minimum(np.maximum((x**2 + z**2 - g.l1**2 - g.l2**2) / (2 * g.l1 * g.l2), -1.0), 1.0)
    p2 = g.knee_sign * np.arccos(c)
    p1 = np.arctan2(-x, -z) + np.arctan2(g.l2 * np.sin(-p2), g.l1 + g.l2 * np.cos(p2))
    return (p1 - g.a1) / g.s1, (p2 - g.a2) / g.s2


def leg_fk(q_thigh, q_calf, g: LegGeometry) -> tuple[np.ndarray, np.ndarray]:
    p1 = g.s1 * np.asarray(q_thigh) + g.a1
    p2 = p1 + g.s2 * np.asarray(q_calf) + g.a2
    return -g.l1 * np.sin(p1) - g.l2 * np.sin(p2), -g.l1 * np.cos(p1) - g.l2 * np.cos(p2)


def stand_pose(geom: tuple[LegGeometry, ...], height_m: float) -> np.ndarray:
    """The 12 joint targets of the standing robot: feet under the thigh joints, ``height_m`` below."""
    th, ca = leg_ik(np.zeros(4), np.full(4, -height_m), stacked(geom))
    return np.column_stack([np.zeros(4), th, ca]).reshape(-1)


def servo(q_des: np.ndarray, q: np.ndarray, dq: np.ndarray, kp: float, kd: float) -> np.ndarray:
    return kp * (q_des - q) - kd * dq


class ClosedLoopGait:
    """Foot paths of a trot or walk at ``speed_mps``, tracked through inverse kinematics (the A1's controller)."""

    def __init__(self, cfg: MjRobot, geom: tuple[LegGeometry, ...], gait: MjGait, speed_mps: float, dt_s: float):
        self.cfg, self.geom, self.gait, self.speed, self.dt = cfg, geom, gait, speed_mps, dt_s
        self.g4 = stacked(geom)
        self.period = cfg.trot_period_s if gait is MjGait.TROT else cfg.walk_period_s
        self.duty, self.offsets = GAIT_DUTY_OFFSETS[gait]
        self._offsets = np.array(self.offsets)
        self.fore = np.array([g.fore for g in geom])
        self.left = np.array([g.left for g in geom])
        self.ramp_steps = int(round(SPEED_RAMP_S / dt_s))
        self.v_int = 0.0
        self.kp, self.kd = cfg.kp_nm_per_rad, cfg.kd_nm_s_per_rad

    def feet(self, t_s: float, v: float) -> tuple[np.ndarray, np.ndarray]:
        step = v * self.period * self.duty
        h, duty = self.cfg.body_height_m, self.duty
        ph = (t_s / self.period + self._offsets) % 1.0
        stance = ph < duty
        s = np.where(stance, 0.0, (ph - duty) / (1.0 - duty))
        x = np.where(stance, step / 2 - step * ph / duty, -step / 2 + step * (1 - np.cos(np.pi * s)) / 2)
        z = np.where(stance, -h, -h + self.cfg.step_height_m * np.sin(np.pi * s))
        return x, z

    def targets(self, k_gait: int | None, body) -> np.ndarray:
        h = self.cfg.body_height_m
        if k_gait is None or k_gait < 0:
            x, z = np.zeros(4), np.full(4, -h)
        else:
            v_cmd = self.speed * min(1.0, k_gait / max(self.ramp_steps, 1))
            if k_gait >= self.ramp_steps:
                self.v_int = float(np.clip(self.v_int + SPEED_KI_PER_S * (self.speed - body.forward_velocity_mps)
                                           * self.dt, -self.speed, self.speed))
            x, z = self.feet(k_gait * self.dt, v_cmd + self.v_int)
        dz = ATTITUDE_GAIN_PER_M * h * (self.fore * body.pitch_rad - self.left * body.roll_rad)
        th, ca = leg_ik(x, z - dz, self.g4)
        return np.column_stack([np.zeros(4), th, ca]).reshape(-1)


class CpgGait:
    """Coupled phase oscillators at ``freq_hz`` towards a trot; thigh sines of amplitude ``thigh_amp_rad``, the
    knee bent by ``calf_lift_rad`` at the middle of a swing; a levelling reflex on roll and pitch."""

    TROT_OFFSETS = (0.5, 0.0, 0.0, 0.5)

    def __init__(self, cfg: MjRobot, geom: tuple[LegGeometry, ...], freq_hz: float, thigh_amp_rad: float,
                 phase0: np.ndarray, dt_s: float):
        self.cfg, self.geom, self.f, self.amp, self.dt = cfg, geom, freq_hz, thigh_amp_rad, dt_s
        self.theta = 2 * math.pi * np.asarray(phase0, dtype=float)
        self.g4 = stacked(geom)
        self.want = 2 * math.pi * np.array(self.TROT_OFFSETS)
        self.stand = stand_pose(geom, cfg.body_height_m)
        self.fore = np.array([g.fore for g in geom])
        self.left = np.array([g.left for g in geom])
        self.kp, self.kd = cfg.cpg_kp_nm_per_rad, cfg.cpg_kd_nm_s_per_rad
        self.ramp = int(round(SPEED_RAMP_S / dt_s))

    @staticmethod
    def nominal_speed_mps(cfg: MjRobot, freq_hz: float, thigh_amp_rad: float) -> float:
        """The speed of a foot that sweeps ``2 amp`` of thigh angle at the standing height in each stance half."""
        return 4.0 * thigh_amp_rad * cfg.body_height_m * freq_hz

    def _advance(self) -> None:
        r = self.theta - self.want  # in phase when the oscillators keep the trot's offsets
        dtheta = 2 * math.pi * self.f + CPG_COUPLING_PER_S * np.sin(r[None, :] - r[:, None]).sum(axis=1)
        self.theta = self.theta + dtheta * self.dt

    def targets(self, k_gait: int | None, body) -> np.ndarray:
        q = self.stand.copy()
        h, g4 = self.cfg.body_height_m, self.g4
        if k_gait is not None and k_gait >= 0:
            self._advance()
            a = self.amp * min(1.0, k_gait / max(self.ramp, 1))
            s, c = np.sin(self.theta), np.cos(self.theta)
            lift = self.cfg.cpg_calf_lift_rad * np.maximum(-c, 0.0) * min(1.0, k_gait / max(self.ramp, 1))
            q[1::3] += a * s / g4.s1
            q[2::3] += g4.knee_sign * lift / g4.s2
        # levelling reflex: lengthen the low legs (a knee less bent), the thigh half as much back
        dl = CPG_REFLEX_PER_M * h * (self.fore * body.pitch_rad - self.left * body.roll_rad)
        p2 = g4.s2 * q[2::3] + g4.a2
        L = np.sqrt(g4.l1**2 + g4.l2**2 + 2 * g4.l1 * g4.l2 * np.cos(p2))
        dL_dp2 = -g4.l1 * g4.l2 * np.sin(p2) / L
        safe = np.where(np.abs(dL_dp2) > 1e-3, dL_dp2, np.inf)
        dp2 = np.minimum(np.maximum(dl / safe, -0.4), 0.4)
        q[2::3] += dp2 / g4.s2
        q[1::3] -= 0.5 * dp2 / g4.s1
        return q
