"""two-part-assembly: pick the hanger-like part and insert its pin into the base part's hole.

Scene: the hanger part (a 7 cm axle bar with a 1 cm pin pointing down, steel) stands in a loose
stand (a fixed block with an 18 mm hole: the bar rests on its top, the pin hangs inside), the
base part (a heavy plate with a boss around a 13 mm square hole, 2 cm deep; dynamic, 0.5 kg) and
distractors, all at random poses.

Action (gripper tool-point poses, ``c3dm.sim.gripper`` frame): pick = top-down grasp across the
bar's middle (rx = ry = 0), yaw labelled in [-pi/2, pi/2) with period pi (gripper symmetry);
place = the pin over the hole with its tip 2 mm above the hole's floor, the bar carried without
turning (place yaw = pick yaw; the round pin fits at any yaw, same bounds). z in [0, 0.12] m.

Success (paper: 0.5 cm): after release and settling, the pin's tip is at least 15 mm below the
boss top (inside the hole) and within 5 mm of the hole's axis. The hole leaves 1.5 mm of
clearance a side, so the place must be within about 1.5 mm. Pick tolerance: 5 mm across the bar
(the 4 cm jaw clears the 1.4 cm bar by 13 mm a side, but the closing jaw centres the bar and
drags the part in its loose stand, so a larger error moves the pin off the hole), 10 degrees.
"""

from __future__ import annotations

import numpy as np

from c3dm.frames import ActionSpace
from c3dm.sim.backend import Backend
from c3dm.sim.geometry import axis_quat, quat_mul, rotate, wrap_angle, yaw_of
from c3dm.sim.scene import COLORS, Body, Scene
from c3dm.sim.tasks import parts as P
from c3dm.sim.tasks.gripper_task import PI, GripperTask, pose_space, world_point

DEPTH = 0.015  # required: pin tip this far below the boss top
LATERAL = 0.005  # pin tip within this of the hole axis
RELEASE_GAP = 0.002  # pin tip above the hole floor at release
HOLE_FLOOR = 0.01


class TwoPartAssembly(GripperTask):
    name = "two-part-assembly"
    jaw_open = 0.02
    pick_tolerance = (0.005, 10.0)
    default_distractors = (2, 5)

    @property
    def space(self) -> ActionSpace:
        no = ((0.0, 0.0), (0.0, 0.0))
        return pose_space(self.workspace, (0.0, 0.12), (-PI / 2, PI / 2), no, no, (-PI / 2, PI / 2))

    def __init__(self, distractors: str | None = None,
                 n_distractors: tuple[int, int] | None = None, form: str | None = None):
        super().__init__(distractors, n_distractors, form)
        self.hole_half = P.HOLE_HALVES[self.form]

    def layout(self, rng: np.random.Generator) -> Scene | None:
        scene, placed = self.new_scene()
        kit = COLORS["kit"]
        stand = Body("stand", P.socket_parts(0.009, P.STAND_TOP, 0.016), kit, mass=0.0, tag="stand")
        if not self.put(scene, rng, stand, placed, margin=0.03, radius=0.04):
            return None
        yaw = float(rng.uniform(-PI, PI))
        part = Body(
            "hanger",
            P.pin_part_parts(),
            COLORS["steel"],
            mass=0.06,
            friction=0.8,
            pos=(stand.pos[0], stand.pos[1], P.STAND_TOP - 2 * P.PIN_HALF),
            quat=tuple(axis_quat("z", yaw)),
            tag="hanger",
        )
        scene.bodies.append(part)
        base = Body("base", P.assembly_base_parts(self.hole_half), COLORS["steel"], mass=0.5,
                    tag="base")
        if not self.put(scene, rng, base, placed, margin=0.03):
            return None
        self.add_distractors(scene, rng, placed)
        return scene

    # ---- oracle and success ------------------------------------------------------------------
    def oracle(self, sim: Backend) -> np.ndarray:
        part = sim.pose("hanger")
        grasp = world_point(part, P.ASSEMBLY_GRASP)
        pick_yaw = wrap_angle(yaw_of(part[1]), PI)
        base = sim.pose("base")
        tip = world_point(base, (0.0, 0.0, HOLE_FLOOR + RELEASE_GAP))
        # the part hangs pin-down from the grasp: the tool point sits ASSEMBLY_GRASP above the tip
        place = tip + rotate(quat_mul(base[1], axis_quat("z", 0.0)), P.ASSEMBLY_GRASP)
        return np.array([*grasp, pick_yaw, 0.0, 0.0, *place, pick_yaw, 0.0, 0.0])

    def errors(self, sim: Backend) -> tuple[float, float]:
        """(lateral distance of the pin tip from the hole axis, depth below the boss top), m."""
        tip = world_point(sim.pose("hanger"), (0.0, 0.0, 0.0))
        bpos, bq = sim.pose("base")
        local = rotate(np.array([bq[0], -bq[1], -bq[2], -bq[3]]), tip - bpos)
        return float(np.hypot(local[0], local[1])), float(P.BOSS_TOP - local[2])

    def score(self, sim: Backend) -> float:
        if sim.held() == "hanger":
            return 0.0
        lateral, depth = self.errors(sim)
        return float(lateral <= LATERAL and depth >= DEPTH)
