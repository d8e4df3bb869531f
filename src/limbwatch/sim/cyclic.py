"""Cyclic gaits (bound, trot, walk): a clock sets each leg's stance and swing, the PD servo tracks them.

Each leg follows one shared gait clock with its own phase offset (array order LF,
LB, RF, RB). A leg is in **stance** for the first ``duty`` of its cycle and in
**swing** for the rest:

* stance: the leg is a stiff spring at the stance extension (plus the body's
  roll/pitch levelling by differential extension, plus an optional thrust
  ``push sin(pi u)``) and the hip sweeps the toe from ``+A`` to ``-A``, which
  carries the body forward by ``2 r sin A`` per stance (``sweep_share`` < 1
  trades sweep for a backward lean of the stance legs: the bound's propulsion);
* swing: the toe lifts (``r - lift sin(pi s)``) and swings back to ``+A``.

Leg angles and levelling are relative to the ground's slope as the controller
estimates it: the body's pitch low-passed over ``slope_filter_s``.

The sweep amplitude ``A`` comes from the commanded speed (``v = 2 r sin A /
(duty T)``) plus a PI term on the filtered forward-speed error, as the tripod
bounce does. The legs' phases are open loop (no contact-triggered switching),
as in ``pybullet_envs``' Minitaur trotting controller, so a lost leg changes
nothing for the controller: it keeps cycling the leg, unloaded, which is what
the robot does until something detects the loss. There is no tripedal recovery
gait for these gaits (:meth:`CyclicGaitController.set_tripedal` refuses a limb).

Gaits (phase offsets in array order LF, LB, RF, RB):

* ``bound``: front pair together, back pair half a cycle later;
* ``trot``: diagonal pairs (LF+RB, RF+LB) half a cycle apart;
* ``walk``: one leg at a time in the lateral sequence LB, LF, RB, RF, with a
  duty of 0.75 (three or four feet on the ground at all times).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from limbwatch.errors import SimulationError
from limbwatch.limbs import Limb
from limbwatch.sim.gaits import FRONT_SIGN, LEFT_SIGN, GaitInput, LegCommand, _clip, _fclip


class GaitKind(enum.Enum):
    """The gait a trial runs (the zoo's ``policy`` column)."""

    PRONK = "pronk"
    BOUND = "bound"
    TROT = "trot"
    WALK = "walk"


@dataclass(frozen=True)
class CyclicGaitParams:
    """Set points and gains of a cyclic gait (SI units in the names)."""

    name: str
    #: Phase offset of each leg's cycle (fraction of a cycle), array order LF, LB, RF, RB.
    phase_offsets: tuple[float, float, float, float]
    duty: float  # share of the cycle a leg is in stance
    frequency_hz: float  # cycles (strides) per second
    stance_extension_m: float = 0.18
    lift_m: float = 0.04
    max_sweep_rad: float = 0.35
    kp_psi_stance: float = 20.0
    kd_psi_stance: float = 0.4
    kp_psi_swing: float = 12.0
    kd_psi_swing: float = 0.15
    kp_theta: float = 15.0
    kd_theta: float = 0.25
    # Roll / pitch levelling by differential extension (m of extension per rad and per rad/s).
    roll_m_per_rad: float = 0.25
    pitch_m_per_rad: float = 0.25
    roll_rate_m_s: float = 0.02
    pitch_rate_m_s: float = 0.02
    max_level_m: float = 0.03
    # Speed feedback on the sweep amplitude.
    speed_kp_rad_s_per_m: float = 0.3
    speed_ki_rad_per_m: float = 0.3
    speed_filter_s: float = 0.3
    speed_ramp_s: float = 1.5
    #: Stride efficiency the feed-forward assumes (the toe slips and the body pitches: < 1).
    efficiency: float = 0.8
    #: Time over which the lift grows from 0 at the start of the gait (s).
    lift_ramp_s: float = 0.5
    #: Share of the body's pitch the stance legs' angle compensates (1: world frame; the swing legs always are).
    stance_pitch_comp: float = 1.0
    #: Extension added over the stance (``push sin(pi u)``): the stance legs thrust, the swing legs clear.
    stance_push_m: float = 0.0
    #: Share of the sweep the hips make in stance; the rest is a backward lean of the stance legs, so that the
    #: push along the leg propels the body (less hip torque, less pitching reaction).
    sweep_share: float = 1.0
    #: The controller takes the body's pitch low-passed over this time as the ground's slope, and levels the
    #: body and places the legs relative to it (0: relative to the horizontal).
    slope_filter_s: float = 1.0


#: The cyclic gaits (the pronk is :class:`limbwatch.sim.gaits.PronkController`).
CYCLIC_GAITS: dict[GaitKind, CyclicGaitParams] = {
    # Hip sweep in stance pitches the body and presses the swinging pair onto the ground (measured: the robot
    # bounds backward at any sweep); the bound pushes along backward-leaning legs instead.
    GaitKind.BOUND: CyclicGaitParams("bound", (0.0, 0.5, 0.0, 0.5), duty=0.5, frequency_hz=2.5, lift_m=0.05,
                                     stance_push_m=0.03, sweep_share=0.0),
    # Uphill (10 degrees) the speed loop needs the larger sweep and integral gain of the trot and walk.
    GaitKind.TROT: CyclicGaitParams("trot", (0.0, 0.5, 0.5, 0.0), duty=0.5, frequency_hz=2.5, lift_m=0.04,
                                    max_sweep_rad=0.5, speed_ki_rad_per_m=1.0),
    GaitKind.WALK: CyclicGaitParams("walk", (0.25, 0.0, 0.75, 0.5), duty=0.75, frequency_hz=1.5, lift_m=0.035,
                                    max_sweep_rad=0.45, speed_ki_rad_per_m=1.0),
}


class CyclicGaitController:
    """A clock-driven gait (see the module doc); the same interface as :class:`PronkController`."""

    def __init__(self, params: CyclicGaitParams, speed_mps: float):
        self.g = params
        self.speed_cmd_mps = float(speed_mps)
        self.running = False
        self.run_t0_s = 0.0
        self.speed_est_mps = 0.0
        self.hops = 0  # gait cycles (strides) completed
        self.hop_times_s: list[float] = []
        self.lost: Limb | None = None
        self.lean_rad = np.zeros(4)
        self._i = 0.0
        self._cycle = 0
        self._slope = None

    def set_tripedal(self, lost: Limb | None) -> None:
        """No tripedal recovery gait exists for a cyclic gait: only ``None`` is accepted."""
        if lost is not None:
            raise SimulationError(f"the {self.g.name} gait has no tripedal recovery gait (a lost limb runs "
                                  "with the controller unaware)")

    def start(self, t_s: float) -> None:
        self.running = True
        self.run_t0_s = t_s
        self._cycle = 0

    def stop(self) -> None:
        self.running = False

    def commanded_speed(self, t_s: float) -> float:
        if not self.running:
            return 0.0
        return self.speed_cmd_mps * min(1.0, (t_s - self.run_t0_s) / self.g.speed_ramp_s)

    def update(self, s: GaitInput) -> LegCommand:
        g = self.g
        ones = np.ones(4)
        if g.slope_filter_s > 0:
            if self._slope is None:
                self._slope = s.pitch_rad
            self._slope += 0.001 / (g.slope_filter_s + 0.001) * (s.pitch_rad - self._slope)
            pitch = s.pitch_rad - self._slope
        else:
            pitch = s.pitch_rad
        level = (-LEFT_SIGN * (g.roll_m_per_rad * s.roll_rad + g.roll_rate_m_s * s.roll_rate_rad_s)
                 + FRONT_SIGN * (g.pitch_m_per_rad * pitch + g.pitch_rate_m_s * s.pitch_rate_rad_s))
        level = _clip(level, -g.max_level_m, g.max_level_m)
        a = 0.001 / (g.speed_filter_s + 0.001)
        self.speed_est_mps += a * (s.forward_speed_mps - self.speed_est_mps)
        if not self.running:
            self._i = 0.0
            return LegCommand(g.stance_extension_m + level, pitch * ones, g.kp_psi_stance * ones,
                              g.kd_psi_stance * ones, g.kp_theta * ones, g.kd_theta * ones)
        t = s.t_s - self.run_t0_s
        cycles = t * g.frequency_hz
        if int(cycles) > self._cycle:
            self._cycle = int(cycles)
            self.hops += 1
            self.hop_times_s.append(s.t_s)
        v = self.commanded_speed(s.t_s)
        r0 = g.stance_extension_m
        stance_s = g.duty / g.frequency_hz
        x = v * stance_s / (2.0 * r0 * g.efficiency)
        amp = math.asin(_fclip(x, -0.9, 0.9))
        err = v - self.speed_est_mps
        # The stride never reverses: a negative sweep (stepping backward to brake) made the walk run away
        # downhill and the lost-limb trot run backward, the speed loop's sign flipping with the mechanics.
        # The integral only winds as far as the stride can follow (anti-windup).
        self._i = _fclip(self._i + g.speed_ki_rad_per_m * err * 0.001, -amp, g.max_sweep_rad - amp)
        amp = _fclip(amp + g.speed_kp_rad_s_per_m * err + self._i, 0.0, g.max_sweep_rad)
        phase = (cycles + np.asarray(g.phase_offsets)) % 1.0
        stance = phase < g.duty
        u_st = phase / g.duty  # 0..1 through the stance
        u_sw = (phase - g.duty) / (1.0 - g.duty)  # 0..1 through the swing
        sw = g.sweep_share
        lean = -(1.0 - sw) * amp
        start, end = sw * amp + lean, -sw * amp + lean
        theta_w = np.where(stance, start + (end - start) * u_st,
                           end + (start - end) * (0.5 - 0.5 * np.cos(math.pi * _clip(u_sw, 0.0, 1.0))))
        lift = g.lift_m * min(1.0, t / g.lift_ramp_s)
        push = g.stance_push_m * min(1.0, t / g.lift_ramp_s) * np.sin(math.pi * _clip(u_st, 0.0, 1.0))
        r = np.where(stance, r0 + level + push, r0 - lift * np.sin(math.pi * _clip(u_sw, 0.0, 1.0)))
        kp_psi = np.where(stance, g.kp_psi_stance, g.kp_psi_swing)
        kd_psi = np.where(stance, g.kd_psi_stance, g.kd_psi_swing)
        comp = np.where(stance, g.stance_pitch_comp, 1.0) * pitch
        return LegCommand(r, theta_w + comp, kp_psi, kd_psi, g.kp_theta * ones, g.kd_theta * ones)
