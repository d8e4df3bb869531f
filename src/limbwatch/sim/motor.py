"""DC motor model of the Minitaur's direct-drive hip motors (T-Motor U8), as pure functions.

The electrical model of each motor::

    i   = (V - k_t * omega) / R          (winding current, A; back-EMF k_t * omega)
    tau = sign(i) * T(|i|)               (N·m; T is the measured current-torque curve)

with the published Minitaur parameters (16 V, 0.186 Ohm, 0.0954 N·m/A) and the
current-torque table of PyBullet's Minitaur motor model (``pybullet_envs/bullet/motor.py``):
torque is ``k_t * i`` at low current and saturates to 3.5 N·m at 60 A.

The driver applies a PWM duty ``d`` in [-1, 1]: the terminal voltage is
``d * V_battery`` (clipped at 50 V by the driver's diodes), so a sagging battery
or a fast-turning motor (back-EMF) caps the current the controller can get.
The controller computes the duty from a torque command with the *nominal* motor
model (its own belief), while the plant uses the trial's actual battery voltage and
motor strength: the current logged is the plant's winding current.

The motor's rating is the end of its measured curve, :data:`RATED_CURRENT_A` (60 A, 3.5 N·m):
the controller's inverse model never asks for more (:func:`current_for_torque` clamps there).
A driver current limit (``MotorParams.current_limit_a``, a weak motor's: 30-50 % of the
rating) clips the winding current the plant reaches, as a current-mode driver does; without
it (the default) only the supply and the back-EMF bound the current.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _clip(x, lo, hi):
    """``np.clip`` without its overhead (the 1 kHz loop calls this often)."""
    return np.minimum(np.maximum(x, lo), hi)

#: Current-torque curve of the Minitaur motors (PyBullet's ``motor.py``): amps -> N·m.
CURRENT_TABLE_A = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0)
TORQUE_TABLE_NM = (0.0, 1.0, 1.9, 2.45, 3.0, 3.25, 3.5)
#: The motor's rating: the last point of its current-torque curve (A). A weak motor's driver limit is a share of it.
RATED_CURRENT_A = CURRENT_TABLE_A[-1]
#: The drivers clip the net voltage at 50 V.
VOLTAGE_CLIPPING_V = 50.0


@dataclass(frozen=True)
class MotorParams:
    """Electrical parameters of one hip motor and its supply."""

    battery_v: float = 16.0
    resistance_ohm: float = 0.186
    torque_constant_nm_per_a: float = 0.0954
    #: Multiplies the torque the winding current produces (motor-to-motor spread, wear).
    strength: float = 1.0
    viscous_damping_nm_s_per_rad: float = 0.0
    #: The driver's current limit (A; scalar or per motor); ``None``: no limit but the supply's (intact motors).
    current_limit_a: float | np.ndarray | None = None

    @property
    def stall_current_a(self) -> float:
        """Current at full duty and zero speed (A)."""
        return min(self.battery_v, VOLTAGE_CLIPPING_V) / self.resistance_ohm

    @property
    def no_load_speed_rad_s(self) -> float:
        """Speed at which back-EMF cancels the full supply voltage (rad/s)."""
        return self.battery_v / self.torque_constant_nm_per_a


NOMINAL_MOTOR = MotorParams()


def torque_from_current(current_a, params: MotorParams = NOMINAL_MOTOR):
    """Shaft torque (N·m) from the winding current, through the saturating current-torque curve."""
    current_a = np.asarray(current_a, dtype=float)
    mag = np.interp(np.abs(current_a), CURRENT_TABLE_A, TORQUE_TABLE_NM)
    return params.strength * np.sign(current_a) * mag


def current_for_torque(torque_nm, params: MotorParams = NOMINAL_MOTOR):
    """Inverse of the current-torque curve (A); torques beyond the curve map to its last current."""
    torque_nm = np.asarray(torque_nm, dtype=float) / params.strength
    mag = np.interp(np.abs(torque_nm), TORQUE_TABLE_NM, CURRENT_TABLE_A)
    return np.sign(torque_nm) * mag


def winding_current(duty, omega_rad_s, params: MotorParams = NOMINAL_MOTOR):
    """Winding current (A) at PWM duty ``duty`` in [-1, 1] and shaft speed ``omega``."""
    duty = _clip(np.asarray(duty, dtype=float), -1.0, 1.0)
    v_net = duty * params.battery_v - (params.torque_constant_nm_per_a
                                       + params.viscous_damping_nm_s_per_rad) * np.asarray(omega_rad_s)
    v_net = _clip(v_net, -VOLTAGE_CLIPPING_V, VOLTAGE_CLIPPING_V)
    i = v_net / params.resistance_ohm
    if params.current_limit_a is not None:
        i = _clip(i, -params.current_limit_a, params.current_limit_a)
    return i


def duty_for_torque(torque_nm, omega_rad_s, params: MotorParams = NOMINAL_MOTOR):
    """The PWM duty that would produce ``torque_nm`` at speed ``omega`` (back-EMF compensated), clipped."""
    i_des = current_for_torque(torque_nm, params)
    v = i_des * params.resistance_ohm + params.torque_constant_nm_per_a * np.asarray(omega_rad_s)
    return _clip(v / params.battery_v, -1.0, 1.0)


def motor_step(duty, omega_rad_s, params: MotorParams = NOMINAL_MOTOR):
    """``(current_A, torque_Nm)`` of the motor at duty ``duty`` and speed ``omega``."""
    i = winding_current(duty, omega_rad_s, params)
    return i, torque_from_current(i, params)
