"""The camera realises the ImageFrame exactly, in both backends."""

import numpy as np
import pytest

from c3dm.sim.backend import make_backend
from c3dm.sim.camera import Camera
from c3dm.sim.effectors import make_effector
from c3dm.sim.geometry import axis_quat
from c3dm.sim.scene import Body, Scene, Workspace, box_parts, table

WS = Workspace((0.5, 0.0), 0.5)
BOX = (0.03, 0.02, 0.025)  # half extents
POS = (0.43, 0.07)


def _render(backend: str, size: int, yaw: float = 0.0):
    cam = Camera(WS, size, 4)
    sim = make_backend(backend, cam)
    box = Body(
        "box",
        box_parts(*BOX),
        (0.9, 0.1, 0.1, 1),
        mass=0.0,
        pos=(*POS, 0.0),
        quat=tuple(axis_quat("z", yaw)),
    )
    sim.load(Scene(WS, [table(WS), box]), make_effector("suction"))
    sim.step(1)
    rgb, height = sim.render(size)
    sim.close()
    return cam.frame, rgb, height


def _expected_mask(frame, size):
    c = np.arange(size) + 0.5
    uu, vv = np.meshgrid(c, c)
    xy = frame.pixel_to_world(np.stack([uu, vv], -1), hr=size != frame.size)
    return (np.abs(xy[..., 0] - POS[0]) < BOX[0]) & (np.abs(xy[..., 1] - POS[1]) < BOX[1])


@pytest.mark.parametrize("size", [64, 256])
def test_footprint_matches_frame_in_both_backends(size):
    masks = {}
    for backend in ("pybullet", "mujoco"):
        frame, rgb, height = _render(backend, size)
        mask = height > 0.025
        masks[backend] = mask
        expected = _expected_mask(frame, size)
        assert np.abs(mask.astype(int) - expected).sum() <= 2 * (mask.shape[0] // 64), backend
        np.testing.assert_allclose(height[mask].mean(), 2 * BOX[2], atol=2e-3)
        assert np.all(height[~mask] < 1e-3)
        red = (rgb[..., 0] > 120) & (rgb[..., 1] < 80)
        assert np.abs(red.astype(int) - expected).sum() <= 2 * (mask.shape[0] // 64), backend
    diff = masks["pybullet"] ^ masks["mujoco"]
    assert diff.sum() <= 2 * (size // 64)


def test_low_res_footprints_within_one_pixel_rotated():
    boxes = []
    for backend in ("pybullet", "mujoco"):
        _, _, height = _render(backend, 64, yaw=0.6)
        rows, cols = np.nonzero(height > 0.025)
        boxes.append(
            np.array([rows.min(), rows.max(), cols.min(), cols.max(), rows.mean(), cols.mean()])
        )
    assert np.all(np.abs(boxes[0][:4] - boxes[1][:4]) <= 1)
    assert np.all(np.abs(boxes[0][4:] - boxes[1][4:]) <= 0.5)


def test_frame_matches_workspace_and_action_bounds():
    from c3dm.sim.tasks import TASKS, make_task

    for name in TASKS:
        task = make_task(name)
        frame = task.workspace.frame(64)
        (x0, x1), (y0, y1) = task.workspace.x_range, task.workspace.y_range
        np.testing.assert_allclose(frame.world_to_pixel([x0, y1]), [0, 0])
        np.testing.assert_allclose(frame.world_to_pixel([x1, y0]), [64, 64])
        sp = task.space
        for off in (0, 6):
            assert (sp.low[off], sp.high[off]) == (x0, x1)
            assert (sp.low[off + 1], sp.high[off + 1]) == (y0, y1)
