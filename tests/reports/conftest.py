"""Hand-written result rows for the report tests (no training)."""

import pytest
from report_rows import make_row, outcomes  # noqa: F401  (the fixtures use them)


@pytest.fixture
def drift_rows():
    """The drift ablation's shape: C3DM / C3DM-Mask x drift / no drift x 3 seeds, 20
    episodes each; no drift better, C3DM better."""
    rows = []
    table = {("zoom", True): (12, 11, 13), ("zoom", False): (16, 15, 17),
             ("mask", True): (8, 7, 9), ("mask", False): (10, 9, 8)}
    for (constrain, drift), ks in table.items():
        for seed, k in enumerate(ks):
            rows.append(make_row(f"{constrain}-{int(drift)}-{seed}",
                                 {"task": "synthetic", "constrain": constrain, "drift": drift,
                                  "seed": seed}, outcomes(k, 20)))
    return rows


@pytest.fixture
def demos_rows():
    """Success against demos for C3DM and Diffusion Policy, 2 seeds, 10 episodes."""
    rows = []
    for method, ks in (("c3dm", (3, 6, 9)), ("diffusion-policy", (0, 1, 2))):
        for demos, k in zip((5, 10, 30), ks, strict=True):
            for seed in (0, 1):
                rows.append(make_row(f"{method}-{demos}-{seed}",
                                     {"task": "synthetic", "method": method, "demos": demos,
                                      "seed": seed}, outcomes(k, 10)))
    return rows
