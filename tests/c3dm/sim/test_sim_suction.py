"""Suction attaches only on contact and drops on release (real physics, both backends)."""

import numpy as np
import pytest

from c3dm.sim.backend import make_backend
from c3dm.sim.camera import Camera
from c3dm.sim.effectors import MotionConfig, Mover, make_effector
from c3dm.sim.scene import Body, Scene, Workspace, box_parts, table

WS = Workspace((0.5, 0.0), 0.5)
Q = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
def test_suction_needs_contact_and_releases(backend):
    sim = make_backend(backend, Camera(WS, 16))
    block = Body(
        "block", box_parts(0.02, 0.02, 0.02), (1, 0, 0, 1), mass=0.05, pos=(0.5, 0.05, 0.0)
    )
    sim.load(Scene(WS, [table(WS), block]), make_effector("suction"))
    sim.settle(0.3)
    mv = Mover(sim, MotionConfig())
    top = np.array([0.5, 0.05, 0.04])
    mv.to(top + [0, 0, 0.01], Q)  # 1 cm above the block: no contact
    sim.step(20)
    assert sim.effector_contacts() == set()
    assert sim.attach() is None and sim.attached is None
    mv.to(top + [0, 0, 0.1], Q)
    assert sim.pose("block")[0][2] < 0.005  # still on the table
    assert mv.to(top - [0, 0, 0.02], Q, speed=0.1, stop_on_contact=True)
    assert sim.attach() == "block"
    mv.to(top + [0, 0, 0.1], Q)
    sim.step(30)
    assert sim.pose("block")[0][2] > 0.08  # lifted with the cup
    sim.release()
    assert sim.attached is None
    sim.settle(1.0)
    assert sim.pose("block")[0][2] < 0.01  # dropped back onto the table
    sim.close()
