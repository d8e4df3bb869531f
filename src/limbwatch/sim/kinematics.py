"""Five-bar leg kinematics of the Minitaur, as pure functions.

Each Minitaur leg is a symmetric five-bar linkage: two upper links driven by the
two coaxial hip motors (alpha and beta) and two passive lower links joined at the
toe. Measure both motor angles about the same axis: ``phi_a = theta - psi`` and
``phi_b = theta + psi``. Then the *mean* of the two angles is the leg angle
``theta`` (the direction hip->toe, 0 = straight down, positive = toe forward) and
their *half-difference* ``psi`` (the angle between either upper link and the leg
axis) sets the extension::

    r(psi) = l1 * cos(psi) + sqrt(l2**2 - l1**2 * sin(psi)**2)

In PyBullet the two motors of a leg turn about mirrored axes. The SDK-style
motor angles ``q`` (the URDF joint angle times the Minitaur direction sign) are
related to the leg coordinates by ``q_a = pi - psi - s*theta`` and
``q_b = pi - psi + s*theta``, with the side sign ``s`` = -1 for the left legs and
+1 for the right legs; both motors at pi/2 is the leg straight down at
``r = sqrt(l2**2 - l1**2)``.

Geometry: the real robot's upper link is 0.1 m and lower 0.2 m. The URDF
``minitaur_v1.urdf`` puts the knee 0.115 m from the hip axis and the toe
(the knee-closing point) 0.2 m from the knee, so the simulator uses
``l1 = 0.115`` and ``l2 = 0.2`` (extension range 0.085-0.315 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _clip(x, lo, hi):
    """``np.clip`` without its overhead (the 1 kHz loop calls this often)."""
    return np.minimum(np.maximum(x, lo), hi)

#: Upper link length of ``minitaur_v1.urdf``: hip axis to knee, metres.
URDF_UPPER_LINK_M = 0.115
#: Lower link length of ``minitaur_v1.urdf``: knee to toe, metres.
URDF_LOWER_LINK_M = 0.2
#: The real Minitaur's upper link (for reference; the URDF's value is used).
REAL_UPPER_LINK_M = 0.1


@dataclass(frozen=True)
class LegGeometry:
    """The lengths of the five-bar's links."""

    upper_link_m: float = URDF_UPPER_LINK_M
    lower_link_m: float = URDF_LOWER_LINK_M

    @property
    def min_extension_m(self) -> float:
        return self.lower_link_m - self.upper_link_m

    @property
    def max_extension_m(self) -> float:
        return self.lower_link_m + self.upper_link_m


DEFAULT_GEOMETRY = LegGeometry()


def extension_from_spread(psi_rad, geometry: LegGeometry = DEFAULT_GEOMETRY):
    """Leg extension (hip axis to toe, m) from the half-difference ``psi`` of the motor angles."""
    l1, l2 = geometry.upper_link_m, geometry.lower_link_m
    s = np.sin(psi_rad)
    return l1 * np.cos(psi_rad) + np.sqrt(np.maximum(l2 * l2 - l1 * l1 * s * s, 0.0))


def extension_derivative(psi_rad, geometry: LegGeometry = DEFAULT_GEOMETRY):
    """``dr/dpsi`` (m/rad), negative where the leg is not fully stretched."""
    l1, l2 = geometry.upper_link_m, geometry.lower_link_m
    s = np.sin(psi_rad)
    c = np.cos(psi_rad)
    root = np.sqrt(np.maximum(l2 * l2 - l1 * l1 * s * s, 1e-12))
    return -l1 * s - l1 * l1 * s * c / root


def spread_from_extension(r_m, geometry: LegGeometry = DEFAULT_GEOMETRY):
    """Inverse of :func:`extension_from_spread` on ``psi`` in [0, pi] (law of cosines)."""
    l1, l2 = geometry.upper_link_m, geometry.lower_link_m
    r = _clip(r_m, geometry.min_extension_m + 1e-9, geometry.max_extension_m - 1e-9)
    cos_psi = (l1 * l1 + r * r - l2 * l2) / (2.0 * l1 * r)
    return np.arccos(_clip(cos_psi, -1.0, 1.0))


def leg_from_motor_angles(q_a, q_b, side_sign):
    """Leg angle ``theta`` and spread ``psi`` (rad) from SDK motor angles ``q_a``, ``q_b``."""
    q_a = np.asarray(q_a, dtype=float)
    q_b = np.asarray(q_b, dtype=float)
    psi = np.pi - 0.5 * (q_a + q_b)
    theta = side_sign * 0.5 * (q_b - q_a)
    return theta, psi


def motor_angles_from_leg(theta_rad, psi_rad, side_sign):
    """SDK motor angles ``(q_a, q_b)`` from the leg angle and the spread."""
    q_a = np.pi - psi_rad - side_sign * theta_rad
    q_b = np.pi - psi_rad + side_sign * theta_rad
    return q_a, q_b


def leg_state(q_a, q_b, dq_a, dq_b, side_sign, geometry: LegGeometry = DEFAULT_GEOMETRY):
    """``(r, theta, dr, dtheta)``: extension (m), leg angle (rad) and their rates."""
    theta, psi = leg_from_motor_angles(q_a, q_b, side_sign)
    r = extension_from_spread(psi, geometry)
    dpsi = -0.5 * (np.asarray(dq_a) + np.asarray(dq_b))
    dtheta = side_sign * 0.5 * (np.asarray(dq_b) - np.asarray(dq_a))
    dr = extension_derivative(psi, geometry) * dpsi
    return r, theta, dr, dtheta


def motor_torques_from_leg_forces(force_r_n, torque_theta_nm, psi_rad, side_sign,
                                  geometry: LegGeometry = DEFAULT_GEOMETRY, torque_psi_nm=0.0):
    """Motor torques ``(tau_a, tau_b)`` (N·m, SDK sense) that produce a radial force and a hip torque.

    The Jacobian transpose of ``(r, theta)`` with respect to ``(q_a, q_b)``:
    ``tau = J^T [F_r, tau_theta]``. ``torque_psi_nm`` adds a torque on the spread
    angle directly (it still acts where the leg is stretched straight and the
    radial Jacobian vanishes).
    """
    drdpsi = extension_derivative(psi_rad, geometry)
    radial = -0.5 * (drdpsi * force_r_n + torque_psi_nm)
    angular = 0.5 * side_sign * torque_theta_nm
    return radial - angular, radial + angular


def toe_position(r_m, theta_rad):
    """Toe position ``(x forward, z up)`` relative to the hip axis, in the body frame (m)."""
    return r_m * np.sin(theta_rad), -r_m * np.cos(theta_rad)
