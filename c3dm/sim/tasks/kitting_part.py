"""kitting-part: grasp the truck base at its slotted end and seat it in its kit.

Scene: five steel parts of a truck-like assembly lie on the table (the base, an axle hanger with
a pin, a kingpin bolt, a bushing, a washer; all the same colour, told apart by outline), the kit
(walls around a recess matching the base's outline, 4 mm clearance, fixed) and distractors.

Action (gripper tool-point poses, ``c3dm.sim.gripper`` frame): pick = top-down grasp across the
slotted boss (rx = ry = 0, jaw closing along the base's y), pick yaw = the base's own yaw in
[-pi, pi), period 2pi; place = the pose that puts the base at the kit's pose, which is then the
kit's yaw in [-pi, pi), period 2pi (the base fits its kit one way only). z in [0, 0.1] m.

Why the pick yaw is labelled over 2pi although the jaw is symmetric under pi (task version 2):
with the pick yaw labelled modulo pi (version 1), the place yaw was the kit's yaw plus 0 or pi
depending on which half-turn the base lay in, which neither the place chain's window (the
kit) nor the pick pose it is conditioned on (its yaw modulo pi) shows: a C3DM run with the
yaw settings on the paper form learned the pick (median 0.5 cm, 1 deg) and not the place
(yaw errors spread over 7-177 deg, 1 success in 50; docs/tasks.md). Labelled over 2pi, the
pick chain reads the base's orientation where it sees the base, and the place yaw is the
kit's, which its window shows.

Success (paper: 2 cm): the base, released, lies seated in the recess (origin below 3 mm, tilt
under 5 degrees) with position within 2 cm and yaw within 15 degrees of the kit's.
Pick tolerance: 5 mm across the boss (the 4 cm jaw clears the 2.4 cm boss by 8 mm a side; 1 cm
off lands a finger on an ear, which blocks the approach and aborts the grasp), 5 degrees of yaw
(the pick yaw error is carried to the kit, whose walls leave 4 mm of clearance).
"""

from __future__ import annotations

import math

import numpy as np

from c3dm.frames import ActionSpace
from c3dm.sim.backend import Backend
from c3dm.sim.geometry import tilt_of, wrap_angle, yaw_of
from c3dm.sim.scene import COLORS, Body, Scene
from c3dm.sim.tasks import parts as P
from c3dm.sim.tasks.gripper_task import PI, GripperTask, pose_space, world_point, yaw_error

SUCCESS_POS = 0.02
SUCCESS_YAW = math.radians(15)
SEAT_Z = 0.003
SEAT_TILT = math.radians(5)
RELEASE_GAP = 0.006  # the base's bottom this far above the table when released


class KittingPart(GripperTask):
    name = "kitting-part"
    jaw_open = 0.02
    pick_tolerance = (0.005, 5.0)
    default_distractors = (3, 6)

    @property
    def space(self) -> ActionSpace:
        no = ((0.0, 0.0), (0.0, 0.0))
        return pose_space(self.workspace, (0.0, 0.1), (-PI, PI), no, no, (-PI, PI))

    def __init__(self, distractors: str | None = None,
                 n_distractors: tuple[int, int] | None = None, form: str | None = None):
        super().__init__(distractors, n_distractors, form)
        self.boss = P.BOSSES[self.form]
        if self.form == "paper":  # the jaw opens fully to clear the thin boss by 24 mm a side
            self.jaw_open, self.pick_tolerance = 0.03, (0.02, 15.0)

    def layout(self, rng: np.random.Generator) -> Scene | None:
        scene, placed = self.new_scene()
        steel = COLORS["steel"]
        kit = Body("kit", P.kit_parts(P.KIT_CLEARANCE[self.form]), COLORS["kit"], mass=0.0,
                   tag="kit")
        base = Body("base", P.truck_base_parts(self.boss), steel, mass=0.1, friction=0.8,
                    tag="base")
        others = [
            Body("hanger", P.hanger_lying_parts(), steel, mass=0.08, tag="part"),
            Body("kingpin", P.kingpin_parts(), steel, mass=0.04, tag="part"),
            Body("bushing", P.bushing_parts(), steel, mass=0.03, tag="part"),
            Body("washer", P.washer_parts(), steel, mass=0.02, tag="part"),
        ]
        if not self.put(scene, rng, kit, placed, margin=0.02):
            return None
        if not self.put(scene, rng, base, placed, margin=0.03):  # room for the fingers
            return None
        for b in others:
            if not self.put(scene, rng, b, placed, margin=0.015):
                return None
        self.add_distractors(scene, rng, placed)
        return scene

    # ---- oracle and success ------------------------------------------------------------------
    def oracle(self, sim: Backend) -> np.ndarray:
        base = sim.pose("base")
        kit_pos, kit_q = self.scene.body("kit").pos, np.asarray(self.scene.body("kit").quat)
        grasp = world_point(base, self.boss.grasp)
        pick_yaw = wrap_angle(yaw_of(base[1]), 2 * PI)  # closing along the base's y
        # the gripper-in-base yaw is 0, so with the base at the kit's pose the gripper has the
        # kit's yaw
        place_yaw = wrap_angle(yaw_of(kit_q), 2 * PI)
        place = world_point((np.asarray(kit_pos), kit_q), self.boss.grasp)
        place[2] += RELEASE_GAP
        return np.array([*grasp, pick_yaw, 0.0, 0.0, *place, place_yaw, 0.0, 0.0])

    def errors(self, sim: Backend) -> tuple[float, float]:
        """(horizontal position error m, yaw error rad) of the base against the kit."""
        pos, q = sim.pose("base")
        kit = self.scene.body("kit")
        d = float(np.hypot(pos[0] - kit.pos[0], pos[1] - kit.pos[1]))
        return d, yaw_error(yaw_of(q), yaw_of(kit.quat))

    def seated(self, sim: Backend) -> bool:
        pos, q = sim.pose("base")
        return bool(pos[2] < SEAT_Z and tilt_of(q) < SEAT_TILT)

    def score(self, sim: Backend) -> float:
        if sim.attached == "base" or sim.held() == "base":
            return 0.0
        d, dyaw = self.errors(sim)
        return float(self.seated(sim) and d <= SUCCESS_POS and dyaw <= SUCCESS_YAW)
