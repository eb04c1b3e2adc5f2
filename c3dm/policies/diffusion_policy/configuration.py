"""Diffusion Policy (Chi et al.): the settings (torch-free) and the method's registration."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from c3dm.methods import Method, PolicySettings, register


class DiffusionPolicySettings(PolicySettings):
    schedule: Literal["linear", "cos2"] = "linear"
    noisy_samples: int = Field(10, ge=1, le=256, description="noisy actions per encoding "
                               "(the paper's best for Diffusion Policy: 10)")
    time_embed: int = Field(64, ge=2, le=1024)
    t_min: float = Field(0.05, ge=0, lt=1)


METHOD = register(Method(
    name="diffusion-policy", display="Diffusion Policy", version=2,
    settings=DiffusionPolicySettings,
    modeling="c3dm.policies.diffusion_policy.modeling:DiffusionPolicy",
    run_fields={f: f for f in ("noisy_samples", "schedule", "encoder_width")},
    eval_fields=("timesteps",),
    golden_variants={"yaw-angle": {"yaw_circle": False}},
))
