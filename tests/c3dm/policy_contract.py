"""The policy contract every registered method's policy keeps (used by test_policies and by
the throwaway-method test): build, one loss step backward, action shape and bounds, the same
``predict`` options for all, save/load round trip."""

import numpy as np
import torch

from c3dm.golden import TINY
from c3dm.methods import method
from c3dm.policies import load_policy, make_policy
from c3dm.policies.base import PolicyOutput
from c3dm.policies.images import DemoTensors


def contract_cases(name: str) -> list[tuple[str, dict]]:
    """(case, settings): the defaults, each preset, each golden variant."""
    from c3dm.golden import cases

    return list(cases(method(name)).items())


def check_policy_contract(name: str, settings: dict, demos, tmp_path) -> None:
    policy = make_policy(name, demos.space, demos.frame, 3, {**TINY, **settings})
    policy.set_image_stats(demos)
    batch = DemoTensors(demos).batch(torch.arange(len(demos)))
    loss = policy.compute_loss(batch, torch.Generator().manual_seed(0))
    assert loss.dim() == 0 and torch.isfinite(loss)
    loss.backward()
    grads = [p.grad for p in policy.encoder.parameters() if p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)
    torch.optim.Adam(policy.parameters(), 1e-3).step()

    obs = {"image": demos.image[:4], "image_hr": demos.image_hr[:4]}
    options = {"timesteps": 3, "views": True}  # the same options for every method
    out = policy.predict(obs, generator=torch.Generator().manual_seed(1), options=options)
    assert isinstance(out, PolicyOutput)
    action, trace = out
    assert action.shape == (4, 12)
    assert np.all(action >= np.asarray(demos.space.low) - 1e-9)
    assert np.all(action <= np.asarray(demos.space.high) + 1e-9)
    assert isinstance(trace, dict)

    path = tmp_path / "policy.pt"
    policy.save(path)
    again = load_policy(path)
    action2, _ = again.predict(obs, generator=torch.Generator().manual_seed(1), options=options)
    assert np.array_equal(action, action2)
    assert type(again) is type(policy) and again.cfg == policy.cfg
    # one observation without a batch dimension, no options: the defaults
    single, _ = again.predict({"image": demos.image[0], "image_hr": demos.image_hr[0]})
    assert single.shape == (1, 12)
