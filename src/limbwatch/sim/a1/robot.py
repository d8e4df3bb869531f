"""PyBullet's Unitree A1 (``pybullet_data/a1/a1.urdf``): 12 joints under torque control, and its faults.

Legs in Unitree order FR, FL, RR, RL; each with the joints hip (abduction),
thigh (hip flexion) and calf (knee), named ``<leg>_hip_joint``,
``<leg>_upper_joint``, ``<leg>_lower_joint`` in the URDF. limbwatch's limbs:
FR -> RF, FL -> LF, RR -> RB, RL -> LB.

Faults change the plant, never the logging:

* ``lost``: the leg below the hip (thigh, calf and foot links) is gone: those links
  get a negligible mass and no collision; the thigh and calf motors turn unloaded.
* ``lower``: the lower leg (calf and foot) is gone; the thigh link stays.

  A gone link's joint loses its URDF limit too: a URDF joint limit is the stop of the child
  link against its parent (the calf against the thigh at -0.916 rad), and with the child gone
  nothing stops the motor's output. Kept, the limit pinned an unloaded stump at the stop with
  its motor at 33.5 N·m whenever the gait asked it to reach for the ground (docs/simulator.md).
* ``locked``: one joint seized at its angle of the moment (a jammed gearbox): a
  stiff position constraint holds it whatever its motor does.
* ``weak``: one motor's current (torque) limit at 30-50 % (the motor model's job,
  :mod:`limbwatch.sim.a1.motor`; nothing changes here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbwatch.limbs import FaultKind, Limb


URDF = "a1/a1.urdf"
#: Unitree's leg order and the limb each is.
LEGS: tuple[str, ...] = ("FR", "FL", "RR", "RL")
LEG_LIMB: dict[str, Limb] = {"FR": Limb.RF, "FL": Limb.LF, "RR": Limb.RB, "RL": Limb.LB}
LIMB_LEG: dict[Limb, str] = {v: k for k, v in LEG_LIMB.items()}
JOINTS: tuple[str, ...] = ("hip", "thigh", "calf")
_URDF_JOINT = {"hip": "hip_joint", "thigh": "upper_joint", "calf": "lower_joint"}
#: Joint limits of the URDF (rad), per joint kind.
JOINT_LIMITS_RAD = {"hip": (-0.802, 0.802), "thigh": (-1.047, 4.189), "calf": (-2.697, -0.916)}
#: What stays of a lost link: the joint's rotor and gearbox turn on, with their reflected
#: inertia (J_rotor * G^2; an assumption of ~2e-3 kg m^2, the order of Unitree-class actuators'
#: armature in public simulators). Without it a 1 kHz PD servo on a massless link is unstable.
LOST_LINK_MASS_KG = 0.02
LOST_LINK_INERTIA = (2e-3, 2e-3, 2e-3)
#: A seized joint's holding torque (N·m): far above any motor's.
LOCK_FORCE_NM = 500.0
#: A gone link's joint limit (rad): wide enough never to be reached, i.e. none.
FREE_JOINT_LIMIT_RAD = 1e3


@dataclass(frozen=True)
class A1Physics:
    dt_s: float = 0.001
    solver_iterations: int = 30
    gravity_mps2: float = 9.81


@dataclass(frozen=True)
class BodyState:
    position_m: np.ndarray
    up_z: float  # body z axis' world z component (1 upright)
    forward_velocity_mps: float  # along the body's heading
    yaw_rad: float
    roll_rad: float
    pitch_rad: float


class A1Robot:
    """One A1 in a PyBullet client: joint state, torques, body state, faults."""

    def __init__(self, p, cid: int, *, friction: float, stand_q: np.ndarray, payload_kg: float = 0.0,
                 start_yaw_rad: float = 0.0, physics: A1Physics = A1Physics()):
        import pybullet_data

        self.p, self.cid = p, cid
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        p.setGravity(0, 0, -physics.gravity_mps2, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=physics.dt_s, numSolverIterations=physics.solver_iterations,
                                    physicsClientId=cid)
        self.plane = p.loadURDF("plane.urdf", physicsClientId=cid)
        p.changeDynamics(self.plane, -1, lateralFriction=friction, physicsClientId=cid)
        orn = p.getQuaternionFromEuler((0.0, 0.0, start_yaw_rad))
        self.body = p.loadURDF(URDF, (0.0, 0.0, 0.32), orn, useFixedBase=False, physicsClientId=cid)
        names = {p.getJointInfo(self.body, j, physicsClientId=cid)[1].decode(): j
                 for j in range(p.getNumJoints(self.body, physicsClientId=cid))}
        self.joint_ids = [names[f"{leg}_{_URDF_JOINT[j]}"] for leg in LEGS for j in JOINTS]
        self.toe_ids = [names[f"{leg}_toe_fixed"] for leg in LEGS]
        for j in range(p.getNumJoints(self.body, physicsClientId=cid)):
            p.changeDynamics(self.body, j, lateralFriction=friction, physicsClientId=cid)
        if payload_kg:
            m = p.getDynamicsInfo(self.body, -1, physicsClientId=cid)[0]
            p.changeDynamics(self.body, -1, mass=m + payload_kg, physicsClientId=cid)
        for jid, q in zip(self.joint_ids, stand_q, strict=True):
            p.resetJointState(self.body, jid, float(q), 0.0, physicsClientId=cid)
        # Free the joints of PyBullet's default velocity motors: torques only.
        p.setJointMotorControlArray(self.body, self.joint_ids, p.VELOCITY_CONTROL,
                                    forces=[0.0] * 12, physicsClientId=cid)
        self.faults: dict[Limb, FaultKind] = {}
        self.locked: dict[int, float] = {}  # joint index (0-11) -> held angle

    # --- state ---------------------------------------------------------------------------
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        st = self.p.getJointStates(self.body, self.joint_ids, physicsClientId=self.cid)
        return np.array([s[0] for s in st]), np.array([s[1] for s in st])

    def body_state(self) -> BodyState:
        p, cid = self.p, self.cid
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        lin, _ = p.getBaseVelocity(self.body, physicsClientId=cid)
        m = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        roll, pitch, yaw = p.getEulerFromQuaternion(orn)
        heading = np.array([np.cos(yaw), np.sin(yaw)])
        return BodyState(np.array(pos), float(m[2, 2]), float(np.dot(heading, lin[:2])), float(yaw),
                         float(roll), float(pitch))

    def toe_contacts(self) -> np.ndarray:
        """Per leg (Unitree order): is the foot on the ground."""
        out = np.zeros(4, dtype=bool)
        for k, toe in enumerate(self.toe_ids):
            out[k] = bool(self.p.getContactPoints(self.body, self.plane, linkIndexA=toe, physicsClientId=self.cid))
        return out

    # --- actuation -------------------------------------------------------------------------
    def apply_torques(self, tau: np.ndarray) -> None:
        free = [k for k in range(12) if k not in self.locked]
        self.p.setJointMotorControlArray(self.body, [self.joint_ids[k] for k in free], self.p.TORQUE_CONTROL,
                                         forces=[float(tau[k]) for k in free], physicsClientId=self.cid)

    def step(self) -> None:
        self.p.stepSimulation(physicsClientId=self.cid)

    # --- faults ----------------------------------------------------------------------------
    def _remove_links(self, links: list[int]) -> None:
        p, cid = self.p, self.cid
        for link in links:
            p.changeDynamics(self.body, link, mass=LOST_LINK_MASS_KG, localInertiaDiagonal=LOST_LINK_INERTIA,
                             physicsClientId=cid)
            p.setCollisionFilterGroupMask(self.body, link, 0, 0, physicsClientId=cid)
            if p.getJointInfo(self.body, link, physicsClientId=cid)[2] == p.JOINT_REVOLUTE:
                # the stop was the child link's against its parent: gone with it
                p.changeDynamics(self.body, link, jointLowerLimit=-FREE_JOINT_LIMIT_RAD,
                                 jointUpperLimit=FREE_JOINT_LIMIT_RAD, physicsClientId=cid)

    def apply_fault(self, limb: Limb, kind: FaultKind, joint: str | None = None) -> None:
        """Break ``limb`` now. ``joint`` (hip, thigh or calf) for ``locked`` and ``weak``."""
        leg = LEGS.index(LIMB_LEG[limb])
        hip, thigh, calf = (self.joint_ids[3 * leg + k] for k in range(3))
        toe = self.toe_ids[leg]
        if kind is FaultKind.LOST:
            self._remove_links([thigh, calf, toe])
        elif kind is FaultKind.LOWER:
            self._remove_links([calf, toe])
        elif kind is FaultKind.LOCKED:
            k = 3 * leg + JOINTS.index(joint or "thigh")
            q, _ = self.joint_state()
            self.locked[k] = float(q[k])
            self.p.setJointMotorControl2(self.body, self.joint_ids[k], self.p.POSITION_CONTROL,
                                         targetPosition=float(q[k]), targetVelocity=0.0, positionGain=1.0,
                                         velocityGain=1.0, force=LOCK_FORCE_NM, physicsClientId=self.cid)
        self.faults[limb] = kind
