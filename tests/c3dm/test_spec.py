import dataclasses
import subprocess
import sys

import pytest

from c3dm.methods import method, methods
from c3dm.spec import (
    FIELDS,
    MODEL_FIELDS,
    SpecError,
    as_resolved_now,
    drop_inapplicable,
    policy_settings,
    resolve,
    run_key,
    stage_keys,
)
from c3dm.vocab import TASKS


@pytest.mark.parametrize(("spec", "path", "words"), [
    ({"demoz": 30}, "demoz", "unknown field"),
    ({"demos": "30"}, "demos", "valid integer"),
    ({"demos": True}, "demos", "valid integer"),
    ({"lr": "fast"}, "lr", "valid number"),
    ({"drift": "no"}, "drift", "valid boolean"),
    ({"demos": 0}, "demos", "greater than or equal to 1"),
    ({"lr": -1e-3}, "lr", "greater than 0"),
    ({"zoom_ratio": 1.5}, "zoom_ratio", "less than or equal to 1"),
    ({"image_size": 50}, "image_size", "multiple of 16"),
    ({"task": "stack-blocks"}, "task", "place-red-in-green"),
    ({"method": "c3dm-mask"}, "method", "diffusion-policy"),
    ({"method": "diffusion-policy", "constrain": "zoom"}, "constrain", "does not apply"),
    ({"method": "conv-mlp", "drift": True}, "drift", "does not apply"),
    ({"method": "c3dm", "constrain": "mask", "zoom_ratio": 0.3}, "zoom_ratio", "does not apply"),
    ({"task": "synthetic", "backend": "mujoco"}, "backend", "does not apply"),
    ({"task": "sweeping-piles", "distractors": "unseen"}, "distractors", "does not apply"),
    ({"policy": {"yaw_noise": -1}}, "policy.yaw_noise", "greater than 0, got -1"),
    ({"policy": {"yaw_nosie": 3}}, "policy.yaw_nosie", "unknown setting of method 'c3dm'"),
    ({"policy": {"preset": "fast"}}, "policy.preset", "valid: sweeping"),
    ({"policy": {"t_small": 0.5, "t_small_max": 0.01}}, "policy", "t_small_max=0.01"),
    ({"policy": "yaw"}, "policy", "valid dictionary"),
    ({"method": "conv-mlp", "policy": {"drift": True}}, "policy.drift", "unknown setting"),
    ({"drift": True, "policy": {"drift": False}}, "policy.drift", "given twice"),
    ({"noisy_samples": 0}, "noisy_samples", "greater than or equal to 1"),
    ({"eval_depth_noise": "camera"}, "eval_depth_noise", "only when observation is 'depth'"),
    ({"observation": "rgb", "eval_depth_noise": "none"}, "eval_depth_noise",
     'got observation "rgb"'),
    ({"observation": "depth", "eval_depth_noise": "kinect"}, "eval_depth_noise",
     "'none' or 'camera'"),
    ({"task": "synthetic", "eval_depth_noise": "none"}, "eval_depth_noise", "does not apply"),
    ({"train_depth_noise": "camera"}, "train_depth_noise", "only when observation is 'depth'"),
    ({"observation": "depth", "train_depth_noise": "gauss"}, "train_depth_noise",
     "'none', 'camera' or 'camera-mix'"),
])
def test_bad_specs_name_the_field_and_what_is_allowed(spec, path, words):
    with pytest.raises(SpecError) as err:
        resolve(spec)
    assert [d["path"] for d in err.value.details] == [path]
    assert words in err.value.details[0]["message"]
    assert path in str(err.value)


def test_several_problems_are_all_reported():
    with pytest.raises(SpecError) as err:
        resolve({"demos": -1, "seed": "x", "foo": 1})
    assert sorted(d["path"] for d in err.value.details) == ["demos", "foo", "seed"]


def test_profile_fills_defaults_and_inapplicable_fields_are_null():
    quick = resolve({})
    assert set(quick) == set(FIELDS)
    assert quick["method"] == "c3dm" and quick["constrain"] == "zoom" and quick["drift"] is False
    assert quick["eval_backend"] == quick["backend"] == "pybullet"
    assert quick["noisy_samples"] == 1
    paper = resolve({"profile": "paper", "method": "diffusion-policy"})
    assert (paper["demos"], paper["batch_size"], paper["lr"]) == (1000, 100, 1e-4)
    assert paper["noisy_samples"] == 10 and paper["constrain"] is None
    ibc = resolve({"task": "synthetic", "method": "ibc"})
    assert ibc["timesteps"] is None and ibc["backend"] is None and ibc["drift"] is None
    assert resolve({"constrain": "mask"})["zoom_ratio"] is None


def test_resolving_is_idempotent_and_the_key_is_canonical():
    a = resolve({"demos": 10, "seed": 3})
    assert resolve(a) == a
    assert run_key(a) == run_key(resolve({"seed": 3, "demos": 10}))
    assert run_key(a) != run_key(resolve({"demos": 10, "seed": 4}))
    # spelling a default out is the same run
    assert run_key(resolve({"demos": 30})) == run_key(resolve({}))


def test_drop_inapplicable_collapses_grid_combinations():
    a = resolve(drop_inapplicable({"method": "conv-mlp", "drift": True, "timesteps": 5}))
    b = resolve(drop_inapplicable({"method": "conv-mlp", "drift": False, "timesteps": 10}))
    assert run_key(a) == run_key(b)


# A second valid value for every field (with a base where that field applies).
BASE = {"task": "place-red-in-green", "method": "c3dm"}
CHANGES = {
    "task": "sweeping-piles", "method": "diffusion-policy", "profile": "paper",
    "backend": "mujoco", "eval_backend": "mujoco", "observation": "depth",
    "distractors": "unseen", "eval_distractors": "none", "constrain": "mask", "drift": True,
    "timesteps": 5, "demos": 12, "epochs": 7, "batch_size": 16, "lr": 3e-4,
    "noisy_samples": 4, "zoom_ratio": 0.3, "schedule": "cos2", "encoder_width": 32,
    "image_size": 96, "eval_episodes": 20, "seed": 9, "eval_split": "validation",
    "eval_depth_noise": "camera", "train_depth_noise": "camera", "task_form": "paper",
    "physics": "fast",
}
EVAL_ONLY = {"timesteps", "eval_backend", "eval_distractors", "eval_episodes", "eval_split",
             "eval_depth_noise", "profile"}
FIELD_BASE = {"eval_depth_noise": {**BASE, "observation": "depth"},  # where they apply
              "train_depth_noise": {**BASE, "observation": "depth"},
              "task_form": {"task": "kitting-part", "method": "c3dm"}}


def test_every_field_has_a_change_case():
    assert set(CHANGES) | {"policy"} == set(FIELDS)


@pytest.mark.parametrize("field", sorted(CHANGES))
def test_stage_keys_change_exactly_when_their_fields_change(field):
    base = resolve(FIELD_BASE.get(field, BASE))
    if field == "profile":  # the profile fills defaults: compare with the values pinned
        changed = resolve({**BASE, **{k: base[k] for k in ("demos", "epochs", "batch_size",
                                                           "lr", "encoder_width",
                                                           "eval_episodes")}, "profile": "paper"})
    else:
        changed = resolve({**FIELD_BASE.get(field, BASE), field: CHANGES[field]})
    differs = {f for f in FIELDS if changed[f] != base[f]}
    k0, k1 = stage_keys(base), stage_keys(changed)
    assert k0["eval"] != k1["eval"] and run_key(base) != run_key(changed)
    assert (k0["demos"] != k1["demos"]) == bool(differs & {"task", "backend", "demos", "seed",
                                                           "distractors", "image_size",
                                                           "task_form", "physics"})
    assert (k0["model"] != k1["model"]) == bool(differs & set(MODEL_FIELDS))
    if field in EVAL_ONLY:
        assert k0["model"] == k1["model"] and k0["demos"] == k1["demos"]


def test_spec_module_is_torch_free_and_knows_every_task():
    code = ("import sys, c3dm.spec; c3dm.spec.resolve({}); "
            "bad = [m for m in ('torch', 'pybullet', 'mujoco', 'cv2') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
    from c3dm.sim import TASKS as SIM_TASKS

    assert set(TASKS) == {"synthetic", *SIM_TASKS}


def test_the_policy_block_lists_every_setting_and_feeds_the_keys():
    """Every setting of the method is in the resolved spec; one C3DM for every task (version
    4) but sweeping-piles, whose preset is named in the spec; run fields and ``policy.*`` are
    one setting; changing a setting changes the model and run keys, never the
    demonstrations'."""
    from c3dm.methods import method

    sim = resolve({"task": "place-red-in-green"})
    assert set(sim["policy"]) == {"preset", *method("c3dm").settings.model_fields}
    assert sim["policy"]["preset"] is None and sim["policy"]["yaw_noise"] == 3.0
    syn = resolve({"task": "synthetic"})
    assert syn["policy"] == sim["policy"] and policy_settings(syn)["noise_draws"] == 8
    assert "preset" not in policy_settings(syn)
    assert {n: m.task_presets for n, m in methods().items() if m.task_presets} == {
        "c3dm": {"sweeping-piles": "sweeping"}}
    assert resolve({"task": "synthetic", "policy": {"yaw_noise": 2.0}})["policy"][
        "yaw_noise"] == 2.0
    via_field = resolve({"constrain": "mask"})
    assert via_field == resolve({"policy": {"constrain": "mask"}})
    assert via_field["policy"]["noisy_samples"] == 10 and via_field["noisy_samples"] == 10
    assert resolve({"constrain": "mask", "noisy_samples": 2})["policy"]["noisy_samples"] == 2
    assert resolve({"encoder_width": 32})["policy"]["encoder_width"] == 32
    assert resolve({"profile": "paper"})["policy"]["encoder_width"] == 64
    assert resolve(syn) == syn
    changed = resolve({"task": "synthetic", "policy": {"noise_draws": 4}})
    k0, k1 = stage_keys(syn), stage_keys(changed)
    assert k0["demos"] == k1["demos"] and k0["model"] != k1["model"]
    other = resolve({"task": "place-red-in-green", "policy": {"noise_draws": 4}})
    assert stage_keys(other)["model"] != stage_keys(sim)["model"]


def test_drop_inapplicable_drops_settings_the_method_lacks():
    data = {"method": "diffusion-policy", "policy": {"yaw_noise": 3.0, "yaw_circle": True}}
    assert drop_inapplicable(data)["policy"] == {"yaw_circle": True}


def test_a_method_version_bump_changes_that_methods_keys_only(monkeypatch):
    import dataclasses

    import c3dm.methods as methods

    c3dm, dp = resolve({"method": "c3dm"}), resolve({"method": "diffusion-policy"})
    before = stage_keys(c3dm), stage_keys(dp), run_key(c3dm)
    old = methods.method("c3dm")
    monkeypatch.setitem(methods._REGISTRY, "c3dm",
                        dataclasses.replace(old, version=old.version + 1))
    after = stage_keys(c3dm), stage_keys(dp), run_key(c3dm)
    assert after[1] == before[1]  # Diffusion Policy's cache stays valid
    assert after[0]["demos"] == before[0]["demos"]  # so do the demonstrations
    assert after[0]["model"] != before[0]["model"] and after[2] != before[2]


def test_a_setting_added_later_keeps_the_keys_of_results_recorded_before_it(monkeypatch):
    """``precision`` came after these runs; at its default ("fp32", what they computed) the
    keys leave it out, so the recorded run's keys are still its keys; bf16 is a new model."""
    import json
    from pathlib import Path

    run = Path(__file__).resolve().parents[2] / "docs/experiments/2026-12-16-one-pipeline/runs"
    spec = json.loads((run / "c3dm-s0" / "spec.json").read_text())
    recorded = json.loads((run / "c3dm-s0" / "metrics.json").read_text())["cache_keys"]
    _at_versions(monkeypatch, {"c3dm": 3})
    resolved = _resolve_recorded(spec)
    assert resolved["policy"]["precision"] == "fp32"
    assert stage_keys(resolved) == recorded
    bf16 = _resolve_recorded({**spec, "policy": {**spec["policy"], "precision": "bf16"}})
    assert stage_keys(bf16)["demos"] == recorded["demos"]
    assert stage_keys(bf16)["model"] != recorded["model"]


# C3DM's version-3 defaults that version 4 changed (its golden case "v3")
C3DM_V3_DEFAULTS = method("c3dm").golden_variants["v3"]

# Keys of depth runs computed at commit e5e276a, before ``eval_depth_noise`` existed (C3DM at
# method version 3, Diffusion Policy at 1): its default ("none") must not change them.
DEPTH_KEYS_BEFORE_NOISE = [
    ({"task": "kitting-part", "method": "c3dm", "observation": "depth", "demos": 5,
      "policy": C3DM_V3_DEFAULTS},
     {"c3dm": 3}, "c12b8a47d213c348",
     {"demos": "bad77189dc5ffaf0", "model": "bea963bbb20ffcfc", "eval": "010bdd00c96cb881"}),
    ({"task": "hang-cup", "method": "diffusion-policy", "observation": "depth",
      "backend": "mujoco", "eval_backend": "pybullet", "demos": 5,
      "policy": {"yaw_circle": False}},
     {"diffusion-policy": 1}, "e59adb308c061554",
     {"demos": "5865f05732660653", "model": "c380c0c07720ce80", "eval": "874afd4a12399060"}),
]


def _resolve_recorded(spec: dict) -> dict:
    """:func:`resolve` for a recorded spec; one naming a preset since retired (C3DM's and the
    baselines' "yaw", their defaults from version 4 / 2 on) is filled by
    :func:`as_resolved_now`, the way imported rows are read."""
    from c3dm.methods import method

    preset = (spec.get("policy") or {}).get("preset")
    if preset is not None and preset not in method(spec["method"]).presets:
        return as_resolved_now(spec)
    return resolve(spec)


def _at_versions(monkeypatch, versions: dict) -> None:
    """Pin methods to the versions a key was recorded at (a later bump changes keys anyway),
    and every task to version 1 (all of these keys were recorded before any task's bump)."""
    import dataclasses

    import c3dm.methods as methods
    from c3dm.vocab import TASKS

    for name, version in versions.items():
        monkeypatch.setitem(methods._REGISTRY, name,
                            dataclasses.replace(methods.method(name), version=version))
    for name, info in list(TASKS.items()):
        monkeypatch.setitem(TASKS, name, dataclasses.replace(info, version=1))


def test_a_task_version_bump_changes_every_key_of_that_task_only(monkeypatch):
    """kitting-part is at version 2 (its pick yaw relabelled over 2 pi): every stage key of a
    kitting run differs from version 1's, other tasks' keys do not move."""
    kit, prg = resolve({"task": "kitting-part"}), resolve({"task": "place-red-in-green"})
    now = {"kit": (run_key(kit), stage_keys(kit)), "prg": (run_key(prg), stage_keys(prg))}
    _at_versions(monkeypatch, {})
    assert now["prg"] == (run_key(prg), stage_keys(prg))
    assert now["kit"][0] != run_key(kit)
    assert all(now["kit"][1][k] != stage_keys(kit)[k] for k in ("demos", "model", "eval"))


@pytest.mark.parametrize(("spec", "versions", "key", "stages"), DEPTH_KEYS_BEFORE_NOISE)
def test_eval_depth_noise_at_its_default_keeps_the_keys_of_earlier_depth_runs(
        monkeypatch, spec, versions, key, stages):
    _at_versions(monkeypatch, versions)
    r = resolve(spec)
    assert r["eval_depth_noise"] == "none"
    assert run_key(r) == key and stage_keys(r) == stages
    # the spec as it was resolved then (no such field) hashes the same, as imported rows do
    old = {k: v for k, v in r.items() if k != "eval_depth_noise"}
    assert run_key(old) == key and stage_keys(old) == stages
    noisy = resolve({**spec, "eval_depth_noise": "camera"})
    assert stage_keys(noisy)["eval"] != stages["eval"] and run_key(noisy) != key
    assert {k: stage_keys(noisy)[k] for k in ("demos", "model")} == {
        k: stages[k] for k in ("demos", "model")}  # a sweep over it trains once


def test_recorded_result_rows_keep_their_keys_with_the_depth_noise_field(monkeypatch):
    """Every run row committed under docs/results (most recorded before ``eval_depth_noise``):
    its default there (null for RGB, ``none`` for depth) where the row does not name it, the
    row's own value where it does (the sim-gap study's ``camera``), and their run and stage
    keys unchanged."""
    import json
    from pathlib import Path

    rows = []
    for path in sorted((Path(__file__).resolve().parents[2] / "docs/results").glob(
            "*/rows.jsonl")):
        rows += [r for r in map(json.loads, path.read_text().splitlines())
                 if r.get("kind") == "run"]
    assert len(rows) >= 20
    for row in rows:
        _at_versions(monkeypatch, {row["spec"]["method"]: row["method_version"]})
        task = TASKS[row["spec"]["task"]]
        monkeypatch.setitem(TASKS, task.name, dataclasses.replace(
            task, version=row["metrics"].get("task_version", 1)))
        r = _resolve_recorded(row["spec"])
        noise = "none" if row["spec"]["observation"] == "depth" else None  # its default
        assert r["eval_depth_noise"] == row["spec"].get("eval_depth_noise", noise)  # or chosen
        assert r["eval_depth_noise"] == noise or row["spec"]["observation"] == "depth"
        assert run_key(r) == row["run_key"] and stage_keys(r) == row["stage_keys"]


def test_train_depth_noise_is_a_training_field_that_keeps_earlier_keys_at_none():
    depth = {"task": "kitting-part", "observation": "depth"}
    r = resolve(depth)
    assert r["train_depth_noise"] == "none" and resolve({})["train_depth_noise"] is None
    old = {k: v for k, v in r.items() if k != "train_depth_noise"}  # as recorded before it
    assert run_key(old) == run_key(r) and stage_keys(old) == stage_keys(r)
    noisy = resolve({**depth, "train_depth_noise": "camera"})
    assert stage_keys(noisy)["demos"] == stage_keys(r)["demos"]  # the same demonstrations
    assert stage_keys(noisy)["model"] != stage_keys(r)["model"]
    mix = resolve({**depth, "train_depth_noise": "camera-mix"})
    assert stage_keys(mix)["demos"] == stage_keys(r)["demos"]
    assert len({stage_keys(x)["model"] for x in (r, noisy, mix)}) == 3


def test_inference_only_settings_share_the_model_and_not_the_evaluation():
    """IBC's search settings change what is evaluated, not what is trained."""
    a = resolve({"method": "ibc", "policy": {"samples": 256}})
    b = resolve({"method": "ibc", "policy": {"samples": 4096, "iters": 5, "shrink": 0.3}})
    c = resolve({"method": "ibc", "policy": {"negatives": 64}})
    assert stage_keys(a)["model"] == stage_keys(b)["model"] != stage_keys(c)["model"]
    assert stage_keys(a)["eval"] != stage_keys(b)["eval"] and run_key(a) != run_key(b)
    assert all(not method(m).settings.inference_settings() for m in methods() if m != "ibc")


def test_a_depth_noise_axis_collapses_for_rgb_runs():
    rgb = [resolve(drop_inapplicable({"observation": "rgb", "eval_depth_noise": v}))
           for v in ("none", "camera")]
    assert run_key(rgb[0]) == run_key(rgb[1]) and rgb[0]["eval_depth_noise"] is None
    depth = [resolve(drop_inapplicable({"observation": "depth", "eval_depth_noise": v}))
             for v in ("none", "camera")]
    assert run_key(depth[0]) != run_key(depth[1])
    assert stage_keys(depth[0])["model"] == stage_keys(depth[1])["model"]


def test_task_form_applies_to_the_tasks_with_forms_and_keeps_the_recorded_keys(monkeypatch):
    """``task_form`` came after these rows: its default (``strict``; null for a task without
    forms) leaves every key as recorded; the paper form is new demonstrations; a task without
    forms refuses it; left out, ``distractors`` follows the form (the paper's table)."""
    import json
    from pathlib import Path

    from c3dm.vocab import FORM_TASKS

    assert FORM_TASKS == ("kitting-part", "hang-cup", "two-part-assembly")
    path = Path(__file__).resolve().parents[2] / "docs/results/2026-12-16-baselines-study"
    rows = [json.loads(line) for line in (path / "rows.jsonl").read_text().splitlines()]
    for task in ("kitting-part", "place-red-in-green"):
        row = next(r for r in rows if r.get("kind") == "run" and r["spec"]["task"] == task)
        # recorded at kitting-part's version 1 and the method's version then
        _at_versions(monkeypatch, {row["spec"]["method"]: row["method_version"]})
        resolved = _resolve_recorded(row["spec"])
        assert resolved["task_form"] == ("strict" if task in FORM_TASKS else None)
        assert run_key(resolved) == row["run_key"] and stage_keys(resolved) == row["stage_keys"]
    strict = resolve({"task": "hang-cup"})
    paper = resolve({"task": "hang-cup", "task_form": "paper"})
    assert strict["distractors"] == "seen" and paper["distractors"] == "none"
    assert paper["eval_distractors"] == "none"
    assert resolve({"task": "kitting-part", "task_form": "paper"})["distractors"] == "seen"
    seen = resolve({"task": "hang-cup", "task_form": "paper", "distractors": "seen"})
    assert stage_keys(seen)["demos"] != stage_keys(strict)["demos"] != stage_keys(paper)["demos"]
    assert resolve({"task": "hang-cup", "task_form": "strict"}) == strict
    for bad, path_msg in (({"task_form": "paper"}, "does not apply to task"),
                          ({"task": "hang-cup", "task_form": "loose"}, "strict")):
        with pytest.raises(SpecError) as exc:
            resolve(bad)
        assert exc.value.details[0]["path"] == "task_form"
        assert path_msg in exc.value.details[0]["message"]
    assert "task_form" not in drop_inapplicable({"task": "synthetic", "task_form": "paper"})


def test_physics_applies_to_simulated_tasks_and_is_keyless_at_reference():
    """``physics`` came after every recorded row: at ``reference`` the keys are those of a
    spec that does not name it; ``fast`` is new demonstrations; a task without a simulator
    refuses it."""
    plain, ref = resolve({}), resolve({"physics": "reference"})
    assert plain == ref and plain["physics"] == "reference"
    assert run_key(plain) == run_key({k: v for k, v in plain.items() if k != "physics"})
    fast = resolve({"physics": "fast"})
    assert stage_keys(fast)["demos"] != stage_keys(plain)["demos"]
    assert resolve({"task": "synthetic"})["physics"] is None
    for bad, msg in (({"physics": "quick"}, "'reference' or 'fast'"),
                     ({"task": "synthetic", "physics": "fast"}, "does not apply to task")):
        with pytest.raises(SpecError) as exc:
            resolve(bad)
        assert exc.value.details[0]["path"] == "physics" and msg in exc.value.details[0]["message"]


def test_a_task_preset_is_named_in_the_spec_and_keyed_by_its_values():
    """C3DM's sweeping-piles preset (its last window, chosen on validation episodes) shows in
    the resolved spec; a run given the same values without it has the same keys (the cache
    reuses its model); an explicit setting or ``preset: null`` overrides it; other tasks and
    methods do not get it, and C3DM-Mask on sweeping-piles (no zoom) still resolves."""
    from c3dm.policies.c3dm.configuration import ZOOM_SWEEPING

    by_task = resolve({"task": "sweeping-piles"})
    assert by_task["policy"]["preset"] == "sweeping"
    assert by_task["zoom_ratio"] == by_task["policy"]["zoom_ratio"] == ZOOM_SWEEPING
    explicit = resolve({"task": "sweeping-piles", "policy": {"preset": None,
                                                              "zoom_ratio": ZOOM_SWEEPING}})
    assert explicit["policy"]["preset"] is None
    assert run_key(explicit) == run_key(by_task) and stage_keys(explicit) == stage_keys(by_task)
    paper = resolve({"task": "sweeping-piles", "zoom_ratio": 0.2})
    assert paper["policy"]["preset"] == "sweeping" and paper["zoom_ratio"] == 0.2
    assert run_key(paper) != run_key(by_task)
    assert resolve({"task": "sweeping-piles", "policy": {"preset": None}})["zoom_ratio"] == 0.2
    assert resolve({"task": "place-red-in-green"})["policy"]["preset"] is None
    dp = resolve({"task": "sweeping-piles", "method": "diffusion-policy"})
    assert dp["policy"]["preset"] is None
    mask = resolve({"task": "sweeping-piles", "constrain": "mask"})
    assert mask["zoom_ratio"] is None and mask["policy"]["constrain"] == "mask"
