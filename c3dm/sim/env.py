"""Gymnasium environments over (task, backend): one class, one registration per task.

Observation (a dict): ``image`` (s, s, 3) uint8 RGB, or (s, s, 1) float32 height map when
``observation="depth"``; ``image_hr`` the same at ``hr_factor`` times the size; ``depth`` and
``depth_hr`` the height maps (float32 metres above the table), always present. Images are
rendered once at high resolution; the low-resolution ones are its area average, so both show
the same geometry (``frame`` = :class:`c3dm.frames.ImageFrame`). Action: ``Box(12,)`` in world
units (``c3dm.frames`` layout); periodic yaw dims are wrapped, the rest clipped to the task's
``ActionSpace``. ``info``: ``score`` (task metric), ``success``, ``steps``.

``views`` (a named option; default all four keys) picks the observation keys rendered: the
others are left out of the observation and its space, and nothing is rendered for them (an
oracle run that reads no image passes ``views=()`` and renders nothing). What the task computes
does not depend on it. ``physics`` (a named option, default ``"reference"``): the simulator
settings, ``c3dm.sim.backend.PHYSICS``; ``"fast"`` changes trajectories (see there).
``depth_noise`` (a named option, default ``"none"``; only with ``observation="depth"``): a
depth-sensor noise model (:mod:`c3dm.sim.depth_noise`) applied to every height-map view
(``image``, ``image_hr``, ``depth``, ``depth_hr``), drawn from a generator seeded by the
episode's seed alone, so an episode's noisy observations are reproducible and its scene is
the clean one's. ``observe_last`` (a named option, default ``True``): with ``False`` the
observation returned with ``terminated`` or ``truncated`` is all zeros, not rendered, for the
pipelines that never read it (evaluation and demonstration recording: one render fewer an
episode); everything else is the same.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import gymnasium as gym
import numpy as np

from c3dm.sim.backend import check_backend, make_backend
from c3dm.sim.camera import Camera
from c3dm.sim.depth_noise import check_model, episode_rng, noisy_views
from c3dm.sim.effectors import PRIMITIVES, MotionConfig, make_effector
from c3dm.sim.tasks import make_task
from c3dm.sim.tasks.base import check_choice
from c3dm.vocab import OBSERVATIONS

# the observation keys an env can render (SimEnv(views=...)); every one by default
VIEWS = ("image", "image_hr", "depth", "depth_hr")
ENV_IDS = {
    "place-red-in-green": "c3dm/PlaceRedInGreen-v0",
    "sweeping-piles": "c3dm/SweepingPiles-v0",
    "kitting-part": "c3dm/KittingPart-v0",
    "hang-cup": "c3dm/HangCup-v0",
    "two-part-assembly": "c3dm/TwoPartAssembly-v0",
}
MAX_HEIGHT = 1.0


def check_seed(seed) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"invalid seed {seed!r}; valid seeds: integers >= 0 (or None)")
    return int(seed)


class SimEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        task: str = "place-red-in-green",
        backend: str = "pybullet",
        observation: str = "rgb",
        image_size: int = 64,
        hr_factor: int = 4,
        max_steps: int | None = None,
        render_mode: str | None = None,
        motion: MotionConfig | None = None,
        views: tuple[str, ...] | None = None,
        physics: str = "reference",
        depth_noise: str = "none",
        observe_last: bool = True,
        **task_options,
    ) -> None:
        check_choice("observation", observation, OBSERVATIONS)
        check_model(depth_noise)
        if depth_noise != "none" and observation != "depth":
            raise ValueError(f"depth_noise {depth_noise!r} applies only to "
                             f"observation='depth', got observation={observation!r}")
        self.depth_noise, self.observe_last = depth_noise, bool(observe_last)
        self._noise_rng = episode_rng(None)
        self.views = VIEWS if views is None else tuple(dict.fromkeys(views))
        for v in self.views:
            check_choice("view", v, VIEWS)
        check_backend(backend)
        if render_mode is not None:
            check_choice("render mode", render_mode, self.metadata["render_modes"])
        self.task = make_task(task, **task_options)
        self.backend_name, self.observation, self.render_mode = backend, observation, render_mode
        self.max_steps = int(max_steps or self.task.max_steps)
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
        self.camera = Camera(self.task.workspace, int(image_size), int(hr_factor))
        self.frame = self.camera.frame
        self.space = self.task.space
        self.motion = replace(motion or MotionConfig(), jaw_open=self.task.jaw_open)
        self.physics = physics
        self.sim = make_backend(backend, self.camera, physics)
        s, hs = self.camera.size, self.camera.hr_size
        img = (
            (lambda n: gym.spaces.Box(0, 255, (n, n, 3), np.uint8))
            if observation == "rgb"
            else (lambda n: gym.spaces.Box(0.0, MAX_HEIGHT, (n, n, 1), np.float32))
        )
        hmap = lambda n: gym.spaces.Box(0.0, MAX_HEIGHT, (n, n, 1), np.float32)  # noqa: E731
        spaces = {"image": img(s), "image_hr": img(hs), "depth": hmap(s), "depth_hr": hmap(hs)}
        self.observation_space = gym.spaces.Dict({k: spaces[k] for k in self.views})
        self.action_space = gym.spaces.Box(
            np.asarray(self.space.low, np.float32),
            np.asarray(self.space.high, np.float32),
            (12,),
            np.float32,
        )
        self.steps, self.last_score, self.seed_used = 0, 0.0, None
        self._obs = None

    # ---- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        super().reset(seed=seed)
        self.seed_used = seed
        self._noise_rng = episode_rng(seed)
        scene = self.task.sample_scene(self.np_random)
        self.sim.load(scene, make_effector(self.task.effector, self.motion.park))
        self.sim.settle(0.3)
        self.steps, self.last_score = 0, self.task.score(self.sim)
        self._obs = self._observe()
        return self._obs, self._info()

    def step(self, action):
        if self.sim.scene is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, np.float64).reshape(-1)
        if a.shape != (12,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 12 finite numbers, got shape {np.shape(action)}")
        a = self.clip_action(a)
        result = PRIMITIVES[self.task.primitive](self.sim, a, self.motion)
        self.sim.settle(self.task.settle_time)
        score = self.task.score(self.sim)
        reward = score - self.last_score if self.task.primitive == "push" else score
        self.last_score, self.steps = score, self.steps + 1
        terminated = bool(self.task.done(score))
        truncated = bool(not terminated and self.steps >= self.max_steps)
        if self.observe_last or not (terminated or truncated):
            self._obs = self._observe()
        else:  # nobody reads it (observe_last=False): zeros of the right shapes
            self._obs = {k: np.zeros(sp.shape, sp.dtype)
                         for k, sp in self.observation_space.spaces.items()}
        return self._obs, float(reward), terminated, truncated, self._info(**result)

    def render(self):
        return (
            None
            if self._obs is None or self.render_mode is None
            else self.sim.render(self.camera.hr_size, depth=False)[0]
        )

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()

    # ---- helpers -----------------------------------------------------------------------------
    def clip_action(self, a: np.ndarray) -> np.ndarray:
        a = self.space.wrap(a)
        return np.clip(a, self.space.low, self.space.high)

    def oracle_action(self) -> np.ndarray:
        """The expert's world action (12,) for the current state (float64)."""
        return self.space.wrap(self.task.oracle(self.sim))

    def render_views(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """Raw RGB and height map at any ``size`` (benchmarks, tests)."""
        return self.sim.render(size)

    def _observe(self) -> dict:
        """The requested views, all from one high-resolution render (RGB and/or height)."""
        views = self.views
        images = ("image" in views, "image_hr" in views)
        heights = ("depth" in views, "depth_hr" in views)
        rgb_obs = self.observation == "rgb"
        want_rgb = rgb_obs and any(images)
        want_h = any(heights) or (not rgb_obs and any(images))
        if not (want_rgb or want_h):
            return {}
        rgb_hr, h_hr = self.sim.render(self.camera.hr_size, rgb=want_rgb, depth=want_h)
        s = self.camera.size
        out = {}
        if want_h and self.depth_noise != "none":
            h, h_hr = noisy_views(h_hr, s, self._noise_rng, self.depth_noise,
                                  metres_per_px=self.task.workspace.side / self.camera.hr_size,
                                  camera_height=self.camera.height, max_height=MAX_HEIGHT)
            depth_hr, depth = h_hr[..., None].astype(np.float32), h[..., None]
        elif want_h:
            depth_hr = h_hr[..., None].astype(np.float32)
            if heights[0] or (not rgb_obs and images[0]):
                h = cv2.resize(h_hr, (s, s), interpolation=cv2.INTER_AREA)
                depth = h[..., None].astype(np.float32)
        if rgb_obs:
            if images[0]:
                out["image"] = cv2.resize(rgb_hr, (s, s), interpolation=cv2.INTER_AREA)
            if images[1]:
                out["image_hr"] = rgb_hr
        else:
            if images[0]:
                out["image"] = depth.copy()
            if images[1]:
                out["image_hr"] = depth_hr.copy()
        if heights[0]:
            out["depth"] = depth
        if heights[1]:
            out["depth_hr"] = depth_hr
        return {k: out[k] for k in VIEWS if k in out}

    def _info(self, **extra) -> dict:
        score = float(self.last_score)
        return {
            "score": score,
            "success": bool(self.task.success(score)),
            "steps": self.steps,
            **extra,
        }


def _factory(task: str):
    def make(**kwargs) -> SimEnv:
        return SimEnv(task=task, **kwargs)

    return make


PlaceRedInGreenEnv = _factory("place-red-in-green")
SweepingPilesEnv = _factory("sweeping-piles")
KittingPartEnv = _factory("kitting-part")
HangCupEnv = _factory("hang-cup")
TwoPartAssemblyEnv = _factory("two-part-assembly")


def register_envs() -> None:
    for task, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            entry = "".join(w.capitalize() for w in task.split("-")) + "Env"
            gym.register(env_id, entry_point=f"c3dm.sim.env:{entry}")


def make_env(task: str, backend: str = "pybullet", **kwargs) -> SimEnv:
    """Build a task env directly (no gymnasium wrappers): ``make_env("sweeping-piles",
    backend="mujoco", observation="depth")``."""
    return SimEnv(task=task, backend=backend, **kwargs)
