"""The Unitree A1's joint actuator (the "A1 motor": PMSM, planetary gear 9.1:1) as a DC-motor model.

Pure functions. Per joint, on the output (joint) side::

    i_cmd = clip(tau_cmd / (k_t * G), +-i_max)         driver: torque -> current command, current limit
    v     = clip(i_cmd * R + k_e * G * omega, +-V_bat)  the voltage the driver needs (back-EMF), saturated
    i     = (v - k_e * G * omega) / R                   winding current actually reached (logged)
    tau   = strength * k_t * G * i                      shaft torque applied (logged as effort)

Constants and where they come from:

* Gear ratio ``G = 9.1``: Unitree's actuator SDK (``unitree_actuator_sdk``,
  ``queryGearRatio(MotorType::A1)`` returns 9.1).
* Torque limit 33.5 N·m and no-load speed 21 rad/s at the joint: Isaac Lab's
  ``UNITREE_A1_CFG`` (``isaaclab_assets/robots/unitree.py``: ``DCMotorCfg(effort_limit=33.5,
  saturation_effort=33.5, velocity_limit=21.0)``, "specifications taken from
  trossenrobotics.com/a1-quadruped"); 33.5 N·m is also ``A1_torque_limit`` in the
  public A1 controllers.
* Battery 21.6 V nominal: the A1's 6S Li-ion pack (25.2 V charge limit, 4200 mAh, 90.72 Wh).
* Derived, so that the model's torque-speed line is Isaac Lab's (33.5 N·m at stall,
  0 at 21 rad/s): ``k_e = k_t = V_bat / (G * 21 rad/s)`` (SI: the back-EMF constant
  equals the torque constant) = 0.113 V·s/rad on the rotor side, so
  ``k_t * G = 1.029 N·m/A`` at the joint; stall current ``i_stall = 33.5 / 1.029 = 32.6 A``
  and ``R = V_bat / i_stall = 0.663 Ohm``. The driver's current limit is the stall
  current (33.5 N·m), which a *weak* motor (fault kind ``weak``) has at 30-50 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GEAR_RATIO = 9.1
TORQUE_LIMIT_NM = 33.5
NO_LOAD_SPEED_RAD_S = 21.0
BATTERY_V = 21.6


@dataclass(frozen=True)
class A1MotorParams:
    """Electrical constants of one A1 joint actuator (joint side)."""

    battery_v: float = BATTERY_V
    gear_ratio: float = GEAR_RATIO
    torque_limit_nm: float = TORQUE_LIMIT_NM
    no_load_speed_rad_s: float = NO_LOAD_SPEED_RAD_S

    @property
    def torque_constant_nm_per_a(self) -> float:
        """Rotor-side torque constant k_t (= back-EMF constant k_e in SI units)."""
        return self.battery_v / (self.gear_ratio * self.no_load_speed_rad_s)

    @property
    def joint_torque_per_amp(self) -> float:
        """k_t * G: joint torque per amp of winding current (N·m/A)."""
        return self.torque_constant_nm_per_a * self.gear_ratio

    @property
    def current_limit_a(self) -> float:
        return self.torque_limit_nm / self.joint_torque_per_amp

    @property
    def resistance_ohm(self) -> float:
        return self.battery_v / self.current_limit_a


A1_MOTOR = A1MotorParams()


def driver_limit_a(current_limit_scale=1.0, params: A1MotorParams = A1_MOTOR) -> np.ndarray:
    """The driver's current limit (A) per joint: the stall current times ``current_limit_scale``."""
    return params.current_limit_a * np.asarray(current_limit_scale, dtype=float)


def driver_clips(tau_cmd_nm, current_limit_scale=1.0, params: A1MotorParams = A1_MOTOR) -> np.ndarray:
    """Where the driver clips the current command of :func:`motor_step` at its limit (the torque asks more)."""
    return np.abs(np.asarray(tau_cmd_nm, dtype=float)) / params.joint_torque_per_amp \
        > driver_limit_a(current_limit_scale, params)


def motor_step(tau_cmd_nm, omega_rad_s, *, battery_v=BATTERY_V, current_limit_scale=1.0, strength=1.0,
               params: A1MotorParams = A1_MOTOR):
    """``(current_A, torque_Nm)`` per joint for commanded torques at joint speeds ``omega``.

    ``current_limit_scale`` (per joint) scales the driver's current limit (a weak
    motor: 0.3-0.5); ``strength`` (per joint) the torque per amp (motor-to-motor spread).
    """
    tau_cmd = np.asarray(tau_cmd_nm, dtype=float)
    omega = np.asarray(omega_rad_s, dtype=float)
    kg = params.joint_torque_per_amp
    r = params.resistance_ohm
    i_max = driver_limit_a(current_limit_scale, params)
    i_cmd = np.minimum(np.maximum(tau_cmd / kg, -i_max), i_max)
    emf = kg * omega  # k_e * G * omega (k_e = k_t in SI)
    v = np.minimum(np.maximum(i_cmd * r + emf, -battery_v), battery_v)
    i = (v - emf) / r
    i = np.minimum(np.maximum(i, -i_max), i_max)
    return i, np.asarray(strength, dtype=float) * kg * i
