"""The interface both physics backends implement, and the registry that picks one by name.

A backend builds a :class:`~c3dm.sim.scene.Scene` plus a floating end effector, steps physics,
reports body poses, drives the effector towards a target pose each step, welds a body to the
effector (suction), servoes the fingers of the parallel-jaw gripper (force-limited, no weld) and
renders the top-down camera. Everything above it (motion primitives,
tasks, envs) is simulator-neutral. Poses are ``(position (3,), quaternion (w, x, y, z))`` of the
body's *origin* (not its centre of mass).
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod

import numpy as np

from c3dm.sim.camera import Camera
from c3dm.sim.scene import Body, Scene
from c3dm.vocab import PHYSICS  # with the other run vocabularies (a RunSpec field)

BACKENDS = {
    "pybullet": "c3dm.sim.pybullet_backend:PybulletBackend",
    "mujoco": "c3dm.sim.mujoco_backend:MujocoBackend",
}
# Physics settings, a named option of every env (``SimEnv(physics=...)``):
# * ``reference``: the settings every recorded result so far used (the default).
# * ``fast``: the same scene and solver, cheaper: the table collides as a plane at its top
#   face (box-on-plane contacts instead of box-on-box; it still renders as the box), and
#   resting bodies cost less (pybullet: maximal-coordinate rigid bodies instead of
#   one-link multibodies; MuJoCo: its sleeping of resting bodies). Trajectories differ
#   from ``reference`` (not bit for bit); oracle success rates are measured in the bench.
#   The effector's free-space moves (from its parking pose to the first hover, and back up
#   to park with nothing held) are jumps, not simulated (``Mover.travel``): they touch
#   nothing, and they were a quarter of sweeping-piles' steps.


def check_backend(name: str) -> str:
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; valid backends: {', '.join(BACKENDS)}")
    return name


def check_physics(name: str) -> str:
    if name not in PHYSICS:
        raise ValueError(f"unknown physics {name!r}; valid physics settings: {', '.join(PHYSICS)}")
    return name


def make_backend(name: str, camera: Camera, physics: str = "reference") -> Backend:
    module, cls = BACKENDS[check_backend(name)].split(":")
    return getattr(importlib.import_module(module), cls)(camera, physics=check_physics(physics))


def part_volumes(body: Body) -> np.ndarray:
    vols = []
    for p in body.parts:
        if p.kind == "box":
            vols.append(8 * p.size[0] * p.size[1] * p.size[2])
        elif p.kind == "sphere":
            vols.append(4 / 3 * np.pi * p.size[0] ** 3)
        elif p.kind == "cylinder":
            vols.append(np.pi * p.size[0] ** 2 * 2 * p.size[1])
        else:
            r, h = p.size
            vols.append(np.pi * r * r * 2 * h + 4 / 3 * np.pi * r**3)
    return np.asarray(vols)


def centre_of_mass(body: Body) -> np.ndarray:
    """Volume-weighted centre of the parts, in the body frame (uniform density)."""
    v = part_volumes(body)
    return (v[:, None] * np.array([p.pos for p in body.parts])).sum(0) / v.sum()


class Backend(ABC):
    """One physics world. ``load`` builds a scene; everything else acts on the loaded one."""

    name: str = ""
    dt: float = 1 / 240

    def __init__(self, camera: Camera, physics: str = "reference") -> None:
        self.camera = camera
        self.physics = check_physics(physics)
        self.fast = physics == "fast"
        self.scene: Scene | None = None
        self.attached: str | None = None
        self.target = (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))

    @abstractmethod
    def load(self, scene: Scene, effector: Body) -> None:
        """Build ``scene`` from scratch plus the floating ``effector`` (tag says which tool)."""

    @abstractmethod
    def step(self, n: int = 1) -> None:
        """Advance physics ``n`` steps of ``dt`` seconds, driving the effector to its target."""

    @abstractmethod
    def pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Origin pose of body ``name`` (or ``"effector"``)."""

    @abstractmethod
    def set_pose(self, name: str, pos, quat) -> None:
        """Teleport body ``name`` (velocity zeroed); for tests and scripted setups."""

    def set_effector_target(self, pos, quat) -> None:
        """Where the effector goes during the next steps (it follows within one step)."""
        self.target = (np.asarray(pos, float).copy(), np.asarray(quat, float).copy())
        self._drive_effector(*self.target)

    @abstractmethod
    def _drive_effector(self, pos, quat) -> None: ...

    def teleport_effector(self, pos, quat) -> None:
        """Put the effector (and its fingers) at a pose at once, at rest, its target there
        too: ``physics="fast"``'s free-space moves (:meth:`c3dm.sim.effectors.Mover.travel`)."""
        self._place_effector(np.asarray(pos, float), np.asarray(quat, float))
        self.set_effector_target(pos, quat)

    @abstractmethod
    def _place_effector(self, pos, quat) -> None: ...

    @abstractmethod
    def effector_contacts(self) -> set[str]:
        """Names of scene bodies touching the effector now."""

    @abstractmethod
    def _weld(self, name: str) -> None: ...

    @abstractmethod
    def _unweld(self) -> None: ...

    @abstractmethod
    def max_speed(self) -> float:
        """Largest linear speed (m/s) of any dynamic scene body: the settling test."""

    @abstractmethod
    def render(
        self, size: int, rgb: bool = True, depth: bool = True
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Top-down view at ``size`` x ``size``: RGB uint8 (s, s, 3), height float32 (s, s);
        ``rgb=False`` / ``depth=False``: that one may be skipped (None)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        pass

    # ---- parallel-jaw gripper (effector tag "gripper"; see c3dm.sim.gripper) -----------------
    def set_jaw(self, q: float) -> None:
        """Servo target of both fingers: distance (m) from the tool point to each inner face."""
        raise NotImplementedError(f"{self.name}: the loaded effector has no jaw")

    def jaw(self) -> np.ndarray:
        """Current finger joint values (2,): finger 0 (+y), finger 1 (-y), metres."""
        raise NotImplementedError(f"{self.name}: the loaded effector has no jaw")

    def finger_contacts(self) -> tuple[set[str], set[str]]:
        """Scene bodies touching finger 0 and finger 1 now."""
        raise NotImplementedError(f"{self.name}: the loaded effector has no jaw")

    def held(self) -> str | None:
        """The dynamic body both fingers touch (a friction grasp), if any."""
        a, b = self.finger_contacts()
        both = sorted(n for n in a & b if not self.scene.body(n).fixed)
        return both[0] if both else None

    # ---- suction: attach only on contact, drop on release ------------------------------------
    def attach(self) -> str | None:
        """Weld the body the effector touches (if any) at its current relative pose."""
        if self.attached is not None:
            return self.attached
        touching = sorted(n for n in self.effector_contacts() if not self.scene.body(n).fixed)
        if not touching:
            return None
        self._weld(touching[0])
        self.attached = touching[0]
        return self.attached

    def release(self) -> None:
        if self.attached is not None:
            self._unweld()
            self.attached = None

    def poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        return {b.name: self.pose(b.name) for b in self.scene.bodies if not b.fixed}

    def settle(self, max_time: float = 1.0, speed: float = 4e-3) -> None:
        """Step until every dynamic body moves slower than ``speed`` m/s, at most ``max_time``."""
        chunk = max(1, int(0.05 / self.dt))
        for _ in range(max(1, int(max_time / self.dt / chunk))):
            self.step(chunk)
            if self.max_speed() < speed:
                break
