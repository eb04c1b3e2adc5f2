"""Procedural stand-ins for the precision tasks' CAD parts, built from primitives.

Every builder returns the parts of one body in its own frame: origin on the table under the
body (z = 0 is its lowest point when it lies as built), x along its long axis. Sizes in metres.

* truck base: a 6 x 4 cm plate, a 3 x 2.4 cm tongue at +x and, on the tongue, two ears with a
  slot between them (the *slotted end*, where it is grasped across y)
* kit: walls around the base's outline plus clearance (a matching recess; the tongue makes it
  fit one way only)
* other truck parts: hanger (axle bar with a side pin), kingpin (bolt), bushing, washer
* cup: floor, ring of wall boxes, and a rectangular handle loop at +x whose hole axis is y
* Y hanger: post on a foot, two arms rising at ``beta`` in the x-z plane from a fork 3 cm below
  the post's top; the +x arm is the hook
* assembly: the hanger part (bar with a pin pointing down), its loose stand, and the base part
  with a square hole

Each precision task has two forms (``c3dm.vocab.FORMS``, ``docs/tasks.md``): ``strict`` (the
sizes below) and ``paper``, whose few changed sizes (:data:`BOSSES`, :data:`KIT_CLEARANCE`,
:data:`HANDLES`, :data:`HOLE_HALVES`) make the task's positional tolerance the paper's figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from c3dm.sim.geometry import axis_quat, quat_mul
from c3dm.sim.scene import Part, bowl_parts

Y90 = tuple(axis_quat("y", math.pi / 2))
X90 = tuple(axis_quat("x", math.pi / 2))

# ---- kitting --------------------------------------------------------------------------------
PLATE = (0.03, 0.02, 0.005)  # half extents of the base's main plate
TONGUE = (0.015, 0.012, 0.005)  # half extents, centred at x = PLATE[0] + TONGUE[0]
EAR = (0.008, 0.004, 0.011)  # half extents of each ear; slot 8 mm wide between them
EAR_X = PLATE[0] + TONGUE[0] + 0.001


@dataclass(frozen=True)
class Boss:
    """The base's slotted boss: two ears (half extents ``ear``) centred at ``x`` either side of
    a slot ``slot`` wide; grasped across it at ``grasp`` (fingertips 4 mm over the tongue)."""

    ear: tuple[float, float, float] = EAR
    x: float = EAR_X
    slot: float = 0.008

    @property
    def grasp(self) -> tuple[float, float, float]:
        return (self.x, 0.0, 0.026)


# paper form: a 4 cm long, 12 mm wide boss (4 mm ears, 4 mm slot) running from the plate onto
# the tongue: the 6 cm jaw clears it by 24 mm a side and the 12 mm pads still hold it 2 cm off
# along it; the kit leaves 19.5 mm (4 mm), so its walls stop the base within the 2 cm the
# success test allows
BOSSES = {"strict": Boss(), "paper": Boss((0.019, 0.002, 0.011), 0.039, 0.004)}
KIT_CLEARANCE = {"strict": 0.004, "paper": 0.0195}


def truck_base_parts(boss: Boss = BOSSES["strict"]) -> tuple[Part, ...]:
    tz = 2 * PLATE[2]
    ear, dy = boss.ear, boss.ear[1] + boss.slot / 2
    return (
        Part("box", PLATE, (0.0, 0.0, PLATE[2])),
        Part("box", TONGUE, (PLATE[0] + TONGUE[0], 0.0, TONGUE[2])),
        Part("box", ear, (boss.x, dy, tz + ear[2])),
        Part("box", ear, (boss.x, -dy, tz + ear[2])),
    )


def kit_parts(clearance: float = 0.004, wall: float = 0.008, height: float = 0.012):
    """Walls around the truck base's outline (origin where the seated base's origin is)."""
    c, t, h = clearance, wall, height / 2
    ax, ay = PLATE[0] + c, PLATE[1] + c  # main recess half extents
    bx1, by = PLATE[0] + 2 * TONGUE[0] + c, TONGUE[1] + c  # tongue recess: x in [ax, bx1]

    def box(x0, x1, y0, y1):
        return Part("box", ((x1 - x0) / 2, (y1 - y0) / 2, h), ((x0 + x1) / 2, (y0 + y1) / 2, h))

    parts = [box(-ax - t, -ax, -ay - t, ay + t), box(bx1, bx1 + t, -by - t, by + t)]
    for s in (1, -1):
        parts += [
            box(-ax, ax + t, *sorted((s * ay, s * (ay + t)))),  # main sides
            box(ax, ax + t, *sorted((s * by, s * ay))),  # shoulders
            box(ax, bx1, *sorted((s * by, s * (by + t)))),  # tongue sides
        ]
    return tuple(parts)


def hanger_lying_parts() -> tuple[Part, ...]:
    """Axle bar along x with a pivot pin sticking out along +y (lying on the table)."""
    return (
        Part("box", (0.035, 0.007, 0.007), (0.0, 0.0, 0.007)),
        Part("cylinder", (0.005, 0.012), (0.0, 0.019, 0.007), X90),
    )


def kingpin_parts() -> tuple[Part, ...]:
    return (
        Part("capsule", (0.005, 0.022), (0.005, 0.0, 0.005), Y90),
        Part("box", (0.004, 0.009, 0.009), (-0.024, 0.0, 0.009)),
    )


def bushing_parts() -> tuple[Part, ...]:
    return (Part("cylinder", (0.013, 0.009), (0.0, 0.0, 0.009)),)


def washer_parts() -> tuple[Part, ...]:
    return (
        Part("cylinder", (0.016, 0.002), (0.0, 0.0, 0.002)),
        Part("cylinder", (0.008, 0.005), (0.0, 0.0, 0.005)),
    )


# ---- hang-cup ---------------------------------------------------------------------------------
CUP_R, CUP_H = 0.03, 0.07  # outer radius, height
HANDLE_BAR = 0.008  # the handle's bars: 8 mm across (radially / vertically) ...
HANDLE_DEPTH = 0.014  # ... and 14 mm deep along the hole axis (so a held cup cannot roll)
HANDLE_GAP = 0.028  # radial depth of the handle's hole (cup wall to outer bar)
HANDLE_Z = (0.015, 0.065)  # centres of the bottom and top bars


@dataclass(frozen=True)
class Handle:
    """The cup's handle loop: ``gap`` = its hole's radial depth (cup wall to outer bar),
    ``bars`` = the centres' z of its bottom and top bars, ``grasp_z`` = the grasp's height on
    the outer bar."""

    gap: float = HANDLE_GAP
    bars: tuple[float, float] = HANDLE_Z
    grasp_z: float = 0.036  # 4 mm below the outer bar's middle

    @property
    def x(self) -> float:  # the outer bar's centre
        return CUP_R + self.gap + HANDLE_BAR / 2

    @property
    def grasp(self) -> tuple[float, float, float]:
        return (self.x, 0.0, self.grasp_z)


# paper form: a 34 x 58 mm hole (28 x 42), grasped 6 mm lower: the hook arm can pass 1 cm clear
# of the bars, the wall and the inner finger, and the pads 1 cm off still fit between the bars
HANDLES = {"strict": Handle(), "paper": Handle(0.034, (0.008, 0.074), 0.030)}


def cup_parts(handle: Handle = HANDLES["strict"]) -> tuple[Part, ...]:
    b, d = HANDLE_BAR / 2, HANDLE_DEPTH / 2
    walls = bowl_parts(CUP_R, CUP_H, wall=0.004, n_walls=12)
    x0, x1 = CUP_R - 0.002, handle.x + b
    z0, z1 = handle.bars
    bars = tuple(Part("box", ((x1 - x0) / 2, d, b), ((x0 + x1) / 2, 0.0, z)) for z in (z0, z1))
    outer = Part("box", (b, d, (z1 - z0) / 2 + b), (handle.x, 0.0, (z0 + z1) / 2))
    return (*walls, *bars, outer)


POST_H = 0.10  # height of the hanger's fork (where the arms leave the post)
# paper form: 1 cm higher, so the paper cup (its loop 9 mm taller above its floor) hanging at
# the fork clears the table as the strict one does
POST_HEIGHTS = {"strict": POST_H, "paper": 0.11}
POST_STUB = 0.03  # the post continues this far above the fork
ARM_R, ARM_HALF = 0.004, 0.045  # hook arm: capsule radius, half length of its straight part


def arm_point(beta: float, s: float, post_h: float = POST_H) -> tuple[float, float, float]:
    """Point on the +x arm's axis at distance ``s`` from the post top (hanger frame)."""
    return (s * math.cos(beta), 0.0, post_h + s * math.sin(beta))


def y_hanger_parts(beta: float, post_h: float = POST_H) -> tuple[Part, ...]:
    """The post rises POST_STUB above the fork, so a handle sliding down the hook stops there."""
    top = post_h + POST_STUB
    parts = [
        Part("box", (0.03, 0.03, 0.005), (0.0, 0.0, 0.005)),
        Part("cylinder", (0.006, top / 2), (0.0, 0.0, top / 2)),
    ]
    for sign in (1, -1):
        c = arm_point(beta, ARM_HALF, post_h)
        q = quat_mul(axis_quat("z", 0.0 if sign > 0 else math.pi), axis_quat("y", -beta))
        q = quat_mul(q, Y90)  # capsule z axis -> along the arm
        parts.append(Part("capsule", (ARM_R, ARM_HALF), (sign * c[0], 0.0, c[2]), tuple(q)))
    return tuple(parts)


# ---- two-part-assembly ------------------------------------------------------------------------
PIN_R, PIN_HALF = 0.005, 0.012  # the hanger part's pin (cylinder), pointing down
BAR = (0.035, 0.007, 0.006)  # the hanger part's bar, half extents
STAND_TOP = 0.026  # the stand's height: the bar rests on it, the pin hangs in its hole
HOLE_HALF = 0.0065  # the base part's square hole: 13 mm (pin 10 mm)
# paper form: a 21 mm hole, 5.5 mm clear a side: the success test's 5 mm is what binds
HOLE_HALVES = {"strict": HOLE_HALF, "paper": 0.0105}
BOSS_TOP = 0.03  # top of the base part's boss, around the hole
ASSEMBLY_GRASP = (0.0, 0.0, 2 * PIN_HALF + 0.0125)  # fingertips 0.5 mm over the bar bottom


def pin_part_parts() -> tuple[Part, ...]:
    """Origin at the pin's tip; the bar sits on top of the pin."""
    pin_len = 2 * PIN_HALF
    return (
        Part("cylinder", (PIN_R, PIN_HALF), (0.0, 0.0, PIN_HALF)),
        Part("box", BAR, (0.0, 0.0, pin_len + BAR[2])),
    )


def socket_parts(hole_half: float, top: float, outer: float, floor: float = 0.0):
    """A square block of half side ``outer`` and height ``top`` with a square hole."""
    h, o, w = top / 2, outer, (outer - hole_half) / 2
    parts = [
        Part("box", (o, w, h), (0.0, hole_half + w, h)),
        Part("box", (o, w, h), (0.0, -hole_half - w, h)),
        Part("box", (w, hole_half, h), (hole_half + w, 0.0, h)),
        Part("box", (w, hole_half, h), (-hole_half - w, 0.0, h)),
    ]
    if floor > 0:
        parts.append(Part("box", (hole_half, hole_half, floor / 2), (0.0, 0.0, floor / 2)))
    return tuple(parts)


def assembly_base_parts(hole_half: float = HOLE_HALF) -> tuple[Part, ...]:
    """A flat plate with a socket boss at its origin (the hole goes down to the plate)."""
    plate = Part("box", (0.045, 0.03, 0.005), (-0.015, 0.0, 0.005))
    return (plate, *socket_parts(hole_half, BOSS_TOP, 0.018, floor=0.01))
