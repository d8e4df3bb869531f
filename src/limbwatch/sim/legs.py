"""Leg kinematics for any 12-joint quadruped, and the open-loop CPG gait; shared by the A1 and the MuJoCo robots.

Pure functions and small classes. A leg lives in its sagittal plane (:class:`LegGeometry`); :class:`CpgGait`
is the second controller family of issue 28: four Kuramoto-coupled phase oscillators towards the trot's
offsets from random initial phases, each thigh a sine of its phase, the knee bent in the swing half (the
thigh moving forward), a levelling reflex (leg lengths against body roll and pitch) its only feedback.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

#: The CPG's coupling (1/s) and its levelling reflex (leg length per rad of tilt, per metre of height).
CPG_COUPLING_PER_S = 4.0
CPG_REFLEX_PER_M = 0.8
#: The CPG's amplitudes ramp up over its first second.
CPG_RAMP_S = 1.0


@dataclass(frozen=True)
class LegGeometry:
    """A leg in its sagittal plane, probed from the compiled model at zero joint angles (base frame).

    The foot below the thigh joint is ``x = -l1 sin(p1) - l2 sin(p1 + p2)``, ``z = -l1 cos(p1) - l2 cos(p1 + p2)``
    with ``p1 = s1 q_thigh + a1`` and ``p2 = s2 q_calf + a2`` (``s``: the joint axis' sign about the base's y,
    ``a``: the link's angle from straight down at zero); ``fore``/``left`` the leg's corner (+1/-1)."""

    l1: float
    l2: float
    a1: float
    a2: float
    s1: float
    s2: float
    hip_sign: float  # hip axis' sign about the base's x
    fore: float
    left: float
    knee_sign: float  # the sign of p2 in the robot's stance (the knee's bending direction)



@dataclass(frozen=True)
class CpgParams:
    """A CPG gait's settings (SI units): stance height, knee lift, servo gains."""

    body_height_m: float
    calf_lift_rad: float
    kp_nm_per_rad: float
    kd_nm_s_per_rad: float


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


class CpgGait:
    """Coupled phase oscillators at ``freq_hz`` towards a trot; thigh sines of amplitude ``thigh_amp_rad``, the
    knee bent by ``calf_lift_rad`` at the middle of a swing; a levelling reflex on roll and pitch."""

    def __init__(self, params: CpgParams, geom: tuple[LegGeometry, ...], freq_hz: float, thigh_amp_rad: float,
                 phase0: np.ndarray, dt_s: float):
        self.cfg, self.geom, self.f, self.amp, self.dt = params, geom, freq_hz, thigh_amp_rad, dt_s
        self.theta = 2 * math.pi * np.asarray(phase0, dtype=float)
        self.g4 = stacked(geom)
        # the trot: a leg's diagonal partner in phase, the other pair half a period away
        self.want = 2 * math.pi * np.where(self.g4.fore * self.g4.left > 0, 0.5, 0.0)
        self.stand = stand_pose(geom, params.body_height_m)
        self.fore, self.left = self.g4.fore, self.g4.left
        self.kp, self.kd = params.kp_nm_per_rad, params.kd_nm_s_per_rad
        self.ramp = int(round(CPG_RAMP_S / dt_s))

    @staticmethod
    def nominal_speed_mps(height_m: float, freq_hz: float, thigh_amp_rad: float) -> float:
        """The speed of a foot that sweeps ``2 amp`` of thigh angle at the standing height in each stance half."""
        return 4.0 * thigh_amp_rad * height_m * freq_hz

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
            lift = self.cfg.calf_lift_rad * np.maximum(-c, 0.0) * min(1.0, k_gait / max(self.ramp, 1))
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
