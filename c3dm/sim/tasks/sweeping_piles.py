"""sweeping-piles (Ravens): push a pile of ~50 1 cm cubes into a 12 cm square zone.

The zone is marked only by a thin square outline (a visual marker, no collision). The action is
a push: spatula start pose ``[:6]`` and end pose ``[6:]``; the blade spans the tool's y axis, so
the push yaw is the direction of travel and has period pi (a blade looks the same turned by
pi): bounds [-pi/2, pi/2), periodic. z, rx, ry are constant (blade 2 mm above the table).
Score = fraction of cubes whose centre lies in the zone; success when >= 0.75; the episode ends
when every cube is in, or after ``max_steps`` (10) pushes.
"""

from __future__ import annotations

import math

import numpy as np

from c3dm.frames import ActionSpace
from c3dm.sim.backend import Backend
from c3dm.sim.geometry import axis_quat, quat_conj, rotate, wrap_angle
from c3dm.sim.scene import COLORS, Body, Scene, Workspace, box_parts, square_outline, table
from c3dm.sim.tasks.base import Task

ZONE = 0.12
CUBE = 0.01
PUSH_Z = 0.002
BLADE_HALF = 0.065
SUCCESS = 0.75


class SweepingPiles(Task):
    name = "sweeping-piles"
    primitive = "push"
    effector = "spatula"
    max_steps = 10
    workspace = Workspace((0.5, 0.0), 0.5)

    def __init__(self, n_cubes: int = 50, pile_radius: float = 0.08):
        super().__init__()
        if not 1 <= int(n_cubes) <= 200:
            raise ValueError(f"n_cubes must be in 1..200, got {n_cubes!r}")
        self.n_cubes, self.pile_radius = int(n_cubes), float(pile_radius)

    @property
    def options(self) -> dict:
        return {"n_cubes": self.n_cubes}

    @property
    def space(self) -> ActionSpace:
        (x0, x1), (y0, y1) = self.workspace.x_range, self.workspace.y_range
        q = math.pi / 2
        lo, hi = (x0, y0, PUSH_Z, -q, 0.0, 0.0), (x1, y1, PUSH_Z, q, 0.0, 0.0)
        per = (False, False, False, True, False, False)
        return ActionSpace(lo * 2, hi * 2, per * 2)

    def sample_scene(self, rng: np.random.Generator) -> Scene:
        ws = self.workspace
        (x0, x1), (y0, y1) = ws.x_range, ws.y_range
        m = 0.1
        zone_xy = rng.uniform([x0 + m, y0 + m], [x1 - m, y1 - m])
        while True:  # pile centre: inside the workspace, well away from the zone
            pile = rng.uniform([x0 + m, y0 + m], [x1 - m, y1 - m])
            if np.linalg.norm(pile - zone_xy) > 0.18:
                break
        zone = Body(
            "zone",
            square_outline(ZONE),
            COLORS["zone"],
            mass=0.0,
            collide=False,
            pos=(float(zone_xy[0]), float(zone_xy[1]), 0.0),
            quat=tuple(axis_quat("z", float(rng.uniform(-math.pi, math.pi)))),
            tag="zone",
        )
        scene = Scene(ws, [table(ws), zone])
        pts: list[np.ndarray] = []
        min_d = CUBE * 1.45
        while len(pts) < self.n_cubes:
            a, r = rng.uniform(0, 2 * math.pi), self.pile_radius * math.sqrt(rng.uniform())
            xy = pile + r * np.array([math.cos(a), math.sin(a)])
            if all(np.linalg.norm(xy - q) >= min_d for q in pts):
                pts.append(xy)
        for i, xy in enumerate(pts):
            scene.bodies.append(
                Body(
                    f"cube_{i}",
                    box_parts(CUBE / 2, CUBE / 2, CUBE / 2),
                    COLORS["blue"],
                    mass=0.01,
                    pos=(float(xy[0]), float(xy[1]), 0.0),
                    quat=tuple(axis_quat("z", float(rng.uniform(-math.pi, math.pi)))),
                    friction=0.5,
                    tag="cube",
                )
            )
        self.scene = scene
        return scene

    # ---- state helpers -----------------------------------------------------------------------
    def _cubes(self, sim: Backend) -> np.ndarray:
        return np.array([sim.pose(n)[0][:2] for n in self.scene.names("cube")])

    def _zone(self) -> tuple[np.ndarray, np.ndarray]:
        z = self.scene.body("zone")
        return np.asarray(z.pos[:2]), np.asarray(z.quat)

    def inside(self, xy: np.ndarray, shrink: float = 0.0) -> np.ndarray:
        centre, q = self._zone()
        d = np.asarray(xy) - centre
        local = np.stack([rotate(quat_conj(q), (v[0], v[1], 0.0))[:2] for v in d]) if len(d) else d
        return np.all(np.abs(local) < ZONE / 2 - shrink, axis=-1)

    def score(self, sim: Backend) -> float:
        return float(self.inside(self._cubes(sim)).mean())

    def success(self, score: float) -> bool:
        return score >= SUCCESS

    # ---- oracle ------------------------------------------------------------------------------
    def oracle(self, sim: Backend) -> np.ndarray:
        """Push along a line through the zone centre that sweeps the most cubes still outside.

        Candidate lines run from each outside cube to the zone centre; a line's corridor is the
        blade's width. The push starts just behind the farthest cube under the blade and ends
        3 cm short of the centre, so the swept heap stops inside the zone.
        """
        xy = self._cubes(sim)
        centre, _ = self._zone()
        out = xy[~self.inside(xy, shrink=0.004)]
        if not len(out):
            out = xy
        best = None
        for cand in out:
            d = centre - cand
            if np.linalg.norm(d) < 1e-6:
                continue
            d = d / np.linalg.norm(d)
            rel = out - centre
            along = rel @ d  # negative: behind the centre, on the pushing side
            lateral = np.abs(rel @ np.array([-d[1], d[0]]))
            hit = (lateral < BLADE_HALF - 0.015) & (along < -ZONE / 2 + 0.01)
            count = int(hit.sum())
            if best is None or count > best[0]:
                under = (lateral < BLADE_HALF + 0.01) & (along < 0)
                start_along = float(along[under].min()) - 0.03
                best = (count, d, start_along)
        _, d, start_along = best
        (x0, x1), (y0, y1) = self.workspace.x_range, self.workspace.y_range
        start = np.clip(centre + start_along * d, [x0, y0], [x1, y1])
        end = centre - 0.03 * d
        yaw = wrap_angle(math.atan2(d[1], d[0]), math.pi)
        return np.array(
            [start[0], start[1], PUSH_Z, yaw, 0.0, 0.0, end[0], end[1], PUSH_Z, yaw, 0.0, 0.0]
        )
