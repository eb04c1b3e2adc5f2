"""``c3dm bench sim-gap``: how different the two simulators' height maps of one scene are,
against how different a real camera's would be from the simulator's.

For each task and episode seed (the task's test split, so the scenes evaluation scores on),
both backends reset the same seed with depth observations. The scene is sampled before either
simulator sees it, so the bodies start at identical poses (checked: ``initial_poses_equal``);
each backend then lets the scene settle (0.3 s) with its own contact model, so resting poses
may differ a little (``poses``: position and rotation differences of the dynamic bodies). The
height maps (``depth`` 64 px, ``depth_hr`` 256 px at the defaults) are compared pixel by pixel:
median and 95th percentile of the absolute difference (mm), the fraction of pixels more than
1 mm and 5 mm apart (by over 1 um: one 1 mm quantum step is not "over 1 mm"), over all
pixels and split into **edge** pixels (a depth discontinuity:
the 3 x 3 height range above 10 mm in either map, widened by 2 mm, the noise model's own
edge band, :func:`c3dm.sim.depth_noise.edge_mask`) and **flat** ones (the rest).

``noise_<model>`` compares one backend's clean maps with the same render through the depth
noise model (:mod:`c3dm.sim.depth_noise`, seeded by the episode), edges from the clean map:
is the simulator gap smaller or larger than a camera's noise?
"""

from __future__ import annotations

import numpy as np

from c3dm.sim.depth_noise import MODELS, edge_mask
from c3dm.sim.env import SimEnv
from c3dm.vocab import task_info

VIEWS = ("depth", "depth_hr")
EDGE_STEP_M, EDGE_BAND_M = MODELS["camera"].edge_step_m, MODELS["camera"].edge_band_m


def diff_stats(diff_m: np.ndarray) -> dict:
    """Absolute differences (metres, any shape) -> median / p95 (mm), > 1 mm and > 5 mm."""
    d = np.abs(np.asarray(diff_m, np.float64)).ravel() * 1000
    eps = 1e-3  # 1 um: a float32 difference of exactly one 1 mm quantum is not "over 1 mm"
    if d.size == 0:
        return {"pixels": 0, "median_mm": None, "p95_mm": None, "frac_gt_1mm": None,
                "frac_gt_5mm": None}
    return {"pixels": int(d.size), "median_mm": float(np.median(d)),
            "p95_mm": float(np.percentile(d, 95)), "frac_gt_1mm": float((d > 1 + eps).mean()),
            "frac_gt_5mm": float((d > 5 + eps).mean())}


def compare(a: list[np.ndarray], b: list[np.ndarray], metres_per_px: float,
            edges_of: str = "both") -> dict:
    """Pooled statistics of ``|a - b|`` over maps (H, W) of several episodes: all pixels,
    edge pixels and flat pixels; edges of ``a`` and ``b`` (``"both"``) or of ``a`` only."""
    band = int(round(EDGE_BAND_M / metres_per_px))
    diffs, edges = [], []
    for x, y in zip(a, b, strict=True):
        e = edge_mask(x, EDGE_STEP_M, band)
        if edges_of == "both":
            e |= edge_mask(y, EDGE_STEP_M, band)
        diffs.append(np.asarray(x, np.float64) - y)
        edges.append(e)
    d, e = np.stack(diffs), np.stack(edges)
    return {**diff_stats(d), "edge_fraction": float(e.mean()), "edge": diff_stats(d[e]),
            "flat": diff_stats(d[~e])}


def _angle_deg(q1, q2) -> float:
    dot = abs(float(np.dot(np.asarray(q1, float), np.asarray(q2, float))))
    return float(np.degrees(2 * np.arccos(min(1.0, dot))))


def _maps(env: SimEnv, obs: dict) -> dict:
    return {v: obs[v][..., 0] for v in VIEWS}


def gap_one(task: str, seeds: list[int], noise: tuple[str, ...] = ("camera",),
            image_size: int = 64, noise_backend: str = "pybullet", progress=None) -> dict:
    """One task: ``pybullet_vs_mujoco`` and ``noise_<model>`` statistics (module docstring)."""
    backends = ("pybullet", "mujoco")
    info = task_info(task)
    for b in backends:
        if b not in info.backends:
            raise ValueError(f"task {task!r} is not simulated on {b}")
    envs = {b: SimEnv(task=task, backend=b, observation="depth", image_size=image_size,
                      views=VIEWS) for b in backends}
    noisy_envs = {m: SimEnv(task=task, backend=noise_backend, observation="depth",
                            image_size=image_size, views=VIEWS, depth_noise=m) for m in noise}
    maps = {b: {v: [] for v in VIEWS} for b in (*backends, *noise)}
    pos_mm, rot_deg, initial_equal = [], [], True
    try:
        for seed in seeds:
            for b, env in envs.items():
                obs, _ = env.reset(seed=seed)
                for v, m in _maps(env, obs).items():
                    maps[b][v].append(m)
            for m, env in noisy_envs.items():
                obs, _ = env.reset(seed=seed)
                for v, x in _maps(env, obs).items():
                    maps[m][v].append(x)
            s0, s1 = (envs[b].sim for b in backends)
            initial_equal &= all(
                x.name == y.name and x.pos == y.pos and x.quat == y.quat
                for x, y in zip(s0.scene.bodies, s1.scene.bodies, strict=True))
            p0, p1 = s0.poses(), s1.poses()
            for name in p0:
                pos_mm.append(1000 * float(np.linalg.norm(p0[name][0] - p1[name][0])))
                rot_deg.append(_angle_deg(p0[name][1], p1[name][1]))
            if progress:
                progress(seed)
    finally:
        for env in (*envs.values(), *noisy_envs.values()):
            env.close()
    cam = envs[backends[0]].camera
    mpp = {"depth": cam.workspace.side / cam.size, "depth_hr": cam.workspace.side / cam.hr_size}
    sims = {v: compare(maps["pybullet"][v], maps["mujoco"][v], mpp[v]) for v in VIEWS}
    q = lambda x, p: float(np.percentile(x, p)) if x else None  # noqa: E731
    sims["poses"] = {"initial_poses_equal": bool(initial_equal), "bodies": len(pos_mm),
                     "median_pos_mm": q(pos_mm, 50), "max_pos_mm": q(pos_mm, 100),
                     "median_rot_deg": q(rot_deg, 50), "max_rot_deg": q(rot_deg, 100)}
    out = {"pybullet_vs_mujoco": sims}
    for m in noise:
        out[f"noise_{m}"] = {"backend": noise_backend, **{
            v: compare(maps[noise_backend][v], maps[m][v], mpp[v], edges_of="a")
            for v in VIEWS}}
        for v in VIEWS:  # holes: pixels the model set to its fill value that were not there
            fill = MODELS[m].fill_m
            holes = [np.mean((n == fill) & (c != fill)) for c, n in
                     zip(maps[noise_backend][v], maps[m][v], strict=True)]
            out[f"noise_{m}"][v]["hole_fraction"] = float(np.mean(holes))
    return out


def sim_gap(tasks: list[str], episodes: int, noise: tuple[str, ...] = ("camera",),
            image_size: int = 64, progress=None) -> dict:
    """Every task's :func:`gap_one` on its first ``episodes`` test episodes."""
    out = {"tasks": {}, "episodes": episodes, "split": "test", "image_size": image_size,
           "hr_size": image_size * 4, "noise": list(noise)}
    for task in tasks:
        seeds = task_info(task).splits.seeds("test", 0, episodes)
        out["tasks"][task] = gap_one(task, seeds, noise, image_size,
                                     progress=progress and (lambda s, t=task: progress(t, s)))
        out["tasks"][task]["seeds"] = seeds
    return out
