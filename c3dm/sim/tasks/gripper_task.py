"""Shared base of the parallel-jaw precision tasks (kitting-part, hang-cup, two-part-assembly).

Single-shot episodes (``max_steps = 1``: one observation, one grasp-and-place action, as in the
paper's demonstrations). Distractor sets as in place-red-in-green: ``seen`` (blocks and upright
cylinders in the training palette), ``unseen`` (place-red-in-green's unseen shapes and colours),
``mix`` (50/50 per distractor) and ``none``. Poses are drawn so that no two bodies' discs overlap
and the gripper's approach corridors (extra discs a task adds) stay clear.

``pick_tolerance`` = (metres, degrees): how far a grasp may be off the oracle's and still
succeed, stated per task and checked by the tests; the oracle reads the simulated state and adds
no noise, so it stays within it.

``form`` (``strict`` | ``paper``, the catalogue's ``TaskInfo.forms``): the task's geometry;
``distractors`` left out takes the form's default set (the paper's table: none in hang-cup's
and two-part-assembly's paper forms).
"""

from __future__ import annotations

import math

import numpy as np

from c3dm.frames import ActionSpace
from c3dm.sim.geometry import axis_quat, quat_mul, rotate, wrap_angle
from c3dm.sim.scene import (
    COLORS,
    SEEN_COLORS,
    UNSEEN_COLORS,
    Body,
    Part,
    Scene,
    Workspace,
    box_parts,
    sample_xy,
    table,
)
from c3dm.sim.tasks.base import Task, check_choice
from c3dm.sim.tasks.place_red_in_green import DISTRACTOR_SETS, _unseen_shape
from c3dm.vocab import task_info

PI = math.pi


def clutter(rng: np.random.Generator, i: int, unseen: bool) -> Body:
    """One distractor: seen = block or upright cylinder, training colours; unseen = PRG's."""
    if unseen:
        colour = UNSEEN_COLORS[int(rng.integers(len(UNSEEN_COLORS)))]
        kind, parts = _unseen_shape(rng)
    else:
        colour = SEEN_COLORS[int(rng.integers(len(SEEN_COLORS)))]
        if rng.random() < 0.5:
            kind, h = "block", float(rng.uniform(0.01, 0.02))
            parts = box_parts(float(rng.uniform(0.01, 0.02)), float(rng.uniform(0.01, 0.02)), h)
        else:
            kind, r, h = "cylinder", float(rng.uniform(0.01, 0.02)), float(rng.uniform(0.01, 0.02))
            parts = (Part("cylinder", (r, h), (0.0, 0.0, h)),)
    return Body(f"distractor_{i}", parts, COLORS[colour], mass=0.05, tag=f"distractor:{kind}")


def pose_space(ws: Workspace, z: tuple[float, float], rz, rx, ry, place_rz) -> ActionSpace:
    """12-D bounds: x/y = workspace, ``z`` for both poses, yaw ranges periodic.

    ``rz``/``place_rz`` = (low, high) periodic; ``rx``/``ry`` = ((pick lo, hi), (place lo, hi)).
    """
    (x0, x1), (y0, y1) = ws.x_range, ws.y_range
    lo = (x0, y0, z[0], rz[0], rx[0][0], ry[0][0], x0, y0, z[0], place_rz[0], rx[1][0], ry[1][0])
    hi = (x1, y1, z[1], rz[1], rx[0][1], ry[0][1], x1, y1, z[1], place_rz[1], rx[1][1], ry[1][1])
    per = (False, False, False, True, False, False) * 2
    return ActionSpace(lo, hi, per)


def world_point(pose: tuple[np.ndarray, np.ndarray], local) -> np.ndarray:
    return np.asarray(pose[0]) + rotate(pose[1], local)


def yaw_error(a: float, b: float) -> float:
    return abs(wrap_angle(a - b, 2 * PI))


class GripperTask(Task):
    primitive = "grasp_place"
    effector = "gripper"
    max_steps = 1
    workspace = Workspace((0.5, 0.0), 0.5)
    jaw_open = 0.02  # open finger position (m from the tool point)
    settle_time = 0.8  # seconds the scene may settle after the action before scoring
    pick_tolerance = (0.005, 10.0)
    default_distractors = (2, 5)

    def __init__(self, distractors: str | None = None,
                 n_distractors: tuple[int, int] | None = None, form: str | None = None):
        super().__init__()
        info = task_info(self.name)
        self.form = info.form(form).name
        distractors = info.form(form).distractors if distractors is None else distractors
        check_choice("distractor set", distractors, DISTRACTOR_SETS)
        self.distractors = distractors
        self.n_distractors = tuple(int(v) for v in (n_distractors or self.default_distractors))

    @property
    def options(self) -> dict:
        default = self.form == task_info(self.name).form().name  # recorded as before forms
        return {"distractors": self.distractors, **({} if default else {"form": self.form})}

    # ---- scene helpers -------------------------------------------------------------------------
    def new_scene(self) -> tuple[Scene, list[tuple[float, float, float]]]:
        return Scene(self.workspace, [table(self.workspace)]), []

    def put(
        self,
        scene: Scene,
        rng: np.random.Generator,
        body: Body,
        placed: list,
        margin: float = 0.015,
        yaw: float | None = None,
        radius: float | None = None,
    ) -> bool:
        """Pose ``body`` at a free spot (random yaw unless given) and add it to the scene."""
        r = radius or body.radius_xy()
        xy = sample_xy(rng, self.workspace, r, placed, margin)
        if xy is None:
            return False
        placed.append((*xy, r))
        body.pos = (xy[0], xy[1], 0.0)
        yaw = float(rng.uniform(-PI, PI)) if yaw is None else yaw
        body.quat = tuple(quat_mul(axis_quat("z", yaw), body.quat))
        scene.bodies.append(body)
        return True

    def add_distractors(self, scene: Scene, rng: np.random.Generator, placed: list) -> None:
        lo, hi = self.n_distractors
        n = 0 if self.distractors == "none" else int(rng.integers(lo, hi + 1))
        for i in range(n):
            unseen = {"seen": False, "unseen": True}.get(self.distractors, rng.random() < 0.5)
            self.put(scene, rng, clutter(rng, i, bool(unseen)), placed)

    def sample_scene(self, rng: np.random.Generator) -> Scene:
        """Retry the task's layout until every required body found room."""
        for _ in range(50):
            scene = self.layout(rng)
            if scene is not None:
                self.scene = scene
                return scene
        raise RuntimeError(f"{self.name}: no collision-free layout found")

    def layout(self, rng: np.random.Generator) -> Scene | None:
        raise NotImplementedError
