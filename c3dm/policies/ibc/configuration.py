"""Implicit BC (Florence et al.): the settings (torch-free) and the method's registration."""

from __future__ import annotations

from pydantic import Field

from c3dm.methods import Method, PolicySettings, register


class IBCSettings(PolicySettings):
    negatives: int = Field(256, ge=1, le=65536, description="uniform counter-examples per "
                           "demonstration")
    samples: int = Field(1024, ge=1, le=65536, description="DFO candidates at inference")
    iters: int = Field(3, ge=0, le=100, description="DFO resampling rounds")
    noise0: float = Field(0.33, ge=0, le=10, description="DFO's first perturbation scale")
    shrink: float = Field(0.5, gt=0, le=1, description="DFO's scale factor per round")
    temperature: float = Field(1.0, gt=0, le=1000)


METHOD = register(Method(
    name="ibc", display="IBC", version=2, settings=IBCSettings,
    modeling="c3dm.policies.ibc.modeling:IBCPolicy",
    golden_variants={"small": {"negatives": 16, "samples": 64}},
))
