"""MuJoCo backend: an MJCF model generated from the scene, ``mujoco.Renderer`` for images.

The floating effector is a mocap body (kinematic, moved to its target each step). Suction is a
weld equality per graspable body, inactive in the model; attaching sets the weld's relative pose
to the current one and activates it, releasing deactivates it. Shadows are off and
multisampling is off (crisp pixels; see the ARCHITECTURE note: shadows cost ~25x). The clip
planes are the camera's (``znear``/``zfar`` are relative to ``extent``, set to 1), so the parked
effector above 0.2 m is not rendered, as in pybullet. Collision
bits: table (type 2, affinity 1), objects (1, 3), effector (4, 1): the effector touches objects
but never the table.
"""

from __future__ import annotations

import mujoco
import numpy as np

from c3dm.sim.backend import Backend, part_volumes
from c3dm.sim.camera import mujoco_camera_xml, mujoco_height
from c3dm.sim.geometry import quat_conj, quat_mul, rotate
from c3dm.sim.gripper import GRIPPER
from c3dm.sim.scene import Body, Scene

_BITS = {"table": (2, 1), "object": (1, 3), "effector": (4, 1), "visual": (0, 0)}


def _f(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def _geoms(body: Body, role: str) -> str:
    contype, conaff = _BITS[role]
    vols = part_volumes(body)
    out = []
    for pt, vol in zip(body.parts, vols, strict=True):
        mass = f' mass="{body.mass * vol / vols.sum():.9g}"' if body.mass > 0 else ""
        out.append(
            f'<geom type="{pt.kind}" size="{_f(pt.size)}" pos="{_f(pt.pos)}" '
            f'quat="{_f(pt.quat)}" rgba="{_f(body.rgba)}" friction="{body.friction} 0.005 '
            f'0.0001" contype="{contype}" conaffinity="{conaff}"{mass}/>'
        )
    return "".join(out)


def _gripper_xml(effector: Body) -> tuple[str, str, str]:
    """(bodies, equality, actuators) for the gripper: a mocap target welded to a dynamic palm
    (gravity compensated) whose two fingers slide on force-clamped position servos, coupled to
    move symmetrically (as a real jaw's linkage does). The weld drives the palm; the part is
    held only by finger contact friction."""
    g = GRIPPER
    c, a = _BITS["effector"]
    fingers = []
    for side in (0, 1):
        centre, half = g.finger_box(side)
        axis = "0 1 0" if side == 0 else "0 -1 0"
        fingers.append(
            f'<body name="finger_{side}" gravcomp="1"><joint name="jaw_{side}" type="slide" '
            f'axis="{axis}" range="-0.012 {g.max_opening}" damping="150" armature="0.01"/>'
            f'<geom type="box" size="{_f(half)}" pos="{_f(centre)}" rgba="{_f(effector.rgba)}" '
            f'friction="{g.friction} 0.01 0.0001" condim="4" mass="{g.finger_mass}" priority="1" '
            f'solref="0.004 1" solimp="0.95 0.99 0.001" '
            f'contype="{c}" conaffinity="{a}"/></body>'
        )
    pose = f'pos="{_f(effector.pos)}" quat="{_f(effector.quat)}"'
    bodies = (
        f'<body name="effector_target" mocap="true" {pose}/>'
        f'<body name="effector" {pose} gravcomp="1"><freejoint/>'
        f'{_geoms(effector, "effector")}{"".join(fingers)}</body>'
    )
    eq = (
        '<weld body1="effector_target" body2="effector" relpose="0 0 0 1 0 0 0" '
        'solref="0.004 1"/><joint joint1="jaw_0" joint2="jaw_1" polycoef="0 1 0 0 0" '
        'solref="0.004 1"/>'
    )
    act = "".join(
        f'<position name="servo_{s}" joint="jaw_{s}" kp="{g.kp}" forcerange="{-g.force} '
        f'{g.force}" ctrlrange="-0.012 {g.max_opening}"/>'
        for s in (0, 1)
    )
    return bodies, eq, act


class MujocoBackend(Backend):
    name = "mujoco"
    dt = 0.002

    def __init__(self, camera) -> None:
        super().__init__(camera)
        self.model = self.data = None
        self._renderers: dict[int, mujoco.Renderer] = {}

    def _xml(self, scene: Scene, effector: Body) -> str:
        size = self.camera.hr_size
        bodies, welds = [], []
        for b in scene.bodies:
            role = "visual" if not b.collide else ("table" if b.tag == "table" else "object")
            geoms = _geoms(b, role)
            if b.fixed:
                bodies.append(
                    f'<body name="{b.name}" pos="{_f(b.pos)}" quat="{_f(b.quat)}">{geoms}</body>'
                )
            else:
                bodies.append(
                    f'<body name="{b.name}" pos="{_f(b.pos)}" quat="{_f(b.quat)}">'
                    f"<freejoint/>{geoms}</body>"
                )
                if effector.tag == "suction":
                    welds.append(
                        f'<weld name="attach_{b.name}" body1="effector" '
                        f'body2="{b.name}" active="false" solref="0.01 1"/>'
                    )
        ee = (
            f'<body name="effector" mocap="true" pos="{_f(effector.pos)}" '
            f'quat="{_f(effector.quat)}">{_geoms(effector, "effector")}</body>'
        )
        actuators = ""
        if effector.tag == "gripper":
            ee, weld, actuators = _gripper_xml(effector)
            welds.append(weld)
        return f"""<mujoco model="c3dm">
<compiler angle="radian" autolimits="true"/>
<option timestep="{self.dt}" integrator="implicitfast" cone="elliptic" impratio="2"/>
<statistic extent="1" center="{_f(self.camera.eye[:2])} 0"/>
<visual><global offwidth="{max(size, 64)}" offheight="{max(size, 64)}"/>
<map znear="{self.camera.near}" zfar="{self.camera.far}"/>
<quality shadowsize="0" offsamples="0"/><headlight ambient="0.35 0.35 0.35"
 diffuse="0.35 0.35 0.35" specular="0 0 0"/></visual>
<worldbody><light pos="0.5 0.3 2" dir="-0.1 -0.15 -1" castshadow="false" diffuse="0.3 0.3 0.3"/>
{mujoco_camera_xml(self.camera)}{"".join(bodies)}{ee}</worldbody>
<equality>{"".join(welds)}</equality><actuator>{actuators}</actuator></mujoco>"""

    def load(self, scene: Scene, effector: Body) -> None:
        self.scene, self.attached = scene, None
        for r in self._renderers.values():
            r.close()
        self._renderers = {}
        self.model = mujoco.MjModel.from_xml_string(self._xml(scene, effector))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._bid = {m.body(i).name: i for i in range(m.nbody)}
        self._ee = self._bid["effector"]
        self._free = {b.name: m.body_jntadr[self._bid[b.name]] for b in scene.bodies if not b.fixed}
        self._dynamic = np.array([self._bid[n] for n in self._free], int)
        self._eq = {
            m.eq(i).name[len("attach_") :]: i for i in range(m.neq) if m.eq(i).name
        }
        self._gripper = effector.tag == "gripper"
        ee_names = ("effector", "finger_0", "finger_1") if self._gripper else ("effector",)
        self._ee_bodies = {self._bid[n] for n in ee_names}
        self._fingers = [self._bid[n] for n in ee_names[1:]]
        if self._gripper:
            self._jaw_q = [m.jnt_qposadr[m.joint(f"jaw_{s}").id] for s in (0, 1)]
        self.set_effector_target(effector.pos, effector.quat)
        mujoco.mj_forward(m, self.data)

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    def pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        i = self._bid[name]
        return self.data.xpos[i].copy(), self.data.xquat[i].copy()

    def set_pose(self, name: str, pos, quat) -> None:
        j = self.model.jnt_qposadr[self._free[name]]
        dof = self.model.jnt_dofadr[self._free[name]]
        self.data.qpos[j : j + 3] = pos
        self.data.qpos[j + 3 : j + 7] = np.asarray(quat) / np.linalg.norm(quat)
        self.data.qvel[dof : dof + 6] = 0
        mujoco.mj_forward(self.model, self.data)

    def _drive_effector(self, pos, quat) -> None:
        self.data.mocap_pos[0] = pos
        self.data.mocap_quat[0] = quat

    def _touching(self, mine: set[int]) -> set[str]:
        m, d = self.model, self.data
        out = set()
        for c in d.contact[: d.ncon]:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            if c.dist <= 1e-3 and (b1 in mine) != (b2 in mine):
                out.add(m.body(b2 if b1 in mine else b1).name)
        return out

    def effector_contacts(self) -> set[str]:
        return self._touching(self._ee_bodies)

    def set_jaw(self, q: float) -> None:
        if not self._gripper:
            super().set_jaw(q)
        self.data.ctrl[:2] = q

    def jaw(self) -> np.ndarray:
        if not self._gripper:
            super().jaw()
        return self.data.qpos[self._jaw_q].copy()

    def finger_contacts(self) -> tuple[set[str], set[str]]:
        if not self._gripper:
            super().finger_contacts()
        return self._touching({self._fingers[0]}), self._touching({self._fingers[1]})

    def _weld(self, name: str) -> None:
        i = self._eq[name]
        ee_pos, ee_q = self.pose("effector")
        ob_pos, ob_q = self.pose(name)
        inv = quat_conj(ee_q)
        self.model.eq_data[i, 3:6] = rotate(inv, ob_pos - ee_pos)
        self.model.eq_data[i, 6:10] = quat_mul(inv, ob_q)
        self.data.eq_active[i] = 1

    def _unweld(self) -> None:
        self.data.eq_active[self._eq[self.attached]] = 0

    def max_speed(self) -> float:
        if not len(self._dynamic):
            return 0.0
        vel = self.data.cvel[self._dynamic, 3:]
        return float(np.linalg.norm(vel, axis=1).max())

    def render(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        r = self._renderers.get(size)
        if r is None:
            r = self._renderers[size] = mujoco.Renderer(self.model, size, size)
        r.disable_depth_rendering()
        r.update_scene(self.data, "top")
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(self.data, "top")
        height = mujoco_height(self.camera, r.render())
        r.disable_depth_rendering()
        return rgb, height

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers = {}
