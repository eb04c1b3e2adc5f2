"""Sweeping a policy setting through the coordinator: the resolved spec.json of every run lists
every setting, and only the stages a setting touches run again."""

import json

from svc_helpers import TINY


def _stages(coord, run_id: str) -> dict[str, str]:
    events = coord.get(f"/runs/{run_id}/events?limit=1000")["items"]
    out = {}
    for e in events:
        if e.get("event") == "stage" and e.get("status") in ("start", "cached"):
            out.setdefault(e["stage"], e["status"])
    return out


def test_a_policy_axis_retrains_and_a_timesteps_axis_does_not(server):
    coord = server(workers=1)
    sweep = {"name": "policy-axis", "base": {**TINY, "method": "c3dm", "policy": {}},
             "grid": {"policy.noise_draws": [1, 2], "timesteps": [2, 3]}}
    _, _, made = coord.post("/sweeps", sweep, expect=201)
    assert made["runs_total"] == 4
    assert coord.wait_sweep(made["id"], timeout=400)["status"] == "succeeded"
    runs = coord.runs(made["id"])
    stages = [_stages(coord, r["id"]) for r in runs]
    assert sum(s.get("demos") == "start" for s in stages) == 1  # one demos stage for all
    assert sum(s.get("train") == "start" for s in stages) == 2  # one model per setting
    keys = {(r["spec"]["policy"]["noise_draws"], r["metrics"]["cache_keys"]["model"])
            for r in runs}
    assert len(keys) == 2
    # the run folder's spec.json lists every setting of the method and the preset (none)
    spec = coord.get(f"/runs/{runs[0]['id']}/artifacts/spec.json")
    spec = json.loads(spec) if isinstance(spec, bytes) else spec
    from c3dm.methods import method

    assert set(spec["policy"]) == {"preset", *method("c3dm").settings.model_fields}
    assert spec["policy"]["preset"] is None  # the synthetic task brings none (version 4)
    assert spec["policy"]["yaw_noise"] == 3.0 and spec["policy"]["t_small"] == 0.75


def test_bad_policy_settings_are_refused_naming_the_field(server):
    coord = server(workers=0)
    for sweep, path, words in [
        ({"base": {"policy": {"yaw_noise": -1}}}, "base.policy.yaw_noise", "greater than 0"),
        ({"grid": {"policy.yaw_noise": [1, -1]}}, "grid.policy.yaw_noise[1]", "greater than 0"),
        ({"grid": {"policy.yaw_nosie": [1]}}, "grid.policy.yaw_nosie", "not a setting"),
        ({"include": [{"policy": {"gain": 2}}]}, "include[0].policy.gain", "unknown setting"),
    ]:
        status, _, body = coord.post("/sweeps", {"name": "bad", **sweep})
        assert status == 422, body
        assert body["error"]["details"][0]["path"] == path, body
        assert words in body["error"]["details"][0]["message"]
