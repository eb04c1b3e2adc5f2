"""Neural Grasp Distance Fields (Weng et al.): the settings (torch-free) and the registration.

Every choice the published method leaves open here (it conditions on a point-cloud shape
code; we condition on the image embedding), and why: ``docs/baselines.md``.
"""

from __future__ import annotations

from pydantic import Field

from c3dm.methods import Method, PolicySettings, register


class NGDFSettings(PolicySettings):
    queries: int = Field(64, ge=2, le=4096, description="query poses per demonstration and "
                         "chain in training")
    near_share: float = Field(0.5, ge=0, le=1, description="share of the query poses drawn "
                              "around the demonstration (the rest uniform over the bounds)")
    near_min: float = Field(0.01, gt=0, le=1, description="smallest std of the poses around "
                            "the demonstration (normalised units); stds are log-uniform")
    near_max: float = Field(0.3, gt=0, le=2, description="largest std of those poses")
    rot_radius: float = Field(0.05, gt=0, le=1, description="metres a radian of rotation "
                              "counts as in the pose distance (a lever arm)")
    starts: int = Field(16, ge=1, le=1024, description="random starts of the descent")
    iters: int = Field(50, ge=0, le=1000, description="gradient steps on the pose per start")
    step: float = Field(0.05, gt=0, le=1, description="the descent's first Adam step "
                        "(normalised units), decaying linearly to a tenth")


METHOD = register(Method(
    name="ngdf", display="NGDF", version=2, settings=NGDFSettings,
    modeling="c3dm.policies.ngdf.modeling:NGDFPolicy",
    golden_variants={"small": {"queries": 8, "starts": 4, "iters": 5}},
))
