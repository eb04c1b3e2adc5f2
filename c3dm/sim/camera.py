"""The one top-down orthographic camera, shared by both backends.

The camera sits ``height`` metres above the table centre looking straight down, with image
columns growing with +x and rows with -y, covering exactly the task's square workspace. Its
geometry is :class:`c3dm.frames.ImageFrame` (``Camera.frame``); a world point ``(x, y)`` lands on
pixel ``frame.world_to_pixel((x, y))`` in both backends (tested). Depth comes back as a *height
map*: float32 metres above the table top (z = 0).

pybullet's TinyRenderer samples pixel ``c`` at its corner rather than its centre and computes
its depth buffer as if the projection were perspective; :func:`pybullet_matrices` and
:func:`pybullet_height` undo both (measured, see ``tests/c3dm/sim/test_sim_camera.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from c3dm.frames import ImageFrame
from c3dm.sim.scene import Workspace


@dataclass(frozen=True)
class Camera:
    workspace: Workspace
    size: int = 64
    hr_factor: int = 4
    height: float = 1.0
    near: float = 0.8  # sees z in [-0.2, 0.2]: the effector parked above 0.2 m is clipped away
    far: float = 1.2

    def __post_init__(self) -> None:
        if self.size < 8 or self.hr_factor < 1:
            raise ValueError("Camera: size must be >= 8 and hr_factor >= 1")

    @property
    def frame(self) -> ImageFrame:
        return self.workspace.frame(self.size, self.hr_factor)

    @property
    def hr_size(self) -> int:
        return self.size * self.hr_factor

    @property
    def eye(self) -> tuple[float, float, float]:
        cx, cy = self.workspace.centre
        return (cx, cy, self.height)


def pybullet_matrices(cam: Camera, size: int) -> tuple[list[float], list[float]]:
    """(view, projection) matrices, column-major lists, for ``getCameraImage`` at ``size`` px."""
    cx, cy, h = cam.eye
    view = np.array([[1, 0, 0, -cx], [0, 1, 0, -cy], [0, 0, 1, -h], [0, 0, 0, 1]], float)
    half = cam.workspace.side / 2
    shift = 0.5 * cam.workspace.side / size  # TinyRenderer samples pixel corners: move half a px
    left, right = -half + shift, half + shift
    bottom, top = -half + shift, half + shift
    n, f = cam.near, cam.far
    proj = np.array(
        [
            [2 / (right - left), 0, 0, -(right + left) / (right - left)],
            [0, 2 / (top - bottom), 0, -(top + bottom) / (top - bottom)],
            [0, 0, -2 / (f - n), -(f + n) / (f - n)],
            [0, 0, 0, 1],
        ]
    )
    return view.T.flatten().tolist(), proj.T.flatten().tolist()


def pybullet_height(cam: Camera, depth_buffer: np.ndarray) -> np.ndarray:
    """TinyRenderer depth buffer -> height above the table (float32 metres).

    With an orthographic matrix the renderer still divides by the eye depth ``e``, giving
    ``d = 1/2 + 1/(f-n) - (f+n) / (2 (f-n) e)``; solved for ``e`` here.
    """
    n, f = cam.near, cam.far
    d = np.asarray(depth_buffer, np.float64)
    eye_depth = (f + n) / ((f - n) * (1.0 - 2.0 * d) + 2.0)
    return np.clip(cam.height - eye_depth, 0.0, None).astype(np.float32)


def mujoco_camera_xml(cam: Camera, name: str = "top") -> str:
    """The MJCF ``<camera>``: orthographic, ``fovy`` = view height in metres (MuJoCo >= 3)."""
    x, y, z = cam.eye
    return (
        f'<camera name="{name}" pos="{x} {y} {z}" xyaxes="1 0 0 0 1 0" '
        f'projection="orthographic" fovy="{cam.workspace.side}"/>'
    )


def mujoco_height(cam: Camera, depth: np.ndarray) -> np.ndarray:
    """MuJoCo's depth (metres along the optical axis) -> height above the table."""
    return np.clip(cam.height - np.asarray(depth, np.float64), 0.0, None).astype(np.float32)
