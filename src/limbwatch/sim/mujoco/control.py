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

import enum

import numpy as np

from limbwatch.sim.legs import CpgGait, CpgParams, LegGeometry, leg_fk, leg_ik, servo, stacked, stand_pose
from limbwatch.sim.mujoco.models import MjRobot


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




def cpg_params(cfg: MjRobot) -> CpgParams:
    return CpgParams(cfg.body_height_m, cfg.cpg_calf_lift_rad, cfg.cpg_kp_nm_per_rad, cfg.cpg_kd_nm_s_per_rad)


__all__ = ["ClosedLoopGait", "Controller", "CpgGait", "MjGait", "cpg_params", "leg_fk", "leg_ik", "servo",
           "stand_pose"]
