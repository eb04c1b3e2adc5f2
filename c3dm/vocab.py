"""The vocabulary every layer shares: the task catalogue, seed splits, statuses, and the typed
progress-event and ``metrics.json`` schemas.

Torch-free and simulator-free (pydantic and the stdlib only), so the service, the workers and
the reports import it without loading the library. No layer restates these lists; the method
catalogue lives in :mod:`c3dm.methods` (one folder a method, registered by itself).

**Seed splits.** Every task draws its episodes from one table (:class:`SeedSplits`): a run with
seed ``s`` trains on episodes ``train0 + s * stride + i`` (``i < stride``), and every run, whatever
its seed, is scored on the same validation (``validation0 + i``) or test (``test0 + i``)
episodes, so methods and seeds are compared on identical scenes. The three ranges are disjoint
for any run seed below ``2**31`` and any count below ``stride``; settings are chosen on
validation, reported figures come from test.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

BACKENDS = ("pybullet", "mujoco")
OBSERVATIONS = ("rgb", "depth")
DISTRACTOR_SETS = ("seen", "unseen", "mix", "none")  # mix: half the distractors unseen
# depth-sensor noise models of the evaluation (c3dm.sim.depth_noise); "none": exact maps
DEPTH_NOISE = ("none", "camera")
# the training side (c3dm.train.DepthAugment): a model, or MODEL-mix (each sample of a batch
# noised with probability 1/2, the rest exact: randomisation that keeps the clean domain)
TRAIN_DEPTH_NOISE = DEPTH_NOISE + tuple(f"{m}-mix" for m in DEPTH_NOISE[1:])
SPLITS = ("train", "validation", "test")
PHYSICS = ("reference", "fast")  # simulator physics settings (c3dm.sim.backend); first: default
FORMS = ("strict", "paper")  # a precision task's forms (TaskInfo.forms); the first is the default

RUN_STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
RUN_DONE = ("succeeded", "failed", "cancelled")
ATTEMPT_STATUSES = ("starting", "running", "succeeded", "failed", "crashed", "timeout",
                    "cancelled", "interrupted", "lost")
STAGES = ("demos", "train", "eval")


@dataclass(frozen=True)
class SeedSplits:
    """Episode seeds of a task's train, validation and test splits (module docstring)."""

    train0: int = 0
    stride: int = 10**6
    test0: int = 10**15
    validation0: int = 2 * 10**15

    def seed(self, split: str, run_seed: int, i: int) -> int:
        """The seed of episode ``i`` of ``split`` for a run with seed ``run_seed``."""
        if not 0 <= i < self.stride:
            raise ValueError(f"episode index {i} outside [0, {self.stride})")
        if split == "train":
            return self.train0 + run_seed * self.stride + i
        if split == "validation":
            return self.validation0 + i
        if split == "test":
            return self.test0 + i
        raise ValueError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")

    def seeds(self, split: str, run_seed: int, n: int) -> list[int]:
        return [self.seed(split, run_seed, i) for i in range(n)]


@dataclass(frozen=True)
class TaskForm:
    """One form of a task (``docs/tasks.md``): its geometry is the task class's, by ``name``
    (one of :data:`FORMS`); ``tolerance_m``: its tightest positional tolerance, measured with
    the oracle (``c3dm.sim.check.offset_check``); ``distractors``: its default distractor set
    (the paper's task table: distractors only in kitting-part)."""

    name: str
    tolerance_m: float
    distractors: str = "seen"


@dataclass(frozen=True)
class TaskInfo:
    """What a task is, as every layer needs to know it.

    ``impl``: ``module:Class`` of its episodes (built by :func:`c3dm.episodes.make_episodes`);
    ``backends``, ``observations``: empty for a task without a simulator; ``distractors``: the
    distractor sets it takes (empty: none); ``metrics``: its per-episode metrics besides
    success and reward (averaged into ``metrics.json``); ``train_score``: score the trained
    policy on its own training episodes too (cheap tasks only: ``train_success_rate``);
    ``metres_per_unit``: how the error metrics read the task's world units; ``tolerance_m``:
    the tightest positional tolerance its success test leaves (measured with the oracle,
    ``docs/tasks.md``), ``paper_tolerance_m``: the paper's figure for the task (its task
    table), None where there is none; ``forms``: the task's forms (:class:`TaskForm`, the
    first the default; empty: one form, ``tolerance_m`` its tolerance), chosen by the run
    field ``task_form``; ``version``: bumped when what the task's episodes mean changes (its
    labels or geometry), so every key of its runs changes and no cached demonstration, model
    or result of the old task is reused (:func:`c3dm.spec.run_key`: left out of the keys at 1,
    so keys recorded before the field stay valid).
    """

    name: str
    display: str
    impl: str
    backends: tuple[str, ...] = BACKENDS
    observations: tuple[str, ...] = OBSERVATIONS
    distractors: tuple[str, ...] = ()
    metrics: tuple[str, ...] = ()
    train_score: bool = False
    metres_per_unit: float = 1.0
    tolerance_m: float | None = None
    paper_tolerance_m: float | None = None
    forms: tuple[TaskForm, ...] = ()
    splits: SeedSplits = field(default_factory=SeedSplits)
    version: int = 1

    @property
    def simulated(self) -> bool:
        return bool(self.backends)

    def form(self, name: str | None = None) -> TaskForm:
        """The form ``name`` (None: the default); ValueError naming the valid ones."""
        for f in self.forms:
            if name in (None, f.name):
                return f
        valid = ", ".join(f.name for f in self.forms) or "(none: the task has one form)"
        raise ValueError(f"unknown form {name!r} of task {self.name!r}; valid forms: {valid}")

    def tolerance(self, form: str | None = None) -> float | None:
        """The tightest positional tolerance of ``form`` (metres; None where not measured)."""
        return self.form(form).tolerance_m if self.forms else self.tolerance_m


_SIM = "c3dm.sim.tasks"
TASKS: dict[str, TaskInfo] = {t.name: t for t in (
    TaskInfo("synthetic", "Synthetic T", "c3dm.synthetic:SyntheticEpisodes", backends=(),
             observations=(), train_score=True, metres_per_unit=0.25,
             metrics=("pos_ok", "yaw_ok", "place_pos_ok", "pos_err_px", "yaw_err_deg")),
    TaskInfo("place-red-in-green", "place-red-in-green",
             f"{_SIM}.place_red_in_green:PlaceRedInGreen", distractors=DISTRACTOR_SETS,
             tolerance_m=0.04, paper_tolerance_m=0.04),
    TaskInfo("sweeping-piles", "sweeping-piles", f"{_SIM}.sweeping_piles:SweepingPiles"),
    TaskInfo("kitting-part", "kitting-part", f"{_SIM}.kitting_part:KittingPart",
             distractors=DISTRACTOR_SETS, paper_tolerance_m=0.02,
             forms=(TaskForm("strict", 0.003), TaskForm("paper", 0.015)),
             version=2),  # 2: the pick yaw labelled over 2 pi, so the place yaw is the kit's
    TaskInfo("hang-cup", "hang-cup", f"{_SIM}.hang_cup:HangCup", distractors=DISTRACTOR_SETS,
             paper_tolerance_m=0.01,
             forms=(TaskForm("strict", 0.004), TaskForm("paper", 0.01, "none"))),
    TaskInfo("two-part-assembly", "two-part-assembly",
             f"{_SIM}.two_part_assembly:TwoPartAssembly", distractors=DISTRACTOR_SETS,
             paper_tolerance_m=0.005,
             forms=(TaskForm("strict", 0.0015), TaskForm("paper", 0.0045, "none"))),
)}
SIM_TASKS = tuple(name for name, t in TASKS.items() if t.simulated)
DISTRACTOR_TASKS = tuple(name for name, t in TASKS.items() if t.distractors)
FORM_TASKS = tuple(name for name, t in TASKS.items() if t.forms)


def task_info(name: str) -> TaskInfo:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[name]


# --- progress events (a worker's stdout, one JSON object a line) ------------------------------
class _Event(BaseModel):
    model_config = ConfigDict(extra="allow", strict=True)

    t: float = Field(ge=0, le=1e11, allow_inf_nan=False)
    run: str = Field(max_length=64)


class StageEvent(_Event):
    event: Literal["stage"]
    stage: Literal[STAGES]  # type: ignore[valid-type]
    status: Literal["start", "cached", "done", "resumed"]


class ProgressEvent(_Event):
    """``demos``/``eval``: ``episode`` of ``episodes``; ``train``: ``epoch`` of ``epochs``."""

    event: Literal["progress"]
    stage: Literal[STAGES]  # type: ignore[valid-type]
    episode: int | None = Field(None, ge=0)
    episodes: int | None = Field(None, ge=1)
    epoch: int | None = Field(None, ge=0)
    epochs: int | None = Field(None, ge=1)
    loss: float | None = Field(None, allow_inf_nan=False)
    success_rate: float | None = Field(None, ge=0, le=1)


class DoneEvent(_Event):
    event: Literal["done"]
    metrics: dict


class ErrorEvent(_Event):
    event: Literal["error"]
    message: str = Field(max_length=10_000)
    reason: str | None = Field(None, max_length=64)  # e.g. "diverged"


EVENT_TYPES = {"stage": StageEvent, "progress": ProgressEvent, "done": DoneEvent,
               "error": ErrorEvent}


# --- metrics.json (written last into a run folder: its presence means success) ----------------
class Metrics(BaseModel):
    """The keys every run's ``metrics.json`` has (a task's own metrics come on top)."""

    model_config = ConfigDict(extra="allow")

    success_rate: float = Field(ge=0, le=1)
    success_ci95: tuple[float, float]
    successes: int = Field(ge=0)
    episodes: int = Field(ge=0)
    mean_reward: float | None
    pick_pos_err_cm: float | None
    pick_rot_err_deg: float | None
    place_pos_err_cm: float | None
    place_rot_err_deg: float | None
    infer_ms_per_action: float | None
    train_seconds: float
    train_images_per_s: float
    train_steps: int
    final_loss: float
    demos_used: int
    model_reused: bool
    cache_keys: dict[str, str]
    method_version: int
    run_key: str
    evaluation_reused: bool
    wall_seconds: float
    demos_reused: bool | None = None  # None in rows written before these were recorded
    fresh_after: float | None = None  # a forced run: no stage built before this was reused
    task_version: int = 1  # TaskInfo.version the run was computed at (1 before it was recorded)
