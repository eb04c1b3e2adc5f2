"""Golden outputs: what each method version computes, stored beside it and checked by a test.

For every registered method and every case -- its defaults, each preset, each of its
``golden_variants`` -- a tiny policy (fixed seeds, six synthetic images) trains for three
steps and predicts two actions; the losses and the actions are stored in the method's folder
(``golden.json``) under its version. The test (``tests/c3dm/test_golden.py``) recomputes them:
a change that alters what a method computes fails it, and the fix is either to undo the change
or to bump the method's ``version`` (so cached models and results of the old code are not
reused) and store new outputs::

    python -m c3dm.golden --write c3dm     # or --write-all
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from c3dm.methods import Method, method, methods

TINY = {"encoder_width": 8, "hidden": 32, "embed": 32}
STEPS, BATCH, TIMESTEPS = 3, 4, 3
TOLERANCE = 1e-4  # on losses and normalised actions, times max(1, |stored|): float noise
# across CPUs (Transporter's losses near 19 move by 2e-4 between two x86 machines)


def cases(m: Method) -> dict[str, dict]:
    """Case name -> settings (on top of :data:`TINY`)."""
    out = {"default": {}}
    out.update({f"preset:{name}": dict(values) for name, values in m.presets.items()})
    out.update(m.golden_variants)
    return out


def compute(name: str, settings: dict) -> dict:
    """Three training steps and two predictions of a tiny policy, as plain numbers."""
    import torch

    from c3dm.policies import make_policy
    from c3dm.synthetic import make_demos
    from c3dm.train import Trainer

    demos = make_demos(range(6), size=32)
    torch.manual_seed(0)
    policy = make_policy(name, demos.space, demos.frame, 3, {**TINY, **settings})
    stats = Trainer(policy, demos, STEPS, BATCH, 1e-3, 0, epoch_steps=1).run(progress=False)
    obs = {"image": demos.image[:2], "image_hr": demos.image_hr[:2]}
    action, _ = policy.predict(obs, generator=torch.Generator().manual_seed(1),
                               options={"timesteps": TIMESTEPS})
    norm = demos.space.normalize(action)
    return {"losses": [float(x) for x in stats["losses"]],
            "action_normalised": [[float(v) for v in row] for row in norm]}


def path_of(m: Method) -> Path:
    return Path(_folder(m)) / "golden.json"


def _folder(m: Method) -> str:
    module = sys.modules[m.settings.__module__]
    return str(Path(module.__file__).parent)


def load(m: Method) -> dict | None:
    p = path_of(m)
    return json.loads(p.read_text()) if p.is_file() else None


def write(m: Method) -> Path:
    data = {"method": m.name, "version": m.version,
            "cases": {case: {"settings": s, **compute(m.name, s)} for case, s in cases(m).items()}}
    p = path_of(m)
    p.write_text(json.dumps(data, indent=1) + "\n")
    return p


def differences(stored: dict, now: dict, tol: float = TOLERANCE) -> list[str]:
    """Human lines for every number that moved more than ``tol``."""
    out = []
    for key in ("losses", "action_normalised"):
        a, b = stored[key], now[key]
        flat_a = [x for row in a for x in (row if isinstance(row, list) else [row])]
        flat_b = [x for row in b for x in (row if isinstance(row, list) else [row])]
        if len(flat_a) != len(flat_b):
            out.append(f"{key}: {len(flat_a)} numbers stored, {len(flat_b)} now")
            continue
        worst = max((abs(x - y) / max(1.0, abs(x)) for x, y in zip(flat_a, flat_b,
                                                                  strict=True)), default=0.0)
        if worst > tol:
            out.append(f"{key}: moved by up to {worst:.3g} (tolerance {tol}, relative above 1)")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m c3dm.golden", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", nargs="+", metavar="METHOD", help="store these methods' "
                       "outputs at their current versions")
    group.add_argument("--write-all", action="store_true", help="store every method's")
    args = parser.parse_args(argv)
    names = list(methods()) if args.write_all else args.write
    for name in names:
        try:
            m = method(name)
        except ValueError as exc:
            print(f"c3dm.golden: error: {exc}", file=sys.stderr)
            return 2
        print(f"{name} version {m.version}: {write(m)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
