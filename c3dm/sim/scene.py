"""The simulator-neutral scene model: bodies made of primitive parts, built in code.

Both backends (``c3dm.sim.pybullet_backend``, ``c3dm.sim.mujoco_backend``) turn a :class:`Scene`
into their own world; no asset file is read. Sizes are SI (metres, kilograms). Part sizes:

* ``box``: half extents ``(hx, hy, hz)``
* ``cylinder`` / ``capsule``: ``(radius, half_length)`` along the part's z axis (for a capsule the
  half length of the cylindrical section, caps excluded, as in MuJoCo and pybullet)
* ``sphere``: ``(radius,)``
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from c3dm.frames import ImageFrame
from c3dm.sim.geometry import IDENTITY_QUAT, axis_quat

PART_KINDS = ("box", "cylinder", "capsule", "sphere")

# Colour palette (RGBA). ``SEEN`` colours appear in training scenes; ``UNSEEN`` ones never do.
COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.90, 0.12, 0.12, 1.0),
    "green": (0.15, 0.70, 0.20, 1.0),
    "orange": (0.95, 0.50, 0.10, 1.0),
    "pink": (0.95, 0.45, 0.60, 1.0),
    "yellow-green": (0.60, 0.80, 0.15, 1.0),
    "blue": (0.15, 0.35, 0.85, 1.0),
    "yellow": (0.95, 0.85, 0.15, 1.0),
    "purple": (0.55, 0.25, 0.70, 1.0),
    "brown": (0.50, 0.32, 0.18, 1.0),
    "gray": (0.55, 0.55, 0.55, 1.0),
    "white": (0.97, 0.97, 0.95, 1.0),
    "navy": (0.08, 0.10, 0.35, 1.0),
    "olive": (0.45, 0.45, 0.10, 1.0),
    "violet": (0.80, 0.55, 0.95, 1.0),
    "beige": (0.90, 0.80, 0.62, 1.0),
    "charcoal": (0.18, 0.18, 0.20, 1.0),
    "table": (0.30, 0.30, 0.32, 1.0),
    "zone": (0.95, 0.95, 0.95, 1.0),
    "effector": (0.75, 0.75, 0.78, 1.0),
    "steel": (0.70, 0.72, 0.76, 1.0),  # the truck-like parts (kitting, assembly)
    "kit": (0.20, 0.42, 0.50, 1.0),  # fixtures: kit, hanger, stand
    "cup": (0.92, 0.88, 0.30, 1.0),
}
SEEN_COLORS = ("orange", "pink", "yellow-green", "blue", "yellow", "purple", "brown", "gray")
UNSEEN_COLORS = ("white", "navy", "olive", "violet", "beige", "charcoal")


@dataclass(frozen=True)
class Part:
    """One primitive of a body, posed in the body frame."""

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = IDENTITY_QUAT

    def __post_init__(self) -> None:
        n = {"box": 3, "cylinder": 2, "capsule": 2, "sphere": 1}.get(self.kind)
        if n is None:
            raise ValueError(f"Part.kind must be one of {PART_KINDS}, got {self.kind!r}")
        if len(self.size) != n or min(self.size) <= 0:
            raise ValueError(f"Part {self.kind} needs {n} positive sizes, got {self.size}")

    def radius_xy(self) -> float:
        """A bound on the horizontal distance of any point of the part from the body origin."""
        if self.kind == "box":
            hx, hy, hz = self.size
            r = math.sqrt(hx * hx + hy * hy + hz * hz)
        elif self.kind == "sphere":
            r = self.size[0]
        else:
            r = self.size[0] + self.size[1]
        return math.hypot(self.pos[0], self.pos[1]) + r


@dataclass
class Body:
    """A rigid body: parts, one colour, a mass (0 = fixed) and its initial pose.

    ``collide=False`` makes a visual-only marker (the sweeping zone's outline). ``tag`` is the
    body's role for the task (``"block"``, ``"bowl"``, ``"distractor"``, ``"cube"``, ...).
    """

    name: str
    parts: tuple[Part, ...]
    rgba: tuple[float, float, float, float]
    mass: float = 0.1
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = IDENTITY_QUAT
    friction: float = 0.6
    collide: bool = True
    tag: str = ""

    @property
    def fixed(self) -> bool:
        return self.mass <= 0

    def radius_xy(self) -> float:
        return max(p.radius_xy() for p in self.parts)

    def bottom(self) -> float:
        """Lowest z of the body's parts in its own frame (parts are axis aligned or z-rotated)."""
        lows = []
        for p in self.parts:
            if p.kind == "box":
                lows.append(p.pos[2] - p.size[2])
            elif p.kind == "sphere":
                lows.append(p.pos[2] - p.size[0])
            elif abs(p.quat[0]) > 0.999:  # vertical cylinder / capsule
                extra = p.size[0] if p.kind == "capsule" else 0.0
                lows.append(p.pos[2] - p.size[1] - extra)
            else:  # lying on its side
                lows.append(p.pos[2] - p.size[0])
        return min(lows)


@dataclass(frozen=True)
class Workspace:
    """The square table area the camera sees and the action x/y bounds cover."""

    centre: tuple[float, float] = (0.5, 0.0)
    side: float = 0.5

    @property
    def x_range(self) -> tuple[float, float]:
        return (self.centre[0] - self.side / 2, self.centre[0] + self.side / 2)

    @property
    def y_range(self) -> tuple[float, float]:
        return (self.centre[1] - self.side / 2, self.centre[1] + self.side / 2)

    def frame(self, size: int, hr_factor: int = 4) -> ImageFrame:
        return ImageFrame.top_down(self.x_range, self.y_range, size, hr_factor)


@dataclass
class Scene:
    """Everything a backend needs to build one episode's world."""

    workspace: Workspace
    bodies: list[Body] = field(default_factory=list)

    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)

    def names(self, tag: str | None = None) -> list[str]:
        return [b.name for b in self.bodies if tag is None or b.tag == tag]


# ---- shape builders -------------------------------------------------------------------------


def table(ws: Workspace) -> Body:
    half = ws.side  # the table is twice the workspace, so the camera only ever sees table
    return Body(
        "table",
        (Part("box", (half, half, 0.025)),),
        COLORS["table"],
        mass=0.0,
        pos=(ws.centre[0], ws.centre[1], -0.025),
        friction=0.6,
        tag="table",
    )


def box_parts(hx: float, hy: float, hz: float) -> tuple[Part, ...]:
    return (Part("box", (hx, hy, hz), (0.0, 0.0, hz)),)


def bowl_parts(
    radius: float = 0.07, height: float = 0.03, wall: float = 0.008, n_walls: int = 12
) -> tuple[Part, ...]:
    """A bowl as a compound: a thin floor disc and a ring of wall boxes (origin on the floor)."""
    floor = 0.004
    parts = [Part("cylinder", (radius, floor / 2), (0.0, 0.0, floor / 2))]
    r_mid = radius - wall / 2
    half_len = r_mid * math.tan(math.pi / n_walls) + wall / 2
    for k in range(n_walls):
        a = 2 * math.pi * k / n_walls
        parts.append(
            Part(
                "box",
                (wall / 2, half_len, height / 2),
                (r_mid * math.cos(a), r_mid * math.sin(a), height / 2),
                tuple(axis_quat("z", a)),
            )
        )
    return tuple(parts)


def l_parts(arm: float = 0.05, width: float = 0.015, height: float = 0.02) -> tuple[Part, ...]:
    h = height / 2
    return (
        Part("box", (arm / 2, width / 2, h), (0.0, 0.0, h)),
        Part("box", (width / 2, arm / 2, h), (-arm / 2 + width / 2, arm / 2 - width / 2, h)),
    )


def u_parts(
    base: float = 0.06, arm: float = 0.04, width: float = 0.012, height: float = 0.02
) -> tuple[Part, ...]:
    h = height / 2
    y_arm = arm / 2 - width / 2
    return (
        Part("box", (base / 2, width / 2, h), (0.0, 0.0, h)),
        Part("box", (width / 2, arm / 2, h), (-base / 2 + width / 2, y_arm, h)),
        Part("box", (width / 2, arm / 2, h), (base / 2 - width / 2, y_arm, h)),
    )


def lying_parts(kind: str, radius: float, half_length: float) -> tuple[Part, ...]:
    """A cylinder or capsule lying on the table along the body's x axis."""
    return (
        Part(kind, (radius, half_length), (0.0, 0.0, radius), tuple(axis_quat("y", math.pi / 2))),
    )


def square_outline(side: float, line: float = 0.004, height: float = 0.0005) -> tuple[Part, ...]:
    """Four thin strips forming a square outline of outer side ``side`` (a visual marker)."""
    s, h = side / 2, height / 2
    return (
        Part("box", (s, line / 2, h), (0.0, s - line / 2, h)),
        Part("box", (s, line / 2, h), (0.0, -s + line / 2, h)),
        Part("box", (line / 2, s, h), (s - line / 2, 0.0, h)),
        Part("box", (line / 2, s, h), (-s + line / 2, 0.0, h)),
    )


def sample_xy(
    rng: np.random.Generator,
    ws: Workspace,
    radius: float,
    placed: list[tuple[float, float, float]],
    margin: float = 0.01,
    tries: int = 200,
) -> tuple[float, float] | None:
    """A position whose disc of ``radius`` stays in the workspace and clear of ``placed`` discs
    (``(x, y, r)``); None when none was found in ``tries`` draws."""
    (x0, x1), (y0, y1) = ws.x_range, ws.y_range
    lo = radius + margin
    if x1 - x0 <= 2 * lo:
        return None
    for _ in range(tries):
        x = float(rng.uniform(x0 + lo, x1 - lo))
        y = float(rng.uniform(y0 + lo, y1 - lo))
        if all(math.hypot(x - px, y - py) >= radius + pr + margin for px, py, pr in placed):
            return x, y
    return None
