"""Implicit BC (Florence et al.): the settings (torch-free) and the method's registration."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from c3dm.methods import INFERENCE, KEYLESS, Method, PolicySettings, register

DFO = {INFERENCE: True}  # the search's settings: evaluation only, the trained model is the same


class IBCSettings(PolicySettings):
    negatives: int = Field(256, ge=1, le=65536, description="counter-examples per "
                           "demonstration")
    dfo_negatives: float = Field(
        0.0, ge=0, le=1, description="the fraction of the counter-examples found by a DFO "
        "search on the current model (hard negatives; IBC's `fraction_dfo_samples`), the "
        "rest uniform", json_schema_extra={KEYLESS: True})
    pose_negatives: float = Field(
        0.0, ge=0, le=1, description="the fraction of the uniform counter-examples that "
        "draw one pose only (the pick or the place, at random) and keep the other at the "
        "demonstration's, so that each pose must be told apart on its own (not in IBC)",
        json_schema_extra={KEYLESS: True})
    bounds: Literal["space", "data"] = Field(
        "space", description="where the uniform counter-examples and the search's candidates "
        "are drawn: the action space's bounds, or the demonstrations' range per dimension "
        "widened by 5 % each side (IBC's published recipe, `uniform_boundary_buffer` 0.05)",
        json_schema_extra={KEYLESS: True})
    samples: int = Field(1024, ge=1, le=65536, description="DFO candidates at inference",
                         json_schema_extra=DFO)
    iters: int = Field(3, ge=0, le=100, description="DFO resampling rounds",
                       json_schema_extra=DFO)
    noise0: float = Field(0.33, ge=0, le=10, description="DFO's first perturbation scale",
                          json_schema_extra=DFO)
    shrink: float = Field(0.5, gt=0, le=1, description="DFO's scale factor per round",
                          json_schema_extra=DFO)
    temperature: float = Field(1.0, gt=0, le=1000, description="of the energies' softmax, "
                               "in training and in the search")


METHOD = register(Method(
    name="ibc", display="IBC", version=2, settings=IBCSettings,
    modeling="c3dm.policies.ibc.modeling:IBCPolicy",
    golden_variants={"small": {"negatives": 16, "samples": 64},
                     "data-bounds": {"negatives": 16, "samples": 64, "bounds": "data",
                                     "dfo_negatives": 0.5}},
))
