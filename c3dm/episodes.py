"""Every task behind one episode interface, and its demonstrations recorded one way.

:func:`make_episodes` builds a task's episodes: a gymnasium-style object with
``reset(seed=) -> (obs, info)``, ``oracle_action() -> (12,)``,
``step(action) -> (obs, reward, terminated, truncated, info)`` (``info``: ``success``,
``score``, ``steps`` and the task's own metrics, :attr:`c3dm.vocab.TaskInfo.metrics`),
``space``, ``frame``, ``task.primitive``, ``max_steps`` and ``close()``. Simulated tasks are
:class:`c3dm.sim.env.SimEnv`; the others name their class in the catalogue
(:data:`c3dm.vocab.TASKS`). :func:`record_demos` runs the oracle on a task's training seeds into
the MCAP demonstration format (``docs/mcap.md``), :func:`read_demos` reads it back.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from c3dm.data import DemoSet
from c3dm.vocab import task_info


def make_episodes(task: str, *, backend: str | None = None, observation: str | None = None,
                  image_size: int = 64, distractors: str | None = None, hr_factor: int = 4,
                  depth_noise: str | None = None, form: str | None = None,
                  physics: str | None = None, observe_last: bool = True):
    """The episodes of ``task`` (module docstring); options a task does not take are
    ignored when ``None`` and refused otherwise. ``depth_noise``: a depth-sensor noise model
    on the observations (:mod:`c3dm.sim.depth_noise`; depth observations only); ``form``: the
    task's form (``TaskInfo.forms``); ``physics``: the simulator's physics settings
    (:data:`c3dm.vocab.PHYSICS`); ``observe_last=False``: a simulated episode's last
    observation is not rendered (zeros), for callers that never read it."""
    info = task_info(task)
    if form is not None:
        info.form(form)  # ValueError naming the valid forms
    if not info.simulated:
        if (backend or observation not in (None, "rgb") or distractors or form
                or depth_noise not in (None, "none") or physics not in (None, "reference")):
            raise ValueError(f"task {task!r} has no simulator: no backend, observation, "
                             "distractors, form, depth noise or physics")
        module, cls = info.impl.split(":")
        return getattr(importlib.import_module(module), cls)(image_size=image_size,
                                                             hr_factor=hr_factor)
    from c3dm.sim.env import SimEnv

    options = {"distractors": distractors} if distractors else {}
    if depth_noise is not None:
        options["depth_noise"] = depth_noise
    if form is not None:
        options["form"] = form
    if physics is not None:
        options["physics"] = physics
    return SimEnv(observe_last=observe_last, task=task, backend=backend or info.backends[0],
                  observation=observation or "rgb", image_size=image_size,
                  hr_factor=hr_factor, **options)


def record_demos(task: str, n: int, seed0: int, out: str | Path, *, backend: str | None = None,
                 image_size: int = 64, distractors: str | None = None, form: str | None = None,
                 physics: str | None = None, progress=None) -> dict:
    """Run the oracle on seeds ``seed0, seed0 + 1, ...`` until ``n`` episodes succeeded and
    record them (both observations of a simulated task: ``read_demos`` picks one)."""
    from c3dm.sim.demos import record_demos as record

    env = make_episodes(task, backend=backend, image_size=image_size, distractors=distractors,
                        form=form, physics=physics, observe_last=False)
    info = task_info(task)  # the backend the episodes ran on, also when left to the default
    name = backend or (info.backends[0] if info.simulated else "none")
    return record(task, name, n, seed0, out, image_size=image_size,
                  progress=progress, env=env)


def read_demos(path: str | Path, observation: str | None = None) -> DemoSet:
    from c3dm.sim.demos import read_demos as read

    return read(path, observation=observation)
