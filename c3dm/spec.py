"""RunSpec: one fully resolved run, its validation, its key and its stages' cache keys.

Torch-free and simulator-free (pydantic and the stdlib only), so the service validates specs
without loading the library. A spec is given as a partial JSON object; :func:`resolve` checks
it and fills every field:

1. unknown fields, wrong types (strict: ``"30"`` is not a number) and impossible values are
   rejected with :class:`SpecError`, whose ``details`` name each field (``path``), the bad
   value and what is allowed;
2. ``profile`` (``quick`` | ``paper``) fills the fields left out (:data:`PROFILES`);
3. fields that do not apply to this method or task are ``null`` in the resolved spec (an
   explicit value for one is an error: ``constrain`` with ``diffusion-policy``). Sweeps drop
   such fields with :func:`drop_inapplicable` before resolving, so those grid combinations
   collapse into one run.

The resolved spec's canonical JSON (sorted keys, no spaces) hashes to the run's key
(:func:`run_key`). Stages cache on the fields they depend on (:data:`STAGE_FIELDS`,
:func:`stage_keys`): the demonstrations on the task, simulator, count, seed, distractor set and
image size (both observations are recorded in one file, so ``observation`` does not split
them); the model on those plus everything that changes training; the evaluation on
everything. ``timesteps``, ``eval_backend``, ``eval_distractors``, ``eval_episodes`` and
``eval_split`` only change the evaluation: a sweep over them trains once per seed.

``eval_split``: ``test`` (the held-out episodes every reported figure uses) or ``validation``
(a disjoint range of episodes: choose settings there, never on ``test``).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

SPEC_VERSION = 1  # part of every key: bump when a stage's output changes meaning
# part of a method's model, evaluation and run keys: bump when its training changes, so that
# cached models and results of the old code are not reused (c3dm 2: t ~ u^0.5; 3: the chain
# enters the encoder as image planes)
METHOD_VERSIONS = {"c3dm": 3}

# task -> what it has: a simulator (backend, observation), distractor sets
TASKS: dict[str, dict[str, bool]] = {
    "synthetic": {"sim": False, "distractors": False},
    "place-red-in-green": {"sim": True, "distractors": True},
    "sweeping-piles": {"sim": True, "distractors": False},
    "kitting-part": {"sim": True, "distractors": True},
    "hang-cup": {"sim": True, "distractors": True},
    "two-part-assembly": {"sim": True, "distractors": True},
}
METHODS = ("c3dm", "diffusion-policy", "conv-mlp", "ibc")
DIFFUSION_METHODS = ("c3dm", "diffusion-policy")
BACKENDS = ("pybullet", "mujoco")
DISTRACTORS = ("seen", "unseen", "mix", "none")  # mix: half the distractors unseen

# Defaults by profile; ``noisy_samples`` by method (paper hyperparameter table: K = 1 for
# C3DM zoom, 10 for C3DM-Mask and Diffusion Policy).
PROFILES: dict[str, dict[str, Any]] = {
    # sized for 2 CPU cores: 30 demos at 64 px, 1 step an epoch, ~5 minutes of training
    "quick": {"demos": 30, "epochs": 1500, "batch_size": 32, "lr": 1e-3, "encoder_width": 16,
              "image_size": 64, "eval_episodes": 50},
    # the paper's simulation settings (appendix): 1000 demos, batch 100, Adam at 1e-4, 500
    # epochs, ResNet-18 widths (64), 100 evaluation rollouts
    "paper": {"demos": 1000, "epochs": 500, "batch_size": 100, "lr": 1e-4, "encoder_width": 64,
              "image_size": 64, "eval_episodes": 100},
}
COMMON_DEFAULTS: dict[str, Any] = {
    "backend": "pybullet", "observation": "rgb", "distractors": "seen", "constrain": "zoom",
    "drift": False, "timesteps": 10, "zoom_ratio": 0.2, "schedule": "linear", "seed": 0,
    "eval_split": "test",
}

# Policy settings a task brings with it besides the spec's fields, by method; they are part of
# the model's and the run's key. The synthetic task's were chosen on its validation images
# against the yaw's copy trap (README, method section; docs/experiments/2026-12-16-yaw-noise);
# every method there sees the yaw as (cos, sin).
TASK_POLICY_SETTINGS: dict[str, dict[str, dict[str, Any]]] = {
    "synthetic": {
        "c3dm": {"yaw_circle": True, "yaw_noise": 3.0, "noise_draws": 8, "t_small": 0.75,
                 "t_small_max": 0.2, "jitter0": 0.2},
        "diffusion-policy": {"yaw_circle": True},
        "conv-mlp": {"yaw_circle": True},
        "ibc": {"yaw_circle": True},
    },
}


def task_policy_settings(task: str | None, method: str | None) -> dict[str, Any]:
    """The settings ``task`` gives ``method``'s policy (a copy; empty for most tasks)."""
    return dict(TASK_POLICY_SETTINGS.get(task or "", {}).get(method or "", {}))


DEMO_FIELDS = ("task", "backend", "demos", "seed", "distractors", "image_size")
MODEL_FIELDS = DEMO_FIELDS + (
    "observation", "method", "constrain", "drift", "epochs", "batch_size", "lr",
    "noisy_samples", "zoom_ratio", "schedule", "encoder_width")
STAGE_FIELDS = {"demos": DEMO_FIELDS, "model": MODEL_FIELDS, "eval": None}  # None: all fields


class SpecError(ValueError):
    """A spec that cannot run. ``details``: ``[{"path", "message"}]``, one per problem."""

    def __init__(self, details: list[dict[str, str]]):
        self.details = details
        first = details[0]
        more = f" (and {len(details) - 1} more)" if len(details) > 1 else ""
        super().__init__(f"{first['path']}: {first['message']}{more}")



class RunSpec(BaseModel):
    """The fields of a run; ``None`` means "the profile's default" (or "does not apply")."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    task: Literal[tuple(TASKS)] = "place-red-in-green"  # type: ignore[valid-type]
    method: Literal[METHODS] = "c3dm"  # type: ignore[valid-type]
    profile: Literal["quick", "paper"] = "quick"
    backend: Literal[BACKENDS] | None = None  # type: ignore[valid-type]
    eval_backend: Literal[BACKENDS] | None = None  # type: ignore[valid-type]
    observation: Literal["rgb", "depth"] | None = None
    distractors: Literal[DISTRACTORS] | None = None  # type: ignore[valid-type]
    eval_distractors: Literal[DISTRACTORS] | None = None  # type: ignore[valid-type]
    constrain: Literal["zoom", "mask"] | None = None
    drift: bool | None = None
    timesteps: int | None = Field(None, ge=1, le=1000)
    demos: int | None = Field(None, ge=1, le=100_000)
    epochs: int | None = Field(None, ge=1, le=100_000)
    batch_size: int | None = Field(None, ge=1, le=4096)
    lr: float | None = Field(None, gt=0, le=1)
    noisy_samples: int | None = Field(None, ge=1, le=256)
    zoom_ratio: float | None = Field(None, gt=0, le=1)
    schedule: Literal["linear", "cos2"] | None = None
    encoder_width: int | None = Field(None, ge=4, le=256)
    image_size: int | None = Field(None, ge=32, le=256, multiple_of=16)
    eval_episodes: int | None = Field(None, ge=1, le=100_000)
    eval_split: Literal["test", "validation"] | None = None
    seed: int | None = Field(None, ge=0, le=2**31 - 1)


FIELDS = tuple(RunSpec.model_fields)


def applicable(task: str, method: str, constrain: str | None = "zoom") -> set[str]:
    """The fields that mean something for this task and method (the rest resolve to null)."""
    out = set(FIELDS)
    facts = TASKS.get(task, {"sim": True, "distractors": True})
    if not facts["sim"]:
        out -= {"backend", "eval_backend", "observation"}
    if not facts["distractors"]:
        out -= {"distractors", "eval_distractors"}
    if method != "c3dm":
        out -= {"constrain", "drift", "zoom_ratio"}
    elif constrain == "mask":
        out -= {"zoom_ratio"}
    if method not in DIFFUSION_METHODS:
        out -= {"timesteps", "schedule", "noisy_samples"}
    return out


def drop_inapplicable(data: dict) -> dict:
    """``data`` without the fields that do not apply to its task and method (sweeps use this
    so that, e.g., a drift axis collapses for Conv-MLP)."""
    task = data.get("task", RunSpec.model_fields["task"].default)
    method = data.get("method", RunSpec.model_fields["method"].default)
    keep = applicable(task, method, data.get("constrain", "zoom"))
    return {k: v for k, v in data.items() if k in keep or k not in FIELDS}


def _details(exc: ValidationError) -> list[dict[str, str]]:
    out = []
    for err in exc.errors(include_url=False):
        path = ".".join(str(p) for p in err["loc"]) or "(spec)"
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = f"unknown field; valid fields: {', '.join(FIELDS)}"
        elif "input" in err and err["type"] != "missing":
            msg = f"{msg}, got {json.dumps(err['input'], default=str)}"
        out.append({"path": path, "message": msg})
    return out


def resolve(data: dict | RunSpec) -> dict:
    """Check a partial spec and return the resolved one (every field; null = not applicable).

    Raises :class:`SpecError` naming each bad field.
    """
    if isinstance(data, RunSpec):
        data = data.model_dump(exclude_unset=True)
    if not isinstance(data, dict):
        raise SpecError([{"path": "(spec)", "message": "a run spec must be a JSON object, got "
                                                       f"{type(data).__name__}"}])
    try:
        spec = RunSpec.model_validate(data)
    except ValidationError as exc:
        raise SpecError(_details(exc)) from None
    given = {k: v for k, v in data.items() if v is not None}
    keep = applicable(spec.task, spec.method, given.get("constrain", "zoom"))
    bad = [{"path": k, "message": f"does not apply to task {spec.task!r} with method "
                                  f"{spec.method!r}; leave it out"}
           for k in given if k not in keep]
    if bad:
        raise SpecError(bad)
    profile = PROFILES[spec.profile]
    out: dict[str, Any] = {}
    for name in FIELDS:
        if name not in keep:
            out[name] = None
            continue
        value = getattr(spec, name)
        if value is None:
            value = profile.get(name, COMMON_DEFAULTS.get(name))
        out[name] = value
    if "eval_backend" in keep and out["eval_backend"] is None:
        out["eval_backend"] = out["backend"]
    if "eval_distractors" in keep and out["eval_distractors"] is None:
        out["eval_distractors"] = out["distractors"]
    if "noisy_samples" in keep and out["noisy_samples"] is None:
        zoom_c3dm = spec.method == "c3dm" and out["constrain"] == "zoom"
        out["noisy_samples"] = 1 if zoom_c3dm else 10
    if out["lr"] is not None:
        out["lr"] = float(out["lr"])
    if out["zoom_ratio"] is not None:
        out["zoom_ratio"] = float(out["zoom_ratio"])
    return out


def canonical_json(obj: dict) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def _hash(kind: str, obj: dict) -> str:
    fields = dict(obj)
    if kind != "demos":
        if METHOD_VERSIONS.get(fields.get("method"), 1) != 1:
            fields["method_version"] = METHOD_VERSIONS[fields["method"]]
        settings = task_policy_settings(fields.get("task"), fields.get("method"))
        if settings:
            fields["policy_settings"] = settings
    payload = canonical_json({"kind": kind, "version": SPEC_VERSION, "fields": fields})
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def run_key(resolved: dict) -> str:
    """The run's key: the hash of its resolved spec's canonical JSON."""
    return _hash("run", resolved)


def stage_keys(resolved: dict) -> dict[str, str]:
    """``{"demos", "model", "eval"}`` -> content key of exactly the fields each depends on."""
    out = {}
    for stage, fields in STAGE_FIELDS.items():
        part = resolved if fields is None else {f: resolved[f] for f in fields}
        out[stage] = _hash(stage, part)
    return out

