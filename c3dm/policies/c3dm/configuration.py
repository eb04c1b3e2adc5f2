"""C3DM and C3DM-Mask: the settings (torch-free) and the method's registration.

Every default is the paper's where the paper gives one; the choices it leaves open, and the
measurements behind them, are in ``docs/method.md``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from c3dm.methods import KEYLESS, Method, PolicySettings, register


class C3DMSettings(PolicySettings):
    constrain: Literal["zoom", "mask"] = Field("zoom", description="how the context is "
                                               "constrained around the fixation point")
    drift: bool = Field(False, description="DDPM noising with drift (the paper's C3DM has none)")
    schedule: Literal["linear", "cos2"] = "linear"
    zoom_ratio: float = Field(0.2, gt=0, le=1, description="the last window's half-side")
    mask_floor: float = Field(0.2, gt=0, le=1, description="the mask's smallest half-side")
    jitter0: float = Field(0.2, ge=0, le=10, description="window jitter at t = 0, in "
                           "half-windows")
    jitter1: float = Field(0.5, ge=0, le=10, description="jitter's growth per unit of t")
    jitter_max: float = Field(0.9, ge=0, lt=1, description="the jitter's cap (the fixation "
                              "point must stay inside the window)")
    t_power: float = Field(0.5, gt=0, le=10, description="training times t_min + (1 - t_min)"
                           " u^t_power")
    t_min: float = Field(0.05, ge=0, lt=1)
    t_small: float = Field(0.75, ge=0, le=1, description="share of training times drawn from "
                           "U(t_min, t_small_max)")
    t_small_max: float = Field(0.2, gt=0, le=1)
    noisy_samples: int = Field(1, ge=1, le=256, description="copies of each image per batch "
                               "(K in the paper)")
    noise_draws: int = Field(8, ge=1, le=256, description="noisy poses per encoded view")
    time_embed: int = Field(64, ge=2, le=1024)
    chain_input: Literal["onehot", "planes"] = Field("planes", description="where the chain "
                                                     "id enters (planes: the encoder too)")
    yaw_noise: float = Field(3.0, gt=0, le=100, description="the yaw's noise in units of "
                             "sigma(t)")
    yaw_weight: float = Field(1.0, gt=0, le=100, description="weight of the yaw's eps error")
    window_input: bool = Field(
        False, description="zoom: the denoiser also sees the window's centre (x, y) and "
        "half-side, which the zoomed view and the window-frame pose hide (not in the paper)",
        json_schema_extra={KEYLESS: True})
    zoom_space: Literal["pixels", "features"] = Field(
        "pixels", description="where the zoom crops: the cached high-res pixels, re-encoded at "
        "every step (the paper's), or the feature map of the whole image encoded once at "
        "feature_size (feature-space zoom, not in the paper)", json_schema_extra={KEYLESS: True})
    feature_size: int = Field(128, ge=32, le=512, multiple_of=16, description="feature-space "
                              "zoom: the whole image's side in pixels when it is encoded",
                              json_schema_extra={KEYLESS: True})

    @model_validator(mode="after")
    def _zoom_only(self):
        """Settings that only the zoom has: the mask's view is the whole image, in its frame."""
        for name, value in (("zoom_space", "features"), ("window_input", True)):
            if getattr(self, name) == value and self.constrain != "zoom":
                raise ValueError(f"{name}={value!r} needs constrain='zoom' (got constrain="
                                 f"{self.constrain!r}: the mask has no zoom)")
        return self

    @model_validator(mode="after")
    def _small_times(self):
        if self.t_small > 0 and not self.t_min < self.t_small_max:
            raise ValueError(f"t_small_max={self.t_small_max!r} must be in (t_min, 1] "
                             f"(t_min={self.t_min!r})")
        return self


ZOOM_SWEEPING = 0.7  # sweeping-piles' last window: docs/results/2026-12-18-sweeping-zoom

METHOD = register(Method(
    name="c3dm", display="C3DM", version=4, settings=C3DMSettings,
    modeling="c3dm.policies.c3dm.modeling:C3DMPolicy",
    run_fields={f: f for f in ("constrain", "drift", "noisy_samples", "zoom_ratio", "schedule",
                               "encoder_width")},
    eval_fields=("timesteps",),
    inapplicable=lambda s: {"zoom_ratio"} if s.get("constrain") == "mask" else set(),
    # the paper's table: K = 1 noisy sample per image for zoom, 10 for the mask
    defaults=lambda s: {"noisy_samples": 10} if s.get("constrain") == "mask" else {},
    label=lambda s: "C3DM-Mask" if s.get("constrain") == "mask" else "C3DM",
    # the one task preset, chosen on validation episodes (docs/method.md, "Task presets"): a
    # push's yaw is set by where the zone lies, so the last window keeps the zone in view
    presets={"sweeping": {"zoom_ratio": ZOOM_SWEEPING}},
    task_presets={"sweeping-piles": "sweeping"},
    golden_variants={"mask": {"constrain": "mask"},
                     "mask-k3": {"constrain": "mask", "noisy_samples": 3},  # K copies
                     "drift": {"drift": True},
                     "onehot": {"chain_input": "onehot"},
                     "feature-zoom": {"zoom_space": "features", "feature_size": 64},
                     "window-input": {"drift": True, "window_input": True},
                     # version 3's defaults: one noise draw, the yaw as an angle
                     "v3": {"yaw_circle": False, "yaw_noise": 1.0, "noise_draws": 1,
                            "t_small": 0.0, "t_small_max": 0.3, "jitter0": 0.1}},
))
