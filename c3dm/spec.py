"""RunSpec: one fully resolved run, its validation, its key and its stages' cache keys.

Torch-free and simulator-free (pydantic and the stdlib only), so the service validates specs
without loading the library. A spec is given as a partial JSON object; :func:`resolve` checks
it and fills every field:

1. unknown fields, wrong types (strict: ``"30"`` is not a number) and impossible values are
   rejected with :class:`SpecError`, whose ``details`` name each field (``path``:
   ``epochs``, ``policy.yaw_noise``), the bad value and what is allowed;
2. ``profile`` (``quick`` | ``paper``) fills the run fields left out (:data:`PROFILES`);
3. ``policy`` is every setting of the method (:mod:`c3dm.methods`), validated against its
   configuration: the settings' defaults, then the preset (the one the task brings unless
   ``policy.preset`` names another, or ``null`` for none), then the top-level run fields the
   method reads (``constrain``, ``drift``, ``noisy_samples``, ``zoom_ratio``, ``schedule``,
   ``encoder_width``: the axes sweeps have always used), then ``policy.<setting>``. The
   resolved spec lists them all (``policy.preset`` names the preset that was applied);
4. fields that do not apply to this method or task are ``null`` in the resolved spec (an
   explicit value for one is an error: ``constrain`` with ``diffusion-policy``). Sweeps drop
   such fields (and ``policy`` settings the method does not have) with
   :func:`drop_inapplicable` before resolving, so those grid combinations collapse.

The resolved spec's canonical JSON (sorted keys, no spaces) plus the method's version hashes
to the run's key (:func:`run_key`). Stages cache on the fields they depend on
(:data:`STAGE_FIELDS`, :func:`stage_keys`): the demonstrations on the task, simulator, count,
seed, distractor set and image size; the model on those plus everything that changes training
(the whole ``policy`` block and the method's version); the evaluation on everything.
``timesteps``, ``eval_backend``, ``eval_distractors``, ``eval_depth_noise``, ``eval_episodes``
and ``eval_split`` only change the evaluation: a sweep over them trains once per seed.

``eval_depth_noise``: the depth-sensor noise model of the evaluation's observations
(:data:`c3dm.vocab.DEPTH_NOISE`; ``none``, the default, or ``camera``,
:mod:`c3dm.sim.depth_noise`); it applies only when ``observation`` is ``depth`` (null
otherwise, and an explicit value is an error). ``train_depth_noise``: the same models drawn
afresh on every training batch's height maps (domain randomisation, ``c3dm.train``;
``MODEL-mix`` noises each sample with probability 1/2 and leaves the rest exact), so it is in
the model's key; ``none`` is the default and, like every field added later, left out of keys.

**Fields added later keep old keys** (:data:`KEYLESS_FIELDS`): a field introduced after
results were recorded, at the default that computes what was computed before it existed (or
null, not applicable), is left out of every key, so recorded runs, caches and imported rows
keep their keys; the same rule as a method setting's ``keyless_default``.

``task_form`` (``strict`` | ``paper``; tasks with forms, :attr:`c3dm.vocab.TaskInfo.forms`) is
the task's geometry, so the demonstrations' key depends on it; its default ``strict`` and the
null of other tasks are left out of every key (:data:`KEYLESS_FIELDS`), so keys recorded
before it are still valid. Left out, ``distractors`` is the form's default set (paper form: the
paper's table).

``physics`` (``reference`` | ``fast``, :data:`c3dm.vocab.PHYSICS`; simulated tasks) is the
simulator's physics settings for both the demonstrations and the evaluation, so it is in the
demonstrations' key; at ``reference`` (the default, every result recorded before it) it is
left out of every key. ``fast`` computes other trajectories of the same tasks
(``docs/tasks.md``: their oracle success is measured there).

``eval_split``: ``test`` (the held-out episodes every reported figure uses) or ``validation``
(a disjoint range of episodes: choose settings there, never on ``test``); see
:class:`c3dm.vocab.SeedSplits`.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from c3dm.methods import Method, method, method_fields, methods
from c3dm.vocab import (
    BACKENDS,
    DEPTH_NOISE,
    DISTRACTOR_SETS,
    FORMS,
    OBSERVATIONS,
    PHYSICS,
    TASKS,
    TRAIN_DEPTH_NOISE,
)

SPEC_VERSION = 2  # part of every key: bump when a stage's output changes meaning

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
    "backend": "pybullet", "observation": "rgb", "distractors": "seen", "timesteps": 10,
    "seed": 0, "eval_split": "test", "eval_depth_noise": "none", "train_depth_noise": "none",
    "task_form": FORMS[0], "physics": PHYSICS[0],
}
SIM_FIELDS = ("backend", "eval_backend", "observation", "eval_depth_noise", "train_depth_noise",
              "physics")
DEPTH_FIELDS = ("eval_depth_noise", "train_depth_noise")  # only when observation is depth
# fields added after results were recorded -> the default that computes what was computed
# before: at it (or null) a key leaves the field out (module docstring)
KEYLESS_FIELDS: dict[str, Any] = {"eval_depth_noise": "none", "train_depth_noise": "none",
                                  "task_form": FORMS[0], "physics": PHYSICS[0]}
DISTRACTOR_FIELDS = ("distractors", "eval_distractors")

DEMO_FIELDS = ("task", "backend", "demos", "seed", "distractors", "image_size", "task_form",
               "physics")
MODEL_FIELDS = DEMO_FIELDS + ("observation", "method", "epochs", "batch_size", "lr", "policy",
                              "train_depth_noise")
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

    task: str = "place-red-in-green"
    method: str = "c3dm"
    profile: Literal["quick", "paper"] = "quick"
    backend: Literal[BACKENDS] | None = None  # type: ignore[valid-type]
    eval_backend: Literal[BACKENDS] | None = None  # type: ignore[valid-type]
    observation: Literal[OBSERVATIONS] | None = None  # type: ignore[valid-type]
    distractors: Literal[DISTRACTOR_SETS] | None = None  # type: ignore[valid-type]
    task_form: Literal[FORMS] | None = None  # type: ignore[valid-type]
    eval_distractors: Literal[DISTRACTOR_SETS] | None = None  # type: ignore[valid-type]
    physics: Literal[PHYSICS] | None = Field(  # type: ignore[valid-type]
        None, description="the simulator's physics settings, for the demonstrations and the "
        "evaluation: reference (default) or fast (the table a plane, cheaper resting bodies, "
        "free-space moves as jumps; other trajectories, the same tasks: docs/tasks.md)")
    eval_depth_noise: Literal[DEPTH_NOISE] | None = Field(  # type: ignore[valid-type]
        None, description="depth-sensor noise on the evaluation's observations (depth "
        "observations only): none (default) or camera (Gaussian, edge dropout, 1 mm "
        "quantisation; docs/tasks.md)")
    train_depth_noise: Literal[TRAIN_DEPTH_NOISE] | None = Field(  # type: ignore[valid-type]
        None, description="the same noise model drawn afresh on every training batch's height "
        "maps (depth observations only): none (default), camera, or camera-mix (each sample "
        "noised with probability 1/2, the rest exact); docs/tasks.md")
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
    policy: dict[str, Any] | None = None

    @field_validator("task")
    @classmethod
    def _task(cls, v: str) -> str:
        if v not in TASKS:
            raise ValueError(f"unknown task; valid: {', '.join(TASKS)}")
        return v

    @field_validator("method")
    @classmethod
    def _method(cls, v: str) -> str:
        if v not in methods():
            raise ValueError(f"unknown method; valid: {', '.join(methods())}")
        return v


FIELDS = tuple(RunSpec.model_fields)


def _msg(err: dict) -> str:
    msg = err["msg"].removeprefix("Value error, ")
    if "input" in err and err["type"] != "missing":
        msg = f"{msg}, got {json.dumps(err['input'], default=str)[:200]}"
    return msg


def _details(exc: ValidationError, prefix: str = "") -> list[dict[str, str]]:
    out = []
    for err in exc.errors(include_url=False):
        path = ".".join(str(p) for p in err["loc"])
        path = f"{prefix}.{path}" if prefix and path else (prefix or path or "(spec)")
        msg = _msg(err)
        if err["type"] == "extra_forbidden":
            msg = f"unknown field; valid fields: {', '.join(FIELDS)}"
        out.append({"path": path, "message": msg})
    return out


def _settings(data: dict, m: Method, task: str, profile: str, strict: bool = True
              ) -> tuple[dict, str | None, dict[str, str]]:
    """The method's settings for a partial spec: ``(values, preset, origin)``; ``origin`` maps
    each explicitly set setting to the path it came from. Raises :class:`SpecError` (when
    ``strict``) for an unknown setting or preset, or one setting given twice."""
    given = dict(data.get("policy") or {})
    names = m.settings.model_fields
    errors: list[dict[str, str]] = []
    preset = given.pop("preset", m.task_presets.get(task))
    if preset is not None and preset not in m.presets:
        errors.append({"path": "policy.preset", "message": f"unknown preset of {m.name}, got "
                       f"{json.dumps(preset)}; valid: {', '.join(m.presets) or '(none)'}"})
        preset = None
    for key in given:
        if key not in names:
            errors.append({"path": f"policy.{key}", "message": f"unknown setting of method "
                           f"{m.name!r}; valid: preset, {', '.join(names)}"})
    origin: dict[str, str] = {}
    explicit: dict[str, Any] = {}
    for key, value in (m.presets[preset] if preset else {}).items():
        explicit[key], origin[key] = value, "policy.preset"
    for run_field, setting in m.run_fields.items():
        if data.get(run_field) is not None:
            if setting in given and given[setting] != data[run_field]:
                errors.append({"path": f"policy.{setting}", "message": f"given twice, as "
                               f"{run_field} and as policy.{setting}, with different values"})
            explicit[setting], origin[setting] = data[run_field], run_field
    for key, value in given.items():
        if key in names:
            explicit[key], origin[key] = value, f"policy.{key}"
    if errors and strict:
        raise SpecError(errors)
    values = {setting: PROFILES[profile][f] for f, setting in m.run_fields.items()
              if f in PROFILES[profile]}
    values.update(explicit)
    for key, value in m.defaults(values).items():
        if key not in explicit:
            values[key] = value
    return values, preset, origin


def _keep(task: str, m: Method, settings: dict, observation: str | None = None) -> set[str]:
    """The top-level fields that mean something for this task, method, settings and
    observation (``None``: the default, rgb)."""
    info = TASKS[task]
    out = set(FIELDS)
    if not info.simulated:
        out -= set(SIM_FIELDS)
    if (observation or COMMON_DEFAULTS["observation"]) != "depth":
        out -= set(DEPTH_FIELDS)
    if not info.distractors:
        out -= set(DISTRACTOR_FIELDS)
    if not info.forms:
        out.discard("task_form")
    out -= method_fields() - m.reads
    out -= m.inapplicable(settings)
    return out


def drop_inapplicable(data: dict) -> dict:
    """``data`` without the fields and ``policy`` settings that do not apply to its task and
    method (sweeps use this so that, e.g., a drift axis collapses for Conv-MLP)."""
    task = data.get("task", RunSpec.model_fields["task"].default)
    name = data.get("method", RunSpec.model_fields["method"].default)
    if task not in TASKS or name not in methods():
        return data  # resolve() reports it
    m = method(name)
    out = dict(data)
    if isinstance(out.get("policy"), dict):  # settings of other methods collapse; typos stay
        known = {k for other in methods().values() for k in other.settings.model_fields}
        out["policy"] = {k: v for k, v in out["policy"].items()
                         if k == "preset" or k in m.settings.model_fields or k not in known}
    profile = data.get("profile") if data.get("profile") in PROFILES else "quick"
    settings, _, _ = _settings(out, m, task, profile, strict=False)
    keep = _keep(task, m, settings, out.get("observation"))
    return {k: v for k, v in out.items() if k in keep or k not in FIELDS}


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
    m = method(spec.method)
    values, preset, origin = _settings(data, m, spec.task, spec.profile)
    try:
        settings = m.settings.model_validate(values).model_dump()
    except ValidationError as exc:
        details = []
        for err in exc.errors(include_url=False):
            key = str(err["loc"][0]) if err["loc"] else ""
            path = origin.get(key, f"policy.{key}" if key else "policy")
            details.append({"path": path, "message": _msg(err)})
        raise SpecError(details) from None
    given = {k: v for k, v in data.items() if v is not None and k != "policy"}
    keep = _keep(spec.task, m, settings, spec.observation)
    depth_only = set(DEPTH_FIELDS) if TASKS[spec.task].simulated else set()
    bad = [{"path": k, "message": "applies only when observation is 'depth', got observation "
                                  f"{json.dumps(spec.observation or 'rgb')}; leave it out"}
           if k in depth_only else
           {"path": k, "message": f"does not apply to task {spec.task!r} with method "
                                  f"{spec.method!r}; leave it out"}
           for k in given if k not in keep]
    if bad:
        raise SpecError(bad)
    profile = PROFILES[spec.profile]
    out: dict[str, Any] = {}
    for name in FIELDS:
        if name == "policy" or name not in keep:
            out[name] = None
        elif name in m.run_fields:
            out[name] = settings[m.run_fields[name]]
        else:
            value = getattr(spec, name)
            out[name] = profile.get(name, COMMON_DEFAULTS.get(name)) if value is None else value
    if out["task_form"] is not None and spec.distractors is None:
        out["distractors"] = TASKS[spec.task].form(out["task_form"]).distractors
    if "eval_backend" in keep and out["eval_backend"] is None:
        out["eval_backend"] = out["backend"]
    if "eval_distractors" in keep and out["eval_distractors"] is None:
        out["eval_distractors"] = out["distractors"]
    if out["lr"] is not None:
        out["lr"] = float(out["lr"])
    out["policy"] = {"preset": preset, **settings}
    return out


def recorded_value(resolved: dict, name: str) -> Any:
    """A resolved spec's value of ``name``, also for one resolved before that field existed
    (:data:`KEYLESS_FIELDS`): the default where it applies (``eval_depth_noise``: depth
    observations; ``task_form``: tasks with forms; ``physics``: simulated tasks), else null,
    as :func:`resolve` would have filled it."""
    if name in resolved or name not in KEYLESS_FIELDS:
        return resolved.get(name)
    if name in DEPTH_FIELDS and resolved.get("observation") != "depth":
        return None
    if name in SIM_FIELDS and not TASKS[resolved["task"]].simulated:
        return None
    if name == "task_form" and not TASKS[resolved["task"]].forms:
        return None
    return KEYLESS_FIELDS[name]


def as_resolved_now(resolved: dict) -> dict:
    """A resolved spec as :func:`resolve` would fill it today: every field added after it was
    recorded (:data:`KEYLESS_FIELDS`) at :func:`recorded_value`, and every method setting
    added later (``keyless_default``, e.g. ``precision``) at its default, so rows recorded
    before a field existed compare equal to rows recorded after (reports' cells)."""
    out = {**{k: recorded_value(resolved, k) for k in KEYLESS_FIELDS}, **resolved}
    if isinstance(out.get("policy"), dict) and out.get("method") in methods():
        out["policy"] = {**method(out["method"]).settings.keyless_defaults(), **out["policy"]}
    return out


def canonical_json(obj: dict) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def _hash(kind: str, obj: dict) -> str:
    fields = {k: v for k, v in obj.items()
              if k not in KEYLESS_FIELDS or (v is not None and v != KEYLESS_FIELDS[k])}
    if obj.get("task") in TASKS and TASKS[obj["task"]].version != 1:
        fields["task_version"] = TASKS[obj["task"]].version
    if kind != "demos":
        m = method(obj["method"])
        fields["method_version"] = m.version
        if isinstance(fields.get("policy"), dict):
            keyless = m.settings.keyless_defaults()
            # the model does not depend on inference-only settings (IBC's search): left out
            drop = m.settings.inference_settings() if kind == "model" else frozenset()
            fields["policy"] = {k: v for k, v in fields["policy"].items()
                                if (k not in keyless or v != keyless[k]) and k not in drop}
            # a preset is keyed by the values it sets (they are in the block), not by its name:
            # a run with a task's preset and one giving the same values share their model. A
            # retired preset's name stays in the keys it was recorded with.
            if fields["policy"].get("preset") in m.presets:
                fields["policy"]["preset"] = None
    payload = canonical_json({"kind": kind, "version": SPEC_VERSION, "fields": fields})
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def run_key(resolved: dict) -> str:
    """The run's key: the hash of its resolved spec's canonical JSON and method version."""
    return _hash("run", resolved)


def stage_keys(resolved: dict) -> dict[str, str]:
    """``{"demos", "model", "eval"}`` -> content key of exactly the fields each depends on."""
    out = {}
    for stage, fields in STAGE_FIELDS.items():
        part = resolved if fields is None else {f: resolved.get(f) for f in fields}
        out[stage] = _hash(stage, part)
    return out


def policy_settings(resolved: dict) -> dict:
    """The settings a resolved spec's policy is built with (its ``policy`` block, less the
    preset's name)."""
    return {k: v for k, v in resolved["policy"].items() if k != "preset"}
