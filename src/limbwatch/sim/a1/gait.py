"""Gaits of the A1: foot paths per leg (trot, walk), leg inverse kinematics, and the joint PD servo.

Pure functions and a small frozen config. A gait is a periodic phase per leg; a
leg in stance moves its foot backwards at the commanded speed, a leg in swing lifts
it and brings it forward (a half-cosine in x, a half-sine in z). The foot's target
in the leg's sagittal plane goes through the two-link inverse kinematics (thigh and
calf, 0.2 m each) to joint targets, which a PD servo tracks at 1 kHz.
A little attitude feedback (leg length against body pitch and roll) keeps the
open-loop gait upright on uneven contacts.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

THIGH_M = 0.2
CALF_M = 0.2


class Gait(enum.Enum):
    TROT = "trot"
    WALK = "walk"
    #: Three legs in phase (small hops), the lost leg tucked: what the A1 runs on three legs.
    TRIPOD = "tripod"

    def __str__(self) -> str:
        return self.value


#: Per gait: (period s, duty factor, phase offset per leg FR, FL, RR, RL).
GAIT_TIMING: dict[Gait, tuple[float, float, tuple[float, float, float, float]]] = {
    Gait.TROT: (0.36, 0.55, (0.0, 0.5, 0.5, 0.0)),  # diagonal pairs FR+RL, FL+RR
    Gait.WALK: (0.8, 0.78, (0.0, 0.5, 0.75, 0.25)),  # lateral sequence FR, RL, FL, RR
    Gait.TRIPOD: (0.25, 0.7, (0.0, 0.0, 0.0, 0.0)),  # the remaining three legs together
}


@dataclass(frozen=True)
class GaitParams:
    body_height_m: float = 0.27
    step_height_m: float = 0.07
    kp_nm_per_rad: float = 80.0
    kd_nm_s_per_rad: float = 1.5
    hip_kp_nm_per_rad: float = 80.0
    speed_ramp_s: float = 1.0
    #: Leg-length feedback on body pitch and roll (m per rad).
    attitude_gain_m_per_rad: float = 0.15
    stand_ramp_s: float = 0.3


def leg_ik(x_m: np.ndarray, z_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Thigh and calf angles (rad, URDF convention) that put the foot at ``(x, z)`` below the thigh joint."""
    r2 = x_m**2 + z_m**2
    c = np.clip((r2 - THIGH_M**2 - CALF_M**2) / (2 * THIGH_M * CALF_M), -1.0, 1.0)
    calf = -np.arccos(c)
    # The angle of the hip-foot line from straight down, towards -x for a positive thigh angle.
    a = np.arctan2(-x_m, -z_m)
    # Offset of that line from the thigh: atan2(l2 sin(-calf), l1 + l2 cos(calf)).
    b = np.arctan2(CALF_M * np.sin(-calf), THIGH_M + CALF_M * np.cos(calf))
    return a + b, calf


def leg_fk(thigh: np.ndarray, calf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The foot ``(x, z)`` below the thigh joint for thigh and calf angles (inverse of :func:`leg_ik`)."""
    x = -THIGH_M * np.sin(thigh) - CALF_M * np.sin(thigh + calf)
    z = -THIGH_M * np.cos(thigh) - CALF_M * np.cos(thigh + calf)
    return x, z


def stand_pose(params: GaitParams = GaitParams()) -> np.ndarray:
    """The 12 joint targets of the standing robot (Unitree order, hip/thigh/calf per leg)."""
    th, ca = leg_ik(np.zeros(4), np.full(4, -params.body_height_m))
    return np.column_stack([np.zeros(4), th, ca]).reshape(-1)


def foot_targets(phase: np.ndarray, gait: Gait, speed_mps: float, params: GaitParams,
                 stance_only: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Foot ``(x, z)`` per leg at gait phases ``phase`` (4,) in [0, 1)."""
    period, duty, _ = GAIT_TIMING[gait]
    step = speed_mps * period * duty
    h = params.body_height_m
    x = np.zeros(4)
    z = np.full(4, -h)
    for k in range(4):
        ph = phase[k] % 1.0
        if ph < duty:
            x[k] = step / 2 - step * ph / duty
        else:
            s = (ph - duty) / (1.0 - duty)
            x[k] = -step / 2 + step * (1 - math.cos(math.pi * s)) / 2
            z[k] = -h + params.step_height_m * math.sin(math.pi * s)
    return x, z


def gait_phases(t_s: float, gait: Gait) -> np.ndarray:
    period, _, offsets = GAIT_TIMING[gait]
    return (t_s / period + np.asarray(offsets)) % 1.0


def joint_targets(x: np.ndarray, z: np.ndarray, pitch_rad: float, roll_rad: float,
                  params: GaitParams, y: np.ndarray | None = None) -> np.ndarray:
    """12 joint targets from foot targets, with leg lengths corrected for body pitch and roll.

    ``y`` (4,): lateral foot offsets (m, body frame, + left), through the hip abduction joint.
    """
    # Legs FR, FL, RR, RL: front +1/rear -1, right -1/left +1 (body frame: x forward, y left).
    fore = np.array([1.0, 1.0, -1.0, -1.0])
    left = np.array([-1.0, 1.0, -1.0, 1.0])
    g = params.attitude_gain_m_per_rad
    # Nose down (pitch > 0 about y in PyBullet's convention) -> lengthen front legs.
    dz = g * (fore * pitch_rad - left * roll_rad)
    th, ca = leg_ik(x, z - dz)
    hip = np.zeros(4) if y is None else np.arcsin(np.clip(np.asarray(y) / params.body_height_m, -0.5, 0.5))
    return np.column_stack([hip, th, ca]).reshape(-1)


#: Leg signs (Unitree order FR, FL, RR, RL): front +1 / rear -1, left +1 / right -1.
FORE = np.array([1.0, 1.0, -1.0, -1.0])
LEFT = np.array([-1.0, 1.0, -1.0, 1.0])


def tripod_offsets(lost_leg: int, shift_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Foot offsets ``(dx, dy)`` that move the body away from the lost leg's corner by ``shift_m``."""
    return np.full(4, FORE[lost_leg] * shift_m), np.full(4, LEFT[lost_leg] * shift_m)


#: Joint targets of a tucked (lost) leg: the thigh raised towards the body's middle (backwards for a
#: front leg, forwards for a rear one: what remains of the leg shifts the weight into the tripod),
#: the calf folded.
TUCKED_THIGH_RAD = 1.6
TUCKED_THIGH_REAR_RAD = -0.9
TUCKED_CALF_RAD = -2.6


def tucked_thigh_rad(leg: int) -> float:
    """The tucked thigh angle of leg ``leg`` (Unitree order FR, FL, RR, RL)."""
    return TUCKED_THIGH_RAD if FORE[leg] > 0 else TUCKED_THIGH_REAR_RAD


def servo(q_des: np.ndarray, q: np.ndarray, dq: np.ndarray, params: GaitParams) -> np.ndarray:
    """PD torques (N·m) for the 12 joints."""
    kp = np.tile([params.hip_kp_nm_per_rad, params.kp_nm_per_rad, params.kp_nm_per_rad], 4)
    return kp * (q_des - q) - params.kd_nm_s_per_rad * dq
