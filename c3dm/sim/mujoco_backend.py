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

import os

# Headless by default, here, where mujoco is first imported: the coordinator, its workers and
# CI have no display, and without a GL platform MuJoCo's first render fails (MjrContext: "an
# OpenGL platform library has not been loaded"). Set MUJOCO_GL (glfw, osmesa) to override.
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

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


class _View:
    """The top camera's renderer, as ``mujoco.Renderer`` renders it, made cheaper.

    ``mujoco.Renderer`` makes a GL context and a render context per instance (about 30 ms),
    i.e. per loaded model, and renders twice per observation (RGB, then depth with the
    segmentation flags on). Here one GL context lives as long as the backend, a render
    context is made per model only when the model brings textures, meshes or other assets
    the previous one did not share (ours never do: primitives only), the scene (10 000
    geoms, ~25 ms to allocate) is kept across models likewise, and it is updated once per
    observation. Output is the same, byte for byte (both passes are kept:
    the depth pass's segment-colour flags are what ``mujoco.Renderer`` uses;
    ``tests/c3dm/sim/test_sim_oracle_trace.py`` checks image digests).
    """

    SEGMENT_FLAGS = (mujoco.mjtRndFlag.mjRND_SEGMENT, mujoco.mjtRndFlag.mjRND_IDCOLOR)

    def __init__(self, camera) -> None:
        self.camera = camera
        self._gl = self._con = self._scene = self._model = None
        self._con_key = None
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()

    @staticmethod
    def _context_key(model) -> tuple | None:
        """What a render context takes from the model; None: do not share it."""
        if model.ntex or model.nmesh or model.nhfield or model.nskin or model.nflex:
            return None
        v = model.vis
        return (
            v.global_.offwidth,
            v.global_.offheight,
            v.quality.shadowsize,
            v.quality.offsamples,
            v.quality.numslices,
            v.quality.numstacks,
            v.quality.numquads,
            v.global_.linewidth,
            float(model.stat.extent),
            float(v.map.fogstart),
            float(v.map.fogend),
            tuple(v.rgba.fog),
            float(v.map.shadowclip),
            float(v.map.shadowscale),
        )

    def _bind(self, model) -> None:
        if self._gl is None:
            from mujoco.rendering.classic.gl_context import GLContext

            self._gl = GLContext(model.vis.global_.offwidth, model.vis.global_.offheight)
        self._gl.make_current()
        if model is self._model:
            return
        key = self._context_key(model)
        if self._con is None or key is None or key != self._con_key:
            if self._con is not None:
                self._con.free()
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
            self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
            self._con_key = key
        if self._scene is None or key is None:  # allocating 10 000 geoms costs ~25 ms
            self._scene = mujoco.MjvScene(model=model, maxgeom=10000)
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA.value, "top")
        self._model = model

    def render(self, model, data, size: int, rgb: bool = True, depth: bool = True):
        """(RGB uint8 (s, s, 3) or None, height float32 (s, s) or None): a pass per one asked."""
        if size > model.vis.global_.offwidth or size > model.vis.global_.offheight:
            raise ValueError(f"render size {size} exceeds the offscreen buffer")
        self._bind(model)
        scn, con, rect = self._scene, self._con, mujoco.MjrRect(0, 0, size, size)
        mujoco.mjv_updateScene(
            model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL.value, scn
        )
        image = height = None
        if rgb:
            image = np.empty((size, size, 3), np.uint8)
            mujoco.mjr_render(rect, scn, con)
            mujoco.mjr_readPixels(image, None, rect, con)
            image = np.flipud(image).copy()
        if depth:
            height = self._height(model, scn, con, rect, size)
        return image, height

    def _height(self, model, scn, con, rect, size: int) -> np.ndarray:
        flags = scn.flags.copy()
        try:
            for f in self.SEGMENT_FLAGS:
                scn.flags[f] = True
            depth = np.empty((size, size), np.float32)
            mujoco.mjr_render(rect, scn, con)
            mujoco.mjr_readPixels(None, depth, rect, con)
        finally:
            np.copyto(scn.flags, flags)
        if not scn.camera[0].orthographic:
            raise RuntimeError("the top camera must be orthographic")
        # as mujoco.Renderer converts it (orthographic camera: linear in the buffer value)
        far = np.float32(model.vis.map.zfar * model.stat.extent)
        near = np.float32(model.vis.map.znear * model.stat.extent)
        metric = (far - depth.astype(np.float64) * (far - near)).astype(np.float32)
        return mujoco_height(self.camera, np.flipud(metric))

    def close(self) -> None:
        if self._gl is not None:
            with self._gl.as_current():
                if self._con is not None:
                    self._con.free()
            self._gl.free()
        self._gl = self._con = self._scene = self._model = None


class MujocoBackend(Backend):
    name = "mujoco"
    dt = 0.002

    def __init__(self, camera, physics: str = "reference") -> None:
        super().__init__(camera, physics)
        self.model = self.data = None
        self._view = _View(camera)

    def _xml(self, scene: Scene, effector: Body) -> str:
        size = self.camera.hr_size
        bodies, welds = [], []
        for b in scene.bodies:
            role = "visual" if not b.collide else ("table" if b.tag == "table" else "object")
            geoms = _geoms(b, role)
            if self.fast and role == "table":  # physics="fast": collide with the top face
                top = b.parts[0].pos[2] + b.parts[0].size[2]
                geoms = _geoms(b, "visual") + (
                    f'<geom type="plane" size="{_f(b.parts[0].size[:2])} 0.01" '
                    f'pos="0 0 {top:.9g}" group="3" friction="{b.friction} 0.005 0.0001" '
                    f'contype="{_BITS["table"][0]}" conaffinity="{_BITS["table"][1]}"/>'
                )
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
        sleep = '<flag sleep="enable"/>' if self.fast else ""  # physics="fast"
        return f"""<mujoco model="c3dm">
<compiler angle="radian" autolimits="true"/>
<option timestep="{self.dt}" integrator="implicitfast" cone="elliptic" impratio="2">{sleep}</option>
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
        def mask(names):
            out = np.zeros(m.nbody, bool)
            out[[self._bid[n] for n in names]] = True
            return out

        self._ee_bodies = mask(ee_names)
        self._fingers = [mask([n]) for n in ee_names[1:]]
        self._body_names = [m.body(i).name for i in range(m.nbody)]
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
        self._set_free_joint(self._free[name], pos, quat)
        mujoco.mj_forward(self.model, self.data)

    def _set_free_joint(self, joint: int, pos, quat) -> None:
        """A free joint's pose, at rest (``mj_forward`` left to the caller)."""
        q, dof = self.model.jnt_qposadr[joint], self.model.jnt_dofadr[joint]
        self.data.qpos[q : q + 3] = pos
        self.data.qpos[q + 3 : q + 7] = np.asarray(quat) / np.linalg.norm(quat)
        self.data.qvel[dof : dof + 6] = 0

    def _place_effector(self, pos, quat) -> None:
        self._drive_effector(pos, quat)  # suction, spatula: the effector is the mocap body
        if self._gripper:  # the gripper's palm has a free joint, welded to the mocap target
            self._set_free_joint(self.model.body_jntadr[self._ee], pos, quat)
        mujoco.mj_forward(self.model, self.data)

    def _drive_effector(self, pos, quat) -> None:
        self.data.mocap_pos[0] = pos
        self.data.mocap_quat[0] = quat

    def _touching(self, mine: np.ndarray) -> set[str]:
        """Names of bodies in contact (within 1 mm) with any body in ``mine`` (a boolean mask
        over body ids);
        vectorised over the contact list (a Python loop over it cost 0.7 ms a call)."""
        d = self.data
        n = d.ncon
        if not n:
            return set()
        bodies = self.model.geom_bodyid[d.contact.geom[:n]]  # (n, 2)
        inside = mine[bodies]
        hit = (d.contact.dist[:n] <= 1e-3) & (inside[:, 0] != inside[:, 1])
        if not hit.any():
            return set()
        other = np.where(inside[hit, 0], bodies[hit, 1], bodies[hit, 0])
        return {self._body_names[i] for i in other.tolist()}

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
        return self._touching(self._fingers[0]), self._touching(self._fingers[1])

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

    def render(self, size: int, rgb: bool = True, depth: bool = True):
        return self._view.render(self.model, self.data, size, rgb, depth)

    def close(self) -> None:
        self._view.close()
