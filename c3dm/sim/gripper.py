"""The floating parallel-jaw gripper: its geometry, shared by both backends.

Gripper frame (the effector's origin is the *tool point*, midway between the finger pads):

* ``z`` is the approach axis, pointing from the fingertips back to the palm; the gripper moves
  along ``-z`` to reach a grasp and the hover pose lies along ``+z``.
* ``y`` is the closing axis: finger ``0`` sits at ``+y``, finger ``1`` at ``-y``.
* ``x = y cross z`` (the pads' width).

So a top-down grasp (``rx = ry = 0``) at yaw ``rz`` squeezes along ``(-sin rz, cos rz, 0)``, and
a horizontal grasp approaching along ``(cos rz, sin rz, 0)`` is ``ry = pi/2`` (Euler z-x-y,
``R = Rz @ Rx @ Ry``). The gripper looks the same turned by pi about ``z``.

Each finger is a box on a prismatic joint; its joint value ``q`` is the distance from the tool
point to the finger's inner face (0 = faces meet; negative = squeezing past each other, which
only happens on empty air since the fingers do not collide with each other). The two joints are
coupled to move symmetrically (a jaw linkage: a joint equality in MuJoCo, a gear constraint in
pybullet), so a closing jaw centres the part. Fingers are driven by position servos whose force
is clamped to ``force`` newtons: they close until contact and then press with at most that
force, so a part is held by friction alone (no weld). 15 N: enough to carry the 80-100 g parts
through the tasks' turns; 25 N made pybullet's box contacts jitter and twist the kitting base.
"""

from __future__ import annotations

from dataclasses import dataclass

from c3dm.sim.scene import COLORS, Body, Part


@dataclass(frozen=True)
class GripperSpec:
    finger_thickness: float = 0.006  # along y
    finger_width: float = 0.012  # along x
    finger_tip: float = -0.012  # z of the fingertips (tool point = 12 mm above them)
    finger_top: float = 0.040  # z where the fingers meet the palm
    max_opening: float = 0.03  # joint upper limit, per finger (m)
    force: float = 15.0  # clamp of each finger's servo force (N)
    kp: float = 2000.0  # servo stiffness (N/m)
    finger_mass: float = 0.03
    palm_mass: float = 0.3
    friction: float = 1.2  # pad friction (pybullet multiplies, MuJoCo takes the max)

    def finger_box(self, side: int) -> tuple[tuple[float, float, float], tuple[float, ...]]:
        """(centre at q = 0 in the finger's joint frame, half extents) of finger ``side``."""
        s = 1.0 if side == 0 else -1.0
        hz = (self.finger_top - self.finger_tip) / 2
        centre = (0.0, s * self.finger_thickness / 2, self.finger_tip + hz)
        return centre, (self.finger_width / 2, self.finger_thickness / 2, hz)


GRIPPER = GripperSpec()
CLOSED = -0.01  # servo target when closing: past contact, so the clamped force is what presses


def gripper_body(park=(0.5, 0.0, 0.25), spec: GripperSpec = GRIPPER) -> Body:
    """The palm (and wrist) as a Body tagged ``"gripper"``; backends add the two fingers."""
    half_y = spec.max_opening + spec.finger_thickness
    parts = (
        Part("box", (0.012, half_y, 0.008), (0.0, 0.0, spec.finger_top + 0.008)),
        Part("cylinder", (0.008, 0.02), (0.0, 0.0, spec.finger_top + 0.036)),
    )
    return Body(
        "effector",
        parts,
        COLORS["effector"],
        mass=spec.palm_mass,
        pos=tuple(park),
        tag="gripper",
        friction=spec.friction,
    )
