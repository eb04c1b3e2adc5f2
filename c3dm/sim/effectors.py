"""Floating end effectors and the motion primitives that drive them.

An effector is a :class:`~c3dm.sim.scene.Body` whose origin is the tool point (the suction
cup's rim, the spatula blade's bottom edge); its ``tag`` names the tool. Primitives move it by
linear interpolation between waypoints (paper appendix: a hover pose offset along +z above each
pick and place pose, reached before and after it), one physics step per increment.

The parallel-jaw gripper (``c3dm.sim.gripper``) is the palm body here plus two force-servoed
fingers the backends add; its primitive ``grasp_place`` approaches and retreats along the
gripper's own z axis (hover poses ``cfg.hover`` along it), so grasps and placements can be
tilted (any 6-DoF pose), and it carries parts over at ``cfg.carry_z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from c3dm.sim.backend import Backend
from c3dm.sim.geometry import pose_from_action, rotate, slerper
from c3dm.sim.gripper import CLOSED, GRIPPER, gripper_body
from c3dm.sim.scene import COLORS, Body, Part

EFFECTORS = ("suction", "spatula", "gripper")


@dataclass(frozen=True)
class MotionConfig:
    hover: float = 0.1  # hover offset above pick/place poses (m)
    speed: float = 1.0  # free-space speed (m/s)
    approach_speed: float = 0.25  # speed near contact and while pushing (m/s)
    probe: float = 0.03  # how far below the pick pose suction keeps looking for contact
    park_z: float = 0.25  # parked above the camera's clipping height (0.2 m): unseen
    park: tuple[float, float, float] = (0.5, 0.0, 0.25)  # where the effector starts
    jaw_open: float = 0.02  # gripper: open finger position (m from the tool point; task sets it)
    grip_time: float = 0.3  # gripper: seconds the fingers get to close / open
    carry_z: float = 0.25  # gripper: height of the tool point while carrying between poses
    blocked: float = 0.003  # gripper: a contact this far short of the grasp pose aborts it
    release_extra: float = 0.005  # gripper: opens this much wider to release than to grasp


def make_effector(kind: str, park=(0.5, 0.0, 0.25)) -> Body:
    if kind == "gripper":
        return gripper_body(park)
    if kind == "suction":
        parts = (
            Part("cylinder", (0.009, 0.01), (0.0, 0.0, 0.01)),
            Part("cylinder", (0.005, 0.04), (0.0, 0.0, 0.06)),
        )
        mass = 0.3
    elif kind == "spatula":
        parts = (
            Part("box", (0.004, 0.065, 0.015), (0.0, 0.0, 0.015)),
            Part("box", (0.004, 0.004, 0.04), (0.0, 0.0, 0.07)),
        )
        mass = 0.5
    else:
        raise ValueError(f"unknown effector {kind!r}; valid effectors: {', '.join(EFFECTORS)}")
    return Body(
        "effector", parts, COLORS["effector"], mass=mass, pos=tuple(park), tag=kind, friction=0.5
    )


def _hover(pos: np.ndarray, cfg: MotionConfig) -> np.ndarray:
    return pos + np.array([0.0, 0.0, cfg.hover])


def move_linear(
    sim: Backend, start, end, speed: float, stop_on_contact: bool = False, smooth: bool = False
) -> bool:
    """Interpolate the effector from pose ``start`` to ``end`` (pos, quat), one step each
    increment (``smooth``: smoothstep timing, zero speed at both ends, so a friction grasp is
    not jerked). Returns True if it stopped early on contact."""
    (p0, q0), (p1, q1) = start, end
    dist = float(np.linalg.norm(np.asarray(p1) - np.asarray(p0)))
    turn = 2 * math.acos(min(1.0, abs(float(np.dot(q0, q1))))) * 0.2  # 1 rad ~ 20 cm of travel
    n = max(1, math.ceil((dist + turn * smooth) / (speed * sim.dt)))
    delta, turn_to = np.asarray(p1) - p0, slerper(q0, q1)  # per-move constants, computed once
    for i in range(1, n + 1):
        t = i / n
        if smooth:
            t = t * t * (3 - 2 * t)
        sim.set_effector_target(p0 + t * delta, turn_to(t))
        sim.step(1)
        if stop_on_contact and sim.effector_contacts():
            return True
    return False


class Mover:
    """Tracks the commanded effector pose so consecutive moves chain without jumps."""

    def __init__(self, sim: Backend, cfg: MotionConfig, smooth: bool = False) -> None:
        self.sim, self.cfg, self.smooth = sim, cfg, smooth
        self.pose = sim.target

    def to(self, pos, quat, speed: float | None = None, stop_on_contact: bool = False) -> bool:
        target = (np.asarray(pos, float), np.asarray(quat, float))
        speed = speed or self.cfg.speed
        hit = move_linear(self.sim, self.pose, target, speed, stop_on_contact, self.smooth)
        if hit:  # stay where contact happened
            target = (self.sim.pose("effector")[0], target[1])
        self.pose = target
        return hit

    def travel(self, pos, quat) -> None:
        """A move through free space with nothing held: from the parking pose down to the first
        hover, or from the last hover up to park. Simulated like :meth:`to`; with
        ``physics="fast"`` a jump (:meth:`Backend.teleport_effector`), since it touches
        nothing on the way."""
        if self.sim.fast and self.sim.attached is None:
            self.sim.teleport_effector(pos, quat)
            self.pose = (np.asarray(pos, float), np.asarray(quat, float))
        else:
            self.to(pos, quat)

    def park(self) -> None:
        """Straight up, out of the camera's depth range, before the next observation."""
        x, y, _ = self.pose[0]
        self.travel((x, y, self.cfg.park_z), self.pose[1])


def pick_place(sim: Backend, action: np.ndarray, cfg: MotionConfig) -> dict:
    """Suction pick at ``action[:6]``, place at ``action[6:]``; returns what happened."""
    pick_pos, pick_q = pose_from_action(action[:6])
    place_pos, place_q = pose_from_action(action[6:])
    mv = Mover(sim, cfg)
    mv.travel(_hover(pick_pos, cfg), pick_q)
    hit = mv.to(pick_pos, pick_q, cfg.approach_speed, stop_on_contact=True)
    if not hit:  # keep descending a little, like a real suction approach, until contact
        hit = mv.to(
            pick_pos - np.array([0, 0, cfg.probe]),
            pick_q,
            cfg.approach_speed / 2,
            stop_on_contact=True,
        )
    grasped = sim.attach()
    mv.to(_hover(pick_pos, cfg), pick_q)
    mv.to(_hover(place_pos, cfg), place_q)
    mv.to(place_pos, place_q, cfg.approach_speed)
    sim.release()
    mv.to(_hover(place_pos, cfg), place_q)
    mv.park()
    return {"grasped": grasped, "contact": hit}


def push(sim: Backend, action: np.ndarray, cfg: MotionConfig) -> dict:
    """Spatula push from pose ``action[:6]`` to ``action[6:]`` (blade across its x axis)."""
    p0, q0 = pose_from_action(action[:6])
    p1, q1 = pose_from_action(action[6:])
    mv = Mover(sim, cfg)
    mv.travel(_hover(p0, cfg), q0)
    mv.to(p0, q0, cfg.approach_speed)
    mv.to(p1, q1, cfg.approach_speed)
    mv.to(_hover(p1, cfg), q1)
    mv.park()
    return {}


def grasp_place(sim: Backend, action: np.ndarray, cfg: MotionConfig) -> dict:
    """Parallel-jaw grasp at pose ``action[:6]``, place at ``action[6:]`` (tool-point poses).

    Path: over the pick hover at ``carry_z``, down to the hover (``cfg.hover`` along the grasp's
    approach axis, gripper +z), in to the grasp (stopping at first contact, a guarded move; a
    contact more than ``cfg.blocked`` short of the pose aborts the grasp: back out, park),
    close (force-clamped), lift straight up to ``carry_z`` (slowly for the first half hover),
    over and down to the place hover, in to the place pose along its approach axis, open (5 mm
    wider than for the grasp, so a settling part does not lean on a finger), back out to the
    place hover, park.
    """
    pick_pos, pick_q = pose_from_action(action[:6])
    place_pos, place_q = pose_from_action(action[6:])
    hover_pick = pick_pos + cfg.hover * rotate(pick_q, (0.0, 0.0, 1.0))
    hover_place = place_pos + cfg.hover * rotate(place_q, (0.0, 0.0, 1.0))
    grip_steps = max(1, int(cfg.grip_time / sim.dt))

    def above(p):
        return np.array([p[0], p[1], max(cfg.carry_z, p[2])])

    mv = Mover(sim, cfg, smooth=True)
    sim.set_jaw(cfg.jaw_open)
    mv.travel(above(hover_pick), pick_q)
    mv.to(hover_pick, pick_q)
    hit = mv.to(pick_pos, pick_q, cfg.approach_speed, stop_on_contact=True)
    if hit and np.linalg.norm(sim.pose("effector")[0] - pick_pos) > cfg.blocked:
        mv.to(hover_pick, pick_q, cfg.approach_speed)  # the approach was blocked: give up
        mv.park()
        return {"grasped": None, "contact": True, "blocked": True}
    sim.step(grip_steps // 3)  # let the driven palm catch up with its target
    sim.set_jaw(CLOSED)
    sim.step(grip_steps)
    grasped = sim.held()
    mv.to(pick_pos + [0.0, 0.0, cfg.hover / 2], pick_q, cfg.approach_speed)
    mv.to(above(pick_pos), pick_q)
    mv.to(above(hover_place), place_q)
    mv.to(hover_place, place_q)
    mv.to(place_pos, place_q, cfg.approach_speed)
    sim.step(grip_steps // 3)
    sim.set_jaw(min(GRIPPER.max_opening, cfg.jaw_open + cfg.release_extra))
    sim.step(grip_steps)
    mv.to(hover_place, place_q, cfg.approach_speed)
    mv.park()
    return {"grasped": grasped, "contact": hit, "blocked": False}


PRIMITIVES = {"pick_place": pick_place, "push": push, "grasp_place": grasp_place}
