"""pybullet backend: ``p.DIRECT`` physics, ``ER_TINY_RENDERER`` with an orthographic matrix.

The floating effector is a dynamic body held by a fixed constraint to the world whose pivot is
moved each step (the standard way to drive a floating body in pybullet); suction is a second
fixed constraint between the effector and the touched body, created at contact and removed on
release. The parallel-jaw gripper is a multibody (palm base, two prismatic finger links) whose
joint motors are force-clamped position servos (a gear constraint keeps the jaw symmetric);
it holds parts by contact friction only. pybullet quaternions are ``(x, y, z, w)``;
conversions happen only in this module.
"""

from __future__ import annotations

import ctypes
import os
import sys

import numpy as np
import pybullet as p
from pybullet_utils.bullet_client import BulletClient

from c3dm.sim.backend import Backend, centre_of_mass
from c3dm.sim.camera import pybullet_height, pybullet_matrices
from c3dm.sim.geometry import rotate
from c3dm.sim.gripper import GRIPPER
from c3dm.sim.scene import Body, Scene

_KIND = {
    "box": p.GEOM_BOX,
    "cylinder": p.GEOM_CYLINDER,
    "capsule": p.GEOM_CAPSULE,
    "sphere": p.GEOM_SPHERE,
}
CONTACT_TOLERANCE = 1e-3  # a contact point counts when the surfaces are within 1 mm


def _xyzw(q) -> list[float]:
    return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]


def _wxyz(q) -> np.ndarray:
    return np.array([q[3], q[0], q[1], q[2]], float)


def _quiet_connect() -> BulletClient:
    """Connect in DIRECT mode with pybullet's C-level chatter sent to stderr, not stdout
    (``--json`` output must stay one clean object)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        return BulletClient(connection_mode=p.DIRECT)
    finally:
        ctypes.CDLL(None).fflush(None)  # C stdio buffers the chatter: flush it to stderr
        os.dup2(saved, 1)
        os.close(saved)


class PybulletBackend(Backend):
    name = "pybullet"
    dt = 1 / 240

    def __init__(self, camera, physics: str = "reference") -> None:
        super().__init__(camera, physics)
        self.client = _quiet_connect()
        self._step_fn = self.client.stepSimulation
        self._change_constraint = self.client.changeConstraint
        self.ids: dict[str, int] = {}
        self.com: dict[str, np.ndarray] = {}
        self.names: dict[int, str] = {}
        self._drive = self._suction = None

    # ---- building ----------------------------------------------------------------------------
    def _shapes(self, body: Body, com: np.ndarray, cache: dict) -> tuple[int, int]:
        key = (body.parts, body.rgba, body.collide)
        if key in cache:
            return cache[key]
        c = self.client
        kw = dict(
            shapeTypes=[_KIND[pt.kind] for pt in body.parts],
            radii=[pt.size[0] if pt.kind != "box" else 0.0 for pt in body.parts],
            halfExtents=[list(pt.size) if pt.kind == "box" else [0.0] * 3 for pt in body.parts],
            lengths=[
                2 * pt.size[1] if pt.kind in ("cylinder", "capsule") else 0.0 for pt in body.parts
            ],
        )
        pos = [list(np.asarray(pt.pos) - com) for pt in body.parts]
        orn = [_xyzw(pt.quat) for pt in body.parts]
        vis = c.createVisualShapeArray(**kw, visualFramePositions=pos, visualFrameOrientations=orn)
        col = (
            c.createCollisionShapeArray(
                **kw, collisionFramePositions=pos, collisionFrameOrientations=orn
            )
            if body.collide
            else -1
        )
        cache[key] = (col, vis)
        return col, vis

    def _add(self, body: Body, cache: dict) -> int:
        c = self.client
        com = centre_of_mass(body) if body.collide else np.zeros(3)
        col, vis = self._shapes(body, com, cache)
        if self.fast and body.tag == "table":  # physics="fast": collide with the top face
            top = [0.0, 0.0, float(body.parts[0].size[2])]
            col = c.createCollisionShape(p.GEOM_PLANE, collisionFramePosition=top)
        start = np.asarray(body.pos) + rotate(body.quat, com)
        # physics="fast": scene bodies as maximal-coordinate rigid bodies (the effector stays a
        # multibody: the world constraint that drives it needs one)
        maximal = self.fast and body.name != "effector"
        bid = c.createMultiBody(
            max(body.mass, 0.0),
            col,
            vis,
            list(start),
            _xyzw(body.quat),
            **({"useMaximalCoordinates": True} if maximal else {}),
        )
        c.changeVisualShape(bid, -1, rgbaColor=list(body.rgba))
        if body.collide:
            c.changeDynamics(
                bid,
                -1,
                lateralFriction=body.friction,
                restitution=0.0,
                linearDamping=0.04,
                angularDamping=0.04,
            )
        self.ids[body.name], self.com[body.name], self.names[bid] = bid, com, body.name
        return bid

    def _add_gripper(self, body: Body) -> int:
        """Palm as the base, two fingers as prismatic links (servoed with a force clamp)."""
        c, g = self.client, GRIPPER
        col, vis = self._shapes(body, np.zeros(3), {})
        fcol, fvis = [], []
        for side in (0, 1):
            centre, half = g.finger_box(side)
            fcol.append(
                c.createCollisionShape(p.GEOM_BOX, halfExtents=half, collisionFramePosition=centre)
            )
            fvis.append(
                c.createVisualShape(
                    p.GEOM_BOX, halfExtents=half, visualFramePosition=centre, rgbaColor=body.rgba
                )
            )
        zero, ident = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]
        bid = c.createMultiBody(
            body.mass,
            col,
            vis,
            list(body.pos),
            _xyzw(body.quat),
            linkMasses=[g.finger_mass] * 2,
            linkCollisionShapeIndices=fcol,
            linkVisualShapeIndices=fvis,
            linkPositions=[zero, zero],
            linkOrientations=[ident, ident],
            linkInertialFramePositions=[zero, zero],
            linkInertialFrameOrientations=[ident, ident],
            linkParentIndices=[0, 0],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[0, 1, 0], [0, -1, 0]],
        )
        c.changeVisualShape(bid, -1, rgbaColor=list(body.rgba))
        for link in (-1, 0, 1):
            c.changeDynamics(
                bid, link, lateralFriction=g.friction, spinningFriction=0.002
            )
        for link in (0, 1):
            c.changeDynamics(bid, link, jointLowerLimit=-0.012, jointUpperLimit=g.max_opening)
        gear = c.createConstraint(bid, 0, bid, 1, p.JOINT_GEAR, [0, 1, 0], [0, 0, 0], [0, 0, 0])
        c.changeConstraint(gear, gearRatio=-1, erp=0.8, maxForce=2000)  # symmetric jaw linkage
        self.ids[body.name], self.com[body.name], self.names[bid] = bid, np.zeros(3), body.name
        self._gripper = True
        self.set_jaw(0.0)
        return bid

    def load(self, scene: Scene, effector: Body) -> None:
        c = self.client
        c.resetSimulation()
        c.setPhysicsEngineParameter(
            fixedTimeStep=self.dt, numSolverIterations=20, deterministicOverlappingPairs=1
        )
        c.setGravity(0, 0, -9.81)
        self.scene, self.attached, self._suction = scene, None, None
        self.ids, self.com, self.names = {}, {}, {}
        cache: dict = {}
        self._gripper = False
        for body in scene.bodies:
            self._add(body, cache)
        if effector.tag == "gripper":
            ee = self._add_gripper(effector)
        else:
            ee = self._add(effector, cache)
        del self.names[ee]
        for name in scene.names("table"):
            for link in (-1, 0, 1) if self._gripper else (-1,):
                c.setCollisionFilterPair(ee, self.ids[name], link, -1, 0)
        start = c.getBasePositionAndOrientation(ee)
        self._drive = c.createConstraint(
            ee, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], list(-self.com["effector"]), start[0]
        )
        self.set_effector_target(effector.pos, effector.quat)

    # ---- state -------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        step = self._step_fn  # bound once: BulletClient's per-call lookup costs more than a step's
        for _ in range(n):
            step()

    def pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = self.client.getBasePositionAndOrientation(self.ids[name])
        q = _wxyz(orn)
        return np.asarray(pos) - rotate(q, self.com[name]), q

    def set_pose(self, name: str, pos, quat) -> None:
        bid = self.ids[name]
        com_pos = np.asarray(pos, float) + rotate(quat, self.com[name])
        self.client.resetBasePositionAndOrientation(bid, list(com_pos), _xyzw(quat))
        self.client.resetBaseVelocity(bid, [0, 0, 0], [0, 0, 0])

    def _place_effector(self, pos, quat) -> None:
        self.set_pose("effector", pos, quat)  # a multibody gripper's fingers keep their joints

    def _drive_effector(self, pos, quat) -> None:
        self._change_constraint(self._drive, list(map(float, pos)), _xyzw(quat), maxForce=2000)

    def effector_contacts(self) -> set[str]:
        pts = self.client.getContactPoints(bodyA=self.ids["effector"])
        return {
            self.names[pt[2]] for pt in pts if pt[2] in self.names and pt[8] <= CONTACT_TOLERANCE
        }

    def set_jaw(self, q: float) -> None:
        if not self._gripper:
            super().set_jaw(q)
        g = GRIPPER
        for link in (0, 1):
            self.client.setJointMotorControl2(
                self.ids["effector"],
                link,
                p.POSITION_CONTROL,
                targetPosition=float(q),
                force=g.force,
                positionGain=0.3,
                velocityGain=1.0,
                maxVelocity=0.25,
            )

    def jaw(self) -> np.ndarray:
        if not self._gripper:
            super().jaw()
        states = self.client.getJointStates(self.ids["effector"], [0, 1])
        return np.array([st[0] for st in states])

    def finger_contacts(self) -> tuple[set[str], set[str]]:
        if not self._gripper:
            super().finger_contacts()
        out = []
        for link in (0, 1):
            pts = self.client.getContactPoints(bodyA=self.ids["effector"], linkIndexA=link)
            out.append(
                {self.names[pt[2]] for pt in pts if pt[2] in self.names and pt[8] <= 1e-3}
            )
        return out[0], out[1]

    def _weld(self, name: str) -> None:
        c = self.client
        ee, obj = self.ids["effector"], self.ids[name]
        ee_pos, ee_orn = c.getBasePositionAndOrientation(ee)
        ob_pos, ob_orn = c.getBasePositionAndOrientation(obj)
        inv_pos, inv_orn = c.invertTransform(ee_pos, ee_orn)
        rel_pos, rel_orn = c.multiplyTransforms(inv_pos, inv_orn, ob_pos, ob_orn)
        self._suction = c.createConstraint(
            ee, -1, obj, -1, p.JOINT_FIXED, [0, 0, 0], rel_pos, [0, 0, 0], rel_orn, [0, 0, 0, 1]
        )
        c.changeConstraint(self._suction, maxForce=200)

    def _unweld(self) -> None:
        if self._suction is not None:
            self.client.removeConstraint(self._suction)
            self._suction = None

    def max_speed(self) -> float:
        speeds = [
            np.linalg.norm(self.client.getBaseVelocity(self.ids[b.name])[0])
            for b in self.scene.bodies
            if not b.fixed and b.collide
        ]
        return float(max(speeds, default=0.0))

    def render(self, size: int, rgb: bool = True, depth: bool = True):
        """TinyRenderer draws colour and depth in one pass: both always come back."""
        view, proj = pybullet_matrices(self.camera, size)
        _, _, rgba, zbuf, _ = self.client.getCameraImage(
            size,
            size,
            view,
            proj,
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=[0.2, 0.3, 1.0],
            flags=p.ER_NO_SEGMENTATION_MASK,
        )
        image = np.reshape(np.asarray(rgba, np.uint8), (size, size, 4))[..., :3].copy()
        height = pybullet_height(self.camera, np.reshape(np.asarray(zbuf), (size, size)))
        return image, height

    def close(self) -> None:
        if self.client is not None:
            self.client.disconnect()
            self.client = None
