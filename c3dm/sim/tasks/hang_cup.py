"""hang-cup: pick the cup by its handle and hang it on the hook of a Y-shaped hanger.

Scene: a cup (floor, 12 wall boxes and a rectangular handle loop at +x whose hole, 28 x 42 mm,
has its axis along the cup's y; 6 cm wide, 7 cm tall) stands at a random pose; the Y hanger (a
13 cm post on a foot, two 9 cm arms rising at ``beta`` in [15, 30] degrees from a fork at 10 cm;
the +x arm is the hook; fixed) at another; distractors away from both and from the gripper's
approach corridors.

Action (gripper tool-point poses, ``c3dm.sim.gripper`` frame), a genuinely 6-DoF one:

* pick: a horizontal grasp of the handle's outer bar, approaching along the hole axis (cup +y)
  with one finger through the hole: ``rz = cup yaw + pi/2``, ``rx = 0``, ``ry = pi/2``.
* place: the approach axis along the hook arm, so the move in from the place hover threads the
  handle onto the arm, and the gripper turned about that axis so the cup already hangs as it
  will (its centre of mass under the handle's upper outer corner; nothing swings into the
  fingers on release); released 6 cm along the arm, the arm 4 mm clear of the handle's bars.
  In Euler z-x-y this gives rx in about [-1.0, -0.8] and ry in about [0.6, 1.0] rad.

Bounds: both yaws in [-pi, pi), period 2pi (the cup is not symmetric); pick rx = 0 and
ry = pi/2 constant; place rx in [-pi/2, 0], ry in [0, pi/2]; z in [0, 0.2] m. The jaw opens to
11 mm a finger (the bar is 8 mm across).

Success: after release and settling, the cup is free of the gripper, off the table (its lowest
point above 1 cm) and the hanger passes through its handle's loop: it hangs from the hook (a
cup that slid down the hook to the fork counts). Pick tolerance (paper: 1 cm): 5 mm radially
(1 cm off puts a finger against the end of the handle bar and the grasp fails), 10 degrees.
"""

from __future__ import annotations

import math

import numpy as np

from c3dm.frames import ActionSpace
from c3dm.sim.backend import Backend, centre_of_mass
from c3dm.sim.geometry import (
    axis_quat,
    matrix_to_quat,
    quat_conj,
    quat_to_euler_zxy,
    rotate,
    wrap_angle,
    yaw_of,
)
from c3dm.sim.scene import COLORS, Body, Scene
from c3dm.sim.tasks import parts as P
from c3dm.sim.tasks.gripper_task import PI, GripperTask, pose_space, world_point

S_RELEASE = 0.06  # where along the hook arm the handle is released (m from the post top)
# The hook arm's axis in the cup's x-z plane at release. Strict: 4 mm clear of the top and the
# outer bars' inner corner, where it ends up touching the handle. Paper: mid-hole radially (13 mm
# clear of the outer bar and the wall), 14 mm under the top bar and 12 mm above the inner
# finger (a place 1 cm low must not leave the handle resting on the opened finger, which would
# carry the cup off as it backs out); it ends up touching the top bar just above.
ARM_AT_RELEASE = {"strict": (0.050, 0.053), "paper": (0.047, 0.052)}
OFF_TABLE = 0.01


class HangCup(GripperTask):
    name = "hang-cup"
    jaw_open = 0.011
    settle_time = 1.5
    pick_tolerance = (0.005, 10.0)
    default_distractors = (2, 4)

    def __init__(self, distractors: str | None = None,
                 n_distractors: tuple[int, int] | None = None, form: str | None = None):
        super().__init__(distractors, n_distractors, form)
        self.beta = math.radians(30)
        self.handle = h = P.HANDLES[self.form]
        self.post_h = P.POST_HEIGHTS[self.form]
        if self.form == "paper":  # each finger 12 mm clear of the 8 mm bar
            self.jaw_open, self.pick_tolerance = 0.016, (0.01, 10.0)
        # where the arm ends up touching the handle (strict: the top and outer bars' inner
        # corner; paper: the top bar, above the arm)
        arm, top = ARM_AT_RELEASE[self.form], h.bars[1] - P.HANDLE_BAR / 2 - P.ARM_R
        x = h.x - P.HANDLE_BAR / 2 - P.ARM_R if self.form == "strict" else arm[0]
        self.hang_contact = (x, top)
        # gripper frame at the grasp: x_g = -z_cup, y_g = -x_cup, z_g = y_cup (tool point = grasp)
        self.arm_in_grip = (h.grasp[2] - arm[1], h.grasp[0] - arm[0], 0.0)

    @property
    def space(self) -> ActionSpace:
        rx = ((0.0, 0.0), (-PI / 2, 0.0))
        ry = ((PI / 2, PI / 2), (0.0, PI / 2))
        return pose_space(self.workspace, (0.0, 0.2), (-PI, PI), rx, ry, (-PI, PI))

    def layout(self, rng: np.random.Generator) -> Scene | None:
        scene, placed = self.new_scene()
        self.beta = float(rng.uniform(math.radians(15), math.radians(30)))
        parts = P.y_hanger_parts(self.beta, self.post_h)
        hanger = Body("hanger", parts, COLORS["kit"], mass=0.0, friction=1.0, tag="hanger")
        cup = Body("cup", P.cup_parts(self.handle), COLORS["cup"], mass=0.08, friction=0.8,
                   tag="cup")
        if not self.put(scene, rng, cup, placed, margin=0.02, radius=0.075):
            return None
        # keep the approach corridors clear: the pick hover and the cup at the place hover
        cq = np.asarray(cup.quat)
        for d in (0.05, 0.1, 0.15, 0.2):  # the palm and wrist reach 10 cm behind the hover
            p = world_point((np.asarray(cup.pos), cq), (self.handle.x, d, 0.0))
            placed.append((float(p[0]), float(p[1]), 0.045))
        if not self.put(scene, rng, hanger, placed, margin=0.02, radius=0.1):
            return None
        hover = self._place_pose(np.asarray(hanger.pos), yaw_of(hanger.quat))[0]
        hover = hover + 0.1 * self._arm_dir(yaw_of(hanger.quat))
        placed.append((float(hover[0]), float(hover[1]), 0.09))
        self.add_distractors(scene, rng, placed)
        return scene

    # ---- geometry ----------------------------------------------------------------------------
    def _arm_dir(self, yaw: float) -> np.ndarray:
        return rotate(axis_quat("z", yaw), (math.cos(self.beta), 0.0, math.sin(self.beta)))

    def _place_pose(self, hanger_pos: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """Tool-point pose at release: approach axis along the hook arm, turned about it so the
        cup already hangs as it will (centre of mass under the handle's upper outer corner)."""
        a = self._arm_dir(yaw)
        down = np.array([0.0, 0.0, -1.0]) - (-a[2]) * a
        e1 = down / np.linalg.norm(down)
        e2 = np.cross(a, e1)
        com = centre_of_mass(Body("cup", P.cup_parts(self.handle), COLORS["cup"]))
        # (arm -> centre of mass) in the gripper frame at the grasp: x_g = -z_cup, y_g = -x_cup
        v = (-(com[2] - self.hang_contact[1]), -(com[0] - self.hang_contact[0]))
        al = math.atan2(v[1], v[0])
        xg = math.cos(al) * e1 - math.sin(al) * e2
        yg = math.sin(al) * e1 + math.cos(al) * e2
        q = matrix_to_quat(np.column_stack([xg, yg, a]))
        arm = P.arm_point(self.beta, S_RELEASE, self.post_h)
        arm = hanger_pos + rotate(axis_quat("z", yaw), arm)
        return arm - rotate(q, self.arm_in_grip), q

    # ---- oracle and success ------------------------------------------------------------------
    def oracle(self, sim: Backend) -> np.ndarray:
        cup = sim.pose("cup")
        grasp = world_point(cup, self.handle.grasp)
        pick_yaw = wrap_angle(yaw_of(cup[1]) + PI / 2, 2 * PI)
        h = self.scene.body("hanger")
        yaw = yaw_of(h.quat)
        place, q = self._place_pose(np.asarray(h.pos), yaw)
        rz, rx, ry = quat_to_euler_zxy(q)
        return np.array([*grasp, pick_yaw, 0.0, PI / 2, *place, rz, rx, ry])

    def lowest(self, sim: Backend) -> float:
        """Lowest z of the cup's floor rim and handle corners (world, m)."""
        pos, q = sim.pose("cup")
        r, hx = P.CUP_R, self.handle.x + P.HANDLE_BAR / 2
        pts = [(r * math.cos(a), r * math.sin(a), 0.0) for a in np.linspace(0, 2 * PI, 12)]
        pts += [(r * math.cos(a), r * math.sin(a), P.CUP_H) for a in np.linspace(0, 2 * PI, 12)]
        pts += [(hx, 0.0, self.handle.bars[0] - P.HANDLE_BAR / 2), (hx, 0.0, self.handle.bars[1])]
        return float(min(world_point((pos, q), p)[2] for p in pts))

    def skeleton(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The hanger's axes as world segments: the hook arm, the other arm, the post."""
        h = self.scene.body("hanger")
        length = 2 * P.ARM_HALF + P.ARM_R
        tip = np.asarray(P.arm_point(self.beta, length, self.post_h))
        fork = np.asarray(P.arm_point(self.beta, 0.0, self.post_h))
        top = np.array([0.0, 0.0, self.post_h + P.POST_STUB])
        local = [(fork, tip), (fork, tip * [-1, 1, 1]), (np.array([0.0, 0.0, 0.01]), top)]
        return [tuple(np.asarray(h.pos) + rotate(h.quat, p) for p in seg) for seg in local]

    def threaded(self, sim: Backend) -> bool:
        """Whether the hanger passes through the handle's loop: one of its axes crosses the
        loop's plane (cup y = 0) inside the loop's rectangle (solid bars and wall included:
        crossing there means the loop is around it, however obliquely). A cup that slid down
        the hook to the fork still counts."""
        cup_pos, cup_q = sim.pose("cup")
        inv = quat_conj(cup_q)
        m = P.HANDLE_BAR / 2 + P.ARM_R
        for a, b in self.skeleton():
            (x0, y0, z0), (x1, y1, z1) = (rotate(inv, p - cup_pos) for p in (a, b))
            if y0 * y1 > 0 or y0 == y1:
                continue
            t = y0 / (y0 - y1)
            x, z = x0 + t * (x1 - x0), z0 + t * (z1 - z0)
            hx, (z0, z1) = self.handle.x, self.handle.bars
            if P.CUP_R - m <= x <= hx + m and z0 - m <= z <= z1 + m:
                return True
        return False

    def score(self, sim: Backend) -> float:
        if sim.held() == "cup":
            return 0.0
        return float(self.lowest(sim) > OFF_TABLE and self.threaded(sim))
