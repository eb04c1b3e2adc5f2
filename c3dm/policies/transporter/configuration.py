"""Transporter Networks (Zeng et al.): the settings (torch-free) and the registration.

Every choice the published recipe leaves open here, and why: ``docs/baselines.md``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from c3dm.methods import Method, PolicySettings, register


class TransporterSettings(PolicySettings):
    yaw_circle: bool = Field(False, description="unused: Transporter's yaws are discrete "
                             "rotation bins, never a number a network sees (false keeps its "
                             "keys)")
    rotations: int = Field(36, ge=1, le=360, description="discrete rotations: the place's "
                           "rotation relative to the pick, and the pick yaw's bins")
    crop: float = Field(0.22, gt=0, le=1, description="side of the place crop around the pick,"
                        " as a fraction of the image side (rounded to an odd pixel count)")
    features: int = Field(3, ge=1, le=64, description="channels of the key and query feature "
                          "maps that are cross-correlated (Ravens: 3)")
    stride: Literal[1, 2] = Field(2, description="the feature maps' stride: 2 (default, "
                                  "CPU-sized) correlates at half resolution and upsamples the "
                                  "pick and place logits bilinearly to full resolution; 1 is "
                                  "Ravens' full-resolution FCN")
    z_from: Literal["height", "mean"] = Field("height", description="z: the height map at the "
                                              "pixel plus the demonstrations' mean offset, or "
                                              "the demonstrations' mean z")


METHOD = register(Method(
    name="transporter", display="Transporter", version=1, settings=TransporterSettings,
    modeling="c3dm.policies.transporter.modeling:TransporterPolicy",
    golden_variants={"few-rotations": {"rotations": 4, "features": 2},
                     "full-resolution": {"stride": 1}},
))
