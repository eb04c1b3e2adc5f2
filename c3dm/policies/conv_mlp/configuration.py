"""Conv-MLP (explicit behaviour cloning): the settings (torch-free) and the registration."""

from __future__ import annotations

from c3dm.methods import Method, PolicySettings, register


class ConvMLPSettings(PolicySettings):
    pass


METHOD = register(Method(
    name="conv-mlp", display="Conv-MLP", version=2, settings=ConvMLPSettings,
    modeling="c3dm.policies.conv_mlp.modeling:ConvMLPPolicy",
))
