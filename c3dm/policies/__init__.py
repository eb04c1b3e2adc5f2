"""The policy registry: one module a method, registered by name, imported lazily.

Adding a baseline is one file in this package and one line here.
"""

from __future__ import annotations

import importlib

import torch

REGISTRY = {
    "c3dm": "c3dm.policies.c3dm_policy:C3DMPolicy",
    "diffusion-policy": "c3dm.policies.diffusion_policy:DiffusionPolicy",
    "conv-mlp": "c3dm.policies.conv_mlp:ConvMLPPolicy",
    "ibc": "c3dm.policies.ibc:IBCPolicy",
}


def policy_class(name: str):
    if name not in REGISTRY:
        from c3dm.policies.base import ConfigError
        raise ConfigError(f"unknown method {name!r}; valid: {', '.join(REGISTRY)}")
    module, cls = REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_policy(name: str, space, frame, in_ch: int, **settings):
    """Build a registered policy with checked settings (unknown or bad ones raise ConfigError)."""
    cls = policy_class(name)
    return cls(space, frame, cls.Config.build(settings), in_ch)


def load_policy(path):
    """Restore a policy saved with ``Policy.save``: same config, frames, weights, outputs."""
    from c3dm.frames import ActionSpace, ImageFrame

    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    cls = policy_class(ckpt["policy"])
    policy = cls(ActionSpace.from_dict(ckpt["space"]), ImageFrame.from_dict(ckpt["frame"]),
                 cls.Config.build(ckpt["config"]), ckpt["in_ch"])
    policy.load_state_dict(ckpt["state"])
    policy.eval()
    return policy
