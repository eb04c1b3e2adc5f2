"""The parallel-jaw gripper holds by friction alone, with a bounded force (real physics)."""

import numpy as np
import pytest

from c3dm.sim.backend import make_backend
from c3dm.sim.camera import Camera
from c3dm.sim.effectors import MotionConfig, Mover, make_effector
from c3dm.sim.geometry import axis_quat, yaw_of
from c3dm.sim.gripper import CLOSED, GRIPPER
from c3dm.sim.scene import Body, Scene, Workspace, box_parts, table

WS = Workspace((0.5, 0.0), 0.5)
Q = np.array([1.0, 0.0, 0.0, 0.0])


def _servo_forces(sim) -> np.ndarray:
    if sim.name == "mujoco":
        return np.abs(sim.data.actuator_force[:2])
    states = sim.client.getJointStates(sim.ids["effector"], [0, 1])
    return np.abs([st[3] for st in states])


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
def test_gripper_holds_through_lift_and_turn_then_drops(backend):
    sim = make_backend(backend, Camera(WS, 16))
    part = Body(
        "part", box_parts(0.03, 0.012, 0.02), (1, 0, 0, 1), mass=0.1, pos=(0.5, 0.05, 0.0)
    )
    sim.load(Scene(WS, [table(WS), part]), make_effector("gripper"))
    sim.settle(0.3)
    mv = Mover(sim, MotionConfig(), smooth=True)
    grasp = np.array([0.5, 0.05, 0.025])
    sim.set_jaw(0.02)
    mv.to(grasp + [0, 0, 0.1], Q)
    mv.to(grasp, Q, speed=0.25)
    sim.step(40)
    assert sim.held() is None  # open fingers straddle the part without touching it
    sim.set_jaw(CLOSED)
    sim.step(70)
    assert sim.held() == "part" and sim.attached is None  # a friction grasp, no weld
    assert np.all(_servo_forces(sim) <= GRIPPER.force + 1e-6)
    mv.to(grasp + [0, 0, 0.1], Q, speed=0.5)
    mv.to(grasp + [0.05, 0, 0.1], axis_quat("z", np.pi / 2), speed=0.5)  # 90 degree wrist turn
    sim.step(60)
    pos, q = sim.pose("part")
    assert sim.held() == "part" and pos[2] > 0.09  # lifted 10 cm with the jaw
    np.testing.assert_allclose(pos[:2], [0.55, 0.05], atol=0.006)
    assert abs(yaw_of(q) - np.pi / 2) < np.radians(3)  # turned with the wrist
    assert np.all(_servo_forces(sim) <= GRIPPER.force + 1e-6)
    sim.set_jaw(0.02)
    sim.settle(1.0)
    assert sim.held() is None and sim.pose("part")[0][2] < 0.005  # dropped onto the table
    sim.close()


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
def test_closing_on_air_grasps_nothing(backend):
    sim = make_backend(backend, Camera(WS, 16))
    part = Body("part", box_parts(0.02, 0.02, 0.02), (1, 0, 0, 1), mass=0.1, pos=(0.5, 0.1, 0))
    sim.load(Scene(WS, [table(WS), part]), make_effector("gripper"))
    mv = Mover(sim, MotionConfig(), smooth=True)
    mv.to((0.5, -0.05, 0.03), Q)
    sim.set_jaw(CLOSED)
    sim.step(70)
    assert sim.held() is None and sim.jaw().max() < 0.0  # fingers closed past each other
    sim.close()
