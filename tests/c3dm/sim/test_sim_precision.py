"""The precision tasks: pick tolerances, the kit's place test, gymnasium contract, determinism."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import c3dm.sim  # noqa: F401  (registers the env ids)
from c3dm.sim import make_env

BACKENDS = ["pybullet", "mujoco"]
TASKS = ["kitting-part", "hang-cup", "two-part-assembly"]
SMALL = {"distractors": "seen", "n_distractors": (1, 2)}
MAIN = {"kitting-part": "base", "hang-cup": "cup", "two-part-assembly": "hanger"}  # the moved part


def _closing_axis(rz: float, rx: float = 0.0, ry: float = 0.0) -> np.ndarray:
    """The gripper's y axis (the jaw's closing direction) for Euler z-x-y angles."""
    from c3dm.sim.geometry import euler_zxy_to_quat, rotate

    return rotate(euler_zxy_to_quat(rz, rx, ry), (0.0, 1.0, 0.0))


def _run(env, seed: int, pick_offset=(0, 0, 0), place_offset=(0, 0, 0)) -> dict:
    env.reset(seed=seed)
    a = env.oracle_action()
    a[0:3] += pick_offset
    a[6:9] += place_offset
    return env.step(a)[4]


@pytest.fixture(scope="module", params=BACKENDS)
def kitting(request):
    env = make_env("kitting-part", backend=request.param, image_size=16, distractors="none")
    yield env
    env.close()


@pytest.fixture(scope="module", params=BACKENDS)
def hang(request):
    env = make_env("hang-cup", backend=request.param, image_size=16, distractors="none")
    yield env
    env.close()


def test_kitting_grasp_1cm_off_the_slot_fails_within_tolerance_passes(kitting):
    env = kitting
    env.reset(seed=3)
    y = _closing_axis(env.oracle_action()[3])
    tol = env.task.pick_tolerance[0]
    assert _run(env, 3, pick_offset=0.6 * tol * y)["success"]  # inside the stated tolerance
    off = _run(env, 3, pick_offset=0.01 * y)  # a finger lands on an ear of the slotted boss
    assert off["grasped"] is None and not off["success"]


def test_kitting_place_3cm_off_fails_inside_passes(kitting):
    env = kitting
    assert _run(env, 4, place_offset=(0.002, -0.002, 0.0))["success"]
    info = _run(env, 4, place_offset=(0.03, 0.0, 0.0))
    d, _ = env.task.errors(env.sim)
    assert not info["success"] and not env.task.seated(env.sim) and d > 0.02


def test_hang_cup_grasp_1cm_off_the_handle_fails(hang):
    env = hang
    env.reset(seed=5)
    a = env.oracle_action()
    y = _closing_axis(*a[3:6])  # radial: across the handle's outer bar
    tol = env.task.pick_tolerance[0]
    assert _run(env, 5, pick_offset=0.6 * tol * y)["success"]
    for sign in (1, -1):  # either way a finger meets the end of the bar instead of the hole
        info = _run(env, 5, pick_offset=sign * 0.01 * y)
        assert not info["success"] and info["grasped"] is None


def test_hang_cup_success_is_physical(hang):
    env = hang
    info = _run(env, 6)
    assert info["success"] and env.task.threaded(env.sim) and env.task.lowest(env.sim) > 0.01
    info = _run(env, 6, place_offset=(0.0, 0.0, -0.06))  # released 6 cm low: not on the hook
    assert not info["success"]


@pytest.mark.parametrize("backend", BACKENDS)
def test_assembly_pin_in_hole_and_off(backend):
    env = make_env("two-part-assembly", backend=backend, image_size=16, distractors="none")
    try:
        info = _run(env, 2)
        lateral, depth = env.task.errors(env.sim)
        assert info["success"] and lateral < 0.002 and depth > 0.015
        info = _run(env, 2, place_offset=(0.008, 0.0, 0.0))  # pin lands on the boss
        assert not info["success"]
    finally:
        env.close()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("task", TASKS)
def test_check_env(task, backend):
    # single-shot by default; the checker insists that one step does not truncate
    env = make_env(task, backend=backend, image_size=16, max_steps=2, **SMALL)
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("task", TASKS)
def test_determinism_and_oracle(task, backend):
    env = make_env(task, backend=backend, image_size=16, observation="depth", **SMALL)
    try:
        outs = []
        for seed in (11, 11, 12):
            obs, _ = env.reset(seed=seed)
            action = env.oracle_action()
            assert env.action_space.contains(action.astype(np.float32))
            obs2, reward, terminated, _, info = env.step(action)
            pose = env.sim.pose(MAIN[task])[0]
            outs.append((obs["image_hr"], action, obs2["depth_hr"], reward, pose))
            assert info["success"] and terminated and reward == 1.0
        a, b, c = outs
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
        assert not np.array_equal(a[0], c[0])
    finally:
        env.close()


@pytest.mark.parametrize(
    "env_id", ["c3dm/KittingPart-v0", "c3dm/HangCup-v0", "c3dm/TwoPartAssembly-v0"]
)
def test_registered(env_id):
    env = gym.make(env_id, backend="mujoco", image_size=16, distractors="unseen")
    obs, _ = env.reset(seed=1)
    assert obs["image"].shape == (16, 16, 3) and obs["depth_hr"].shape == (64, 64, 1)
    assert any(b.tag.startswith("distractor") for b in env.unwrapped.task.scene.bodies)
    env.close()


def test_yaw_conventions_and_bounds():
    from c3dm.sim.tasks import make_task

    pi = math.pi
    k, h, t = (make_task(n) for n in TASKS)
    # kitting (task version 2): the pick yaw is the base's own, over 2 pi, so the place yaw
    # is the kit's (which fits one way only)
    assert (k.space.low[3], k.space.high[3], k.space.periodic[3]) == (-pi, pi, True)
    assert (k.space.low[9], k.space.high[9]) == (-pi, pi)
    assert (h.space.low[3], h.space.high[3]) == (-pi, pi)  # the cup is not symmetric
    assert h.space.low[5] == h.space.high[5] == pi / 2  # horizontal grasp
    assert h.space.low[10] < 0 < h.space.high[11]  # tilted place
    assert t.space.low[4:6] == (0.0, 0.0) and t.space.high[4:6] == (0.0, 0.0)
    with pytest.raises(ValueError, match="valid distractor sets: seen, unseen, mix, none"):
        make_task("hang-cup", distractors="many")


# paper forms (docs/tasks.md): (stage, gripper axis, offset inside the paper tolerance, one
# clearly outside), cheap cases of the measured table; the strict form fails the inside one
PAPER_CASES = {
    "kitting-part": ("pick", "y", 0.015, 0.03),  # the paper's 2 cm; strict fails at 8 mm
    "hang-cup": ("pick", "y", 0.008, 0.015),  # 1 cm; strict fails at 8 mm
    "two-part-assembly": ("place", "y", 0.004, 0.008),  # 5 mm; strict fails at 4 mm
}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("task", TASKS)
def test_paper_form_oracle_and_its_tolerance(task, backend):
    from c3dm.sim.check import offset_action

    stage, axis, inside, outside = PAPER_CASES[task]
    env = make_env(task, backend=backend, views=(), form="paper", n_distractors=(1, 2))
    try:
        default = {"kitting-part": "seen"}.get(task, "none")  # the paper's task table
        assert env.task.options == {"distractors": default, "form": "paper"}
        seed = 7
        assert _run(env, seed)["success"]
        for d, ok in ((inside, True), (-inside, True), (outside, False)):
            env.reset(seed=seed)
            info = env.step(offset_action(env.oracle_action(), stage, axis, d))[4]
            assert info["success"] == ok, (d, info)
    finally:
        env.close()


def test_offset_action_moves_along_the_gripper_axes_and_forms_are_checked():
    from c3dm.episodes import make_episodes
    from c3dm.sim.check import offset_action

    a = np.zeros(12)
    a[3] = math.pi / 2  # top-down, yaw 90 degrees: closing axis = world -x
    np.testing.assert_allclose(offset_action(a, "pick", "y", 0.01)[:3], (-0.01, 0.0, 0.0),
                               atol=1e-12)
    np.testing.assert_allclose(offset_action(a, "place", "z", 0.01)[6:9], (0.0, 0.0, 0.01))
    b = a.copy()
    b[9:12] = (0.3, -0.9, 0.8)  # a tilted place (hang-cup's): "up" is the world's vertical
    np.testing.assert_allclose(offset_action(b, "place", "up", 0.01)[6:9], (0.0, 0.0, 0.01))
    np.testing.assert_array_equal(offset_action(b, "place", "up", 0.01)[:6], b[:6])
    with pytest.raises(ValueError, match="x, y, z, up"):
        offset_action(a, "place", "down", 0.01)
    with pytest.raises(ValueError, match="valid forms: strict, paper"):
        make_episodes("hang-cup", form="loose")
    with pytest.raises(ValueError, match="valid forms"):
        make_episodes("place-red-in-green", form="paper")
