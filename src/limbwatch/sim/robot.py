"""The Minitaur in PyBullet: the URDF with its five-bar legs closed, eight torque-driven hip motors.

One :class:`MinitaurRobot` lives in one PyBullet client (DIRECT mode, one per
trial). It only knows physics: it reads the motors and the body, applies motor
torques, and can lose a leg. Control and the motor model live in
:mod:`limbwatch.sim.gaits` and :mod:`limbwatch.sim.motor`.
"""

from __future__ import annotations

import atexit
import functools
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limbwatch.errors import SimulationError
from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.sim import kinematics as kin

URDF_PATH = "quadruped/minitaur_v1.urdf"
#: Radius of the rubber toe added at the end of each leg (m).
TOE_RADIUS_M = 0.01
#: The lower links' inertia as PyBullet computes it from the original URDF's boxes (kept as-is).
LOWER_LINK_INERTIA = (1.7e-4, 1.7e-4, 1e-7)

#: PyBullet's names for the legs, by limb (the Minitaur SDK order).
LEG_NAMES: dict[Limb, str] = {
    Limb.LF: "front_left",
    Limb.LB: "back_left",
    Limb.RF: "front_right",
    Limb.RB: "back_right",
}
#: Minitaur motor direction per leg: URDF joint angle = direction * SDK angle.
LEG_DIRECTION: dict[Limb, float] = {Limb.LF: -1.0, Limb.LB: -1.0, Limb.RF: 1.0, Limb.RB: 1.0}
#: Side sign in the leg kinematics (see :mod:`limbwatch.sim.kinematics`): left -1, right +1.
SIDE_SIGN = np.array([LEG_DIRECTION[limb] for limb in ARRAY_ORDER])
#: Where the two lower links of a leg meet (the toe), in each lower link's centre-of-mass frame.
#: ``pybullet_envs`` uses z = 0.2 with ``minitaur.urdf``; ``minitaur_v1.urdf`` puts the
#: lower link's centre of mass at z = 0.1, so the same point is z = 0.1 here.
TOE_POINT_ON_R_LINK = (0.0, 0.005, 0.1)
TOE_POINT_ON_L_LINK = (0.0, 0.01, 0.1)
#: Fore-aft position of the hip axes (m, body frame) and their lateral position.
HIP_X_M = {Limb.LF: 0.21, Limb.RF: 0.21, Limb.LB: -0.21, Limb.RB: -0.21}
HIP_Y_M = {Limb.LF: 0.13, Limb.LB: 0.13, Limb.RF: -0.13, Limb.RB: -0.13}
#: The mass and inertia left on a lost leg's links (PyBullet treats mass 0 as static).
LOST_LINK_MASS_KG = 1e-4
LOST_LINK_INERTIA = (1e-8, 1e-8, 1e-8)
#: The holding torque of a seized motor's jam (N·m): far beyond the motor's 3.5 N·m, so the shaft does not move.
LOCK_FORCE_NM = 500.0


@dataclass(frozen=True)
class PhysicsConfig:
    """How PyBullet integrates the robot.

    ``dt_s`` is both the physics step and the control period (1 kHz, as on the
    robot). ``solver_iterations`` bounds the constraint solver's work per step
    (knee closures and contacts); fewer is faster and lets the knee joints
    and feet drift a little more (see docs/simulator.md).
    """

    dt_s: float = 0.001
    solver_iterations: int = 30
    gravity_mps2: float = 9.81
    contact_erp: float = 0.2


@dataclass(frozen=True)
class Terrain:
    """The ground: a plane (the default), or a height field with a slope and a rough surface.

    ``slope_deg`` tilts the ground about the world's y axis, positive = uphill
    along +x (the robot's heading, up to its start yaw); ``roughness_m`` is the
    half-range of uniform random heights on a ``cell_m`` grid (a bumpy field, a
    PyBullet ``GEOM_HEIGHTFIELD``), drawn from ``seed``. Either nonzero, or
    ``heightfield``, gives a height field ``length_m`` by ``width_m`` starting
    ``behind_m`` behind the robot.
    """

    slope_deg: float = 0.0
    roughness_m: float = 0.0
    heightfield: bool = False
    cell_m: float = 0.1
    length_m: float = 24.0
    width_m: float = 8.0
    behind_m: float = 4.0
    seed: int = 0

    @property
    def is_plane(self) -> bool:
        return not self.heightfield and self.slope_deg == 0.0 and self.roughness_m == 0.0

    def heights(self) -> np.ndarray:
        """The height field's heights (rows along y, columns along x), m, before the slope."""
        nx = int(round(self.length_m / self.cell_m)) + 1
        ny = int(round(self.width_m / self.cell_m)) + 1
        rng = np.random.default_rng([self.seed, 7])
        h = rng.uniform(-self.roughness_m, self.roughness_m, (ny, nx)) if self.roughness_m else np.zeros((ny, nx))
        return h


def _load_terrain(p, cid: int, terrain: Terrain) -> tuple[int, float]:
    """The ground body and the ground's height under the robot's start (at the origin)."""
    if terrain.is_plane:
        return p.loadURDF("plane.urdf", physicsClientId=cid), 0.0
    h = terrain.heights()
    ny, nx = h.shape
    shape = p.createCollisionShape(p.GEOM_HEIGHTFIELD, meshScale=[terrain.cell_m, terrain.cell_m, 1.0],
                                   heightfieldData=h.ravel(order="C").tolist(), numHeightfieldRows=nx,
                                   numHeightfieldColumns=ny, physicsClientId=cid)
    # PyBullet centres the field on its base: in x and y, and at mid-height in z. The robot starts at
    # the origin, ``behind_m`` from the field's back edge.
    mid_z = 0.5 * (float(h.max()) + float(h.min()))
    cx = 0.5 * terrain.length_m - terrain.behind_m
    a = math.radians(terrain.slope_deg)
    # Rotating by -a about y lifts +x: the ground rises along the heading for a positive slope.
    orn = p.getQuaternionFromEuler((0.0, -a, 0.0))
    body = p.createMultiBody(0, shape, basePosition=(cx * math.cos(a), 0.0, cx * math.sin(a)),
                             baseOrientation=orn, physicsClientId=cid)
    # The ground's height at the origin: the field's local height there (nearest node), rotated.
    local = float(h[ny // 2, int(round(terrain.behind_m / terrain.cell_m))]) - mid_z
    return body, local * math.cos(a)


@dataclass(frozen=True)
class BodyState:
    """The body's pose and velocity, world frame (the ideal estimate; sensors add noise later)."""

    position_m: np.ndarray  # (3,)
    roll_rad: float
    pitch_rad: float  # rotation about +y: positive = nose down
    yaw_rad: float
    velocity_mps: np.ndarray  # (3,) world
    angular_velocity_rad_s: np.ndarray  # (3,) body frame (what a gyro reads)
    up_z: float  # z component of the body's up axis: 1 upright, < 0 upside down
    forward_velocity_mps: float  # velocity along the body's heading, horizontal


class MinitaurRobot:
    """The robot in one PyBullet client."""

    def __init__(self, client_id: int, *, friction: float = 1.0, payload_kg: float = 0.0,
                 stand_extension_m: float = 0.18, start_leg_angles_rad=(0.0, 0.0, 0.0, 0.0),
                 start_yaw_rad: float = 0.0, physics: PhysicsConfig = PhysicsConfig(),
                 terrain: Terrain = Terrain(), body_mass_scale: float = 1.0):
        import pybullet as p
        import pybullet_data

        self.p = p
        self.cid = client_id
        self.physics = physics
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client_id)
        p.setGravity(0, 0, -physics.gravity_mps2, physicsClientId=client_id)
        p.setPhysicsEngineParameter(fixedTimeStep=physics.dt_s, numSolverIterations=physics.solver_iterations,
                                    numSubSteps=0, erp=physics.contact_erp, contactERP=physics.contact_erp,
                                    frictionERP=physics.contact_erp, deterministicOverlappingPairs=1,
                                    physicsClientId=client_id)
        self.plane, ground_z = _load_terrain(p, client_id, terrain)
        p.changeDynamics(self.plane, -1, lateralFriction=friction, physicsClientId=client_id)
        r0 = float(stand_extension_m)
        height = r0 * math.cos(max(abs(a) for a in start_leg_angles_rad)) + 0.004
        if terrain.is_plane:
            orn = p.getQuaternionFromEuler((0.0, 0.0, start_yaw_rad))
        else:
            # Start parallel to the slope, above its roughest point under the feet.
            slope = math.radians(terrain.slope_deg)
            height = ground_z + height / math.cos(slope) + terrain.roughness_m
            orn = p.getQuaternionFromEuler((0.0, -slope, start_yaw_rad))
        try:
            self.body = p.loadURDF(str(patched_urdf_path()), (0.0, 0.0, height), orn, physicsClientId=client_id)
        except Exception as exc:  # pybullet raises a bare error
            raise SimulationError(f"cannot load {URDF_PATH} from pybullet_data: {exc}") from exc
        n = p.getNumJoints(self.body, physicsClientId=client_id)
        self.joint_by_name = {}
        self.link_by_name = {}
        for j in range(n):
            info = p.getJointInfo(self.body, j, physicsClientId=client_id)
            self.joint_by_name[info[1].decode()] = j
            self.link_by_name[info[12].decode()] = j
        self.motor_ids: list[int] = []
        self.knee_ids: dict[Limb, tuple[int, int]] = {}
        self.leg_link_ids: dict[Limb, tuple[int, ...]] = {}
        for limb in ARRAY_ORDER:
            pos = LEG_NAMES[limb]
            self.motor_ids += [self.joint_by_name[f"motor_{pos}L_joint"], self.joint_by_name[f"motor_{pos}R_joint"]]
            self.knee_ids[limb] = (self.joint_by_name[f"knee_{pos}L_link"], self.joint_by_name[f"knee_{pos}R_link"])
            self.leg_link_ids[limb] = tuple(self.link_by_name[f"{part}_leg_{pos}{side}_link"]
                                            for part in ("upper", "lower") for side in ("L", "R"))
        for limb in ARRAY_ORDER:
            for link in self.leg_link_ids[limb][2:]:
                p.changeDynamics(self.body, link, localInertiaDiagonal=LOWER_LINK_INERTIA, physicsClientId=client_id)
        self.direction = np.repeat(SIDE_SIGN, 2)  # per motor, ARRAY_ORDER legs, (alpha, beta)
        # Disable the default velocity motors: the motors are torque-driven, the knees passive.
        all_ids = self.motor_ids + [k for pair in self.knee_ids.values() for k in pair]
        p.setJointMotorControlArray(self.body, all_ids, p.VELOCITY_CONTROL, forces=[0.0] * len(all_ids),
                                    physicsClientId=client_id)
        if payload_kg or body_mass_scale != 1.0:
            base_mass = p.getDynamicsInfo(self.body, -1, physicsClientId=client_id)[0]
            p.changeDynamics(self.body, -1, mass=base_mass * float(body_mass_scale) + float(payload_kg),
                             physicsClientId=client_id)
        self.constraints: dict[Limb, int | None] = {}
        for j, limb in enumerate(ARRAY_ORDER):
            self._reset_leg(limb, r0, float(start_leg_angles_rad[j]))
        self.lost: set[Limb] = set()
        #: Seized motors: index in the (8,) motor arrays (legs in array order, alpha, beta) -> the held joint angle.
        self.locked: dict[int, float] = {}
        self._link_leg = {link: j for j, limb in enumerate(ARRAY_ORDER) for link in self.leg_link_ids[limb][2:]}

    # -- set-up -------------------------------------------------------------------------------
    def _reset_leg(self, limb: Limb, r_m: float, theta_rad: float) -> None:
        p, cid = self.p, self.cid
        j = ARRAY_ORDER.index(limb)
        s = SIDE_SIGN[j]
        psi = float(kin.spread_from_extension(r_m))
        q_a, q_b = kin.motor_angles_from_leg(theta_rad, psi, s)
        knee = knee_angle_for_spread(psi)
        d = LEG_DIRECTION[limb]
        ka, kb = self.knee_ids[limb]
        p.resetJointState(self.body, self.motor_ids[2 * j], d * q_a, physicsClientId=cid)
        p.resetJointState(self.body, self.motor_ids[2 * j + 1], d * q_b, physicsClientId=cid)
        p.resetJointState(self.body, ka, d * knee, physicsClientId=cid)
        p.resetJointState(self.body, kb, d * knee, physicsClientId=cid)
        self.constraints[limb] = p.createConstraint(
            self.body, kb, self.body, ka, p.JOINT_POINT2POINT, (0, 0, 0),
            TOE_POINT_ON_R_LINK, TOE_POINT_ON_L_LINK, physicsClientId=cid)

    # -- sensing ------------------------------------------------------------------------------
    def motor_state(self) -> tuple[np.ndarray, np.ndarray]:
        """SDK-sense motor angles and speeds ``(q, dq)``, shape (8,): legs in array order, (alpha, beta)."""
        states = self.p.getJointStates(self.body, self.motor_ids, physicsClientId=self.cid)
        q = np.fromiter((s[0] for s in states), float, 8) * self.direction
        dq = np.fromiter((s[1] for s in states), float, 8) * self.direction
        return q, dq

    def toe_contacts(self) -> np.ndarray:
        """(4,) bool: which legs touch the ground (a lower link in contact with the plane)."""
        out = np.zeros(4, dtype=bool)
        for c in self.p.getContactPoints(self.body, self.plane, physicsClientId=self.cid):
            j = self._link_leg.get(c[3])
            if j is not None:
                out[j] = True
        return out

    def body_state(self) -> BodyState:
        p, cid = self.p, self.cid
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        vel, ang = p.getBaseVelocity(self.body, physicsClientId=cid)
        roll, pitch, yaw = p.getEulerFromQuaternion(orn)
        m = p.getMatrixFromQuaternion(orn)
        heading = (m[0], m[3])  # body x axis in the world, horizontal part
        norm = math.hypot(*heading) or 1.0
        fwd = (vel[0] * heading[0] + vel[1] * heading[1]) / norm
        rot = np.array(m).reshape(3, 3)
        return BodyState(np.array(pos), roll, pitch, yaw, np.array(vel), rot.T @ np.array(ang), m[8], fwd)

    # -- actuation ----------------------------------------------------------------------------
    def apply_motor_torques(self, torque_nm: np.ndarray) -> None:
        """Apply SDK-sense torques (8,) to the motors for the next step (a seized motor's shaft is held by its
        jam, :meth:`lock_motor`, whatever its winding's torque: the jam takes it)."""
        forces = (np.asarray(torque_nm) * self.direction).tolist()
        if not self.locked:
            self.p.setJointMotorControlArray(self.body, self.motor_ids, self.p.TORQUE_CONTROL, forces=forces,
                                             physicsClientId=self.cid)
            return
        free = [k for k in range(8) if k not in self.locked]
        self.p.setJointMotorControlArray(self.body, [self.motor_ids[k] for k in free], self.p.TORQUE_CONTROL,
                                         forces=[forces[k] for k in free], physicsClientId=self.cid)

    def lock_motor(self, k: int) -> float:
        """Seize motor ``k`` (index in the (8,) motor arrays) at its angle of the moment, as a jammed bearing
        or gearbox does: a position constraint of :data:`LOCK_FORCE_NM` holds the shaft (the A1's
        ``locked`` fault, the same way). Returns the held angle (SDK sense, rad)."""
        if k in self.locked:
            return self.locked[k] * float(self.direction[k])
        p, cid = self.p, self.cid
        joint = self.motor_ids[k]
        angle = float(p.getJointState(self.body, joint, physicsClientId=cid)[0])
        self.locked[k] = angle
        p.setJointMotorControl2(self.body, joint, p.POSITION_CONTROL, targetPosition=angle, targetVelocity=0.0,
                                positionGain=1.0, velocityGain=1.0, force=LOCK_FORCE_NM, physicsClientId=cid)
        return angle * float(self.direction[k])

    def step(self) -> None:
        self.p.stepSimulation(physicsClientId=self.cid)

    # -- damage -------------------------------------------------------------------------------
    def lose_leg(self, limb: Limb) -> None:
        """The leg below its two motors is gone: no mass to speak of, no contact, no knee closure."""
        if limb in self.lost:
            return
        p, cid = self.p, self.cid
        cons = self.constraints.get(limb)
        if cons is not None:
            p.removeConstraint(cons, physicsClientId=cid)
            self.constraints[limb] = None
        for link in self.leg_link_ids[limb]:
            p.changeDynamics(self.body, link, mass=LOST_LINK_MASS_KG, localInertiaDiagonal=LOST_LINK_INERTIA,
                             physicsClientId=cid)
            p.setCollisionFilterGroupMask(self.body, link, 0, 0, physicsClientId=cid)
        # Keep the dangling (massless) knee joints from spinning numerically: a weak joint brake.
        ka, kb = self.knee_ids[limb]
        p.setJointMotorControlArray(self.body, [ka, kb], p.VELOCITY_CONTROL, targetVelocities=[0.0, 0.0],
                                    forces=[1e-4, 1e-4], physicsClientId=cid)
        self.lost.add(limb)

    def toe_positions_world(self) -> np.ndarray:
        """World positions of the four toes (4, 3), for tests and previews."""
        p, cid = self.p, self.cid
        out = np.zeros((4, 3))
        for j, limb in enumerate(ARRAY_ORDER):
            _, kb = self.knee_ids[limb]
            ls = p.getLinkState(self.body, kb, computeForwardKinematics=True, physicsClientId=cid)
            out[j] = p.multiplyTransforms(ls[0], ls[1], TOE_POINT_ON_R_LINK, (0, 0, 0, 1))[0]
        return out

    def hip_positions_world(self) -> np.ndarray:
        """World positions of the hip axes (4, 3): midway between a leg's two motor joints."""
        p, cid = self.p, self.cid
        out = np.zeros((4, 3))
        for j in range(4):
            a = p.getLinkState(self.body, self.motor_ids[2 * j], computeForwardKinematics=True,
                               physicsClientId=cid)[4]
            b = p.getLinkState(self.body, self.motor_ids[2 * j + 1], computeForwardKinematics=True,
                               physicsClientId=cid)[4]
            out[j] = 0.5 * (np.array(a) + np.array(b))
        return out


def knee_angle_for_spread(psi_rad: float, geometry: kin.LegGeometry = kin.DEFAULT_GEOMETRY) -> float:
    """The (SDK-sense) knee joint angle that closes the five-bar at spread ``psi``.

    It is the angle from the upper link to the lower link; at ``psi = pi/2`` it is
    the -2.1834 rad that ``pybullet_envs`` uses for its default pose.
    """
    l1 = geometry.upper_link_m
    r = float(kin.extension_from_spread(psi_rad, geometry))
    upper = math.atan2(-math.cos(psi_rad), math.sin(psi_rad))
    lower = math.atan2(-r + l1 * math.cos(psi_rad), -l1 * math.sin(psi_rad))
    return (lower - upper + math.pi) % (2 * math.pi) - math.pi


_LOWER_LINK = re.compile(r'(<link name="lower_leg_\w+?(L|R)_link">)(.*?)(</link>)', re.S)
_COLLISION = re.compile(r"<collision>.*?</collision>", re.S)


def patch_urdf(text: str, mesh_dir: str) -> str:
    """``minitaur_v1.urdf`` with round toes.

    The URDF's lower links are 1 cm square bars whose flat ends touch the ground:
    a flat foot that resists the leg's rotation in stance (it holds a standing robot
    with its legs leaning 0.15 rad), unlike the real robot's round rubber toes. Here
    each bar stops 1.5 cm short of the toe and one lower link of each leg carries a
    sphere of :data:`TOE_RADIUS_M` centred on the toe (the knee-closing point).
    The URDF's ``spinning_friction`` (and ``friction_anchor``) are dropped too: on
    a small contact they hold the leg like a flat foot (the legs of a standing robot
    need more than 0.3 N·m each to start turning), which a rubber toe does not.
    Masses are unchanged; the lower links' inertia is reset to the original bars'
    after loading. Visual meshes are pointed at ``pybullet_data``.
    """
    shaft = ('<collision><origin rpy="0 0 0" xyz="0 0 .0925"/><geometry><box size=".01 0.01 .185"/>'
             '</geometry></collision>')

    def fix(m: re.Match) -> str:
        side = m.group(2)
        body = _COLLISION.sub("", m.group(3), count=1).replace("<friction_anchor/>", "")
        body = re.sub(r'<spinning_friction value="[^"]*"/>', "", body)
        toe = ""
        if side == "R":
            toe = (f'<collision><origin rpy="0 0 0" xyz="0 {TOE_POINT_ON_R_LINK[1]} .2"/><geometry>'
                   f'<sphere radius="{TOE_RADIUS_M}"/></geometry></collision>')
        return m.group(1) + body + shaft + toe + m.group(4)

    out, n = _LOWER_LINK.subn(fix, text)
    if n != 8:
        raise SimulationError(f"unexpected {URDF_PATH}: found {n} lower leg links, expected 8")
    return out.replace('filename="tmotor3.obj"', f'filename="{mesh_dir}/tmotor3.obj"')


@functools.lru_cache(maxsize=1)
def patched_urdf_path() -> Path:
    """The patched URDF (see :func:`patch_urdf`), written once per process to a private temp folder."""
    import pybullet_data

    src = Path(pybullet_data.getDataPath()) / URDF_PATH
    if not src.is_file():
        raise SimulationError(f"{src} is missing: is pybullet installed with its data?")
    text = patch_urdf(src.read_text(), str(src.parent))
    folder = Path(tempfile.mkdtemp(prefix="limbwatch-urdf-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)  # one per process: gone when it exits
    path = folder / "minitaur_v1_round_toes.urdf"
    path.write_text(text)
    os.chmod(path, 0o444)
    return path
