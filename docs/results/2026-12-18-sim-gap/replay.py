"""Replay hang-cup policies' actions in both simulators, whole and one part at a time.

Which part of a hang-cup action the MuJoCo gap is in: each evaluation's recorded actions (its
``rollouts.mcap``) are executed again, open loop, on the same test scenes in pybullet and in
MuJoCo (a scene is the same in both: it comes from the task and the seed), as they are and with
one part of the action put back to the oracle's (the nearer hanger arm's pose, as in
``hang_cup_modes.py``):

- ``policy``: the action as recorded (in its own simulator it must give the recorded success);
- ``pick``: the policy's pick, the oracle's place;
- ``place``: the oracle's pick, the policy's place;
- ``place position``: the oracle's pick and place rotation, the policy's place position;
- ``place rotation``: the oracle's pick and place position, the policy's place rotation;
- ``place xy`` and ``place height``: the oracle's pick and place with the policy's place
  position along the table's plane only, or its height only (then also a table of success by
  the height error).

    .venv/bin/python docs/results/2026-12-18-sim-gap/replay.py DATA_DIR ROWS... [--demos 30]

``DATA_DIR``: the coordinator's data folder that ran the rows (its run folders, found by the
run key in their ``metrics.json``); ``ROWS``: result-row files. Every hang-cup run among them
with the given demonstrations and no depth noise is replayed. Prints a markdown table: a row
per evaluation simulator and variant, success in each target simulator (episodes pooled over
the seeds).
"""

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "2026-12-18-precision"))
from hang_cup_modes import actions, modes, run_folders  # noqa: E402

from c3dm.sim.env import SimEnv  # noqa: E402

BACKENDS = ("pybullet", "mujoco")
VARIANTS = ("policy", "pick", "place", "place position", "place rotation", "place xy",
            "place height")


def variant(name: str, a: np.ndarray, ref: np.ndarray) -> np.ndarray:
    out = ref.copy()
    parts = {"policy": slice(0, 12), "pick": slice(0, 6), "place": slice(6, 12),
             "place position": slice(6, 9), "place rotation": slice(9, 12),
             "place xy": slice(6, 8), "place height": slice(8, 9)}[name]
    out[parts] = a[parts]
    return out


def main(data: Path, row_files: list[Path], demos: int, variants: tuple[str, ...]) -> None:
    folders = run_folders(data)
    runs = {}
    for path in row_files:
        for row in map(json.loads, path.read_text().splitlines()):
            s = row.get("spec", {})
            if (row.get("kind") == "run" and s.get("task") == "hang-cup"
                    and s.get("demos") == demos and s.get("eval_depth_noise") in (None, "none")):
                runs[row["run_key"]] = row
    if not runs:
        sys.exit(f"no hang-cup run with {demos} demonstrations and exact depth in the rows")
    envs = {b: SimEnv(task="hang-cup", backend=b, form=next(iter(runs.values()))["spec"]
                      ["task_form"], views=(), observe_last=False) for b in BACKENDS}
    wins = defaultdict(list)  # (evaluated in, variant, replayed in) -> successes
    recorded = defaultdict(list)
    heights = defaultdict(list)  # replayed in -> (the policy's place height error cm, success)
    try:
        for key, row in sorted(runs.items()):
            s, folder = row["spec"], folders[key]
            eps = [json.loads(x) for x in (folder / "episodes.jsonl").open()]
            src = s["eval_backend"]
            for a, e in zip(actions(folder / "rollouts.mcap"), eps, strict=True):
                recorded[src].append(bool(e["success"]))
                for b, env in envs.items():
                    env.reset(seed=e["seed"])
                    hook, other = modes(env)
                    ref = min((hook, other), key=lambda t: np.linalg.norm(a[6:9] - t[6:9]))
                    for i, v in enumerate(variants):
                        if i:  # the first variant runs on the reset that found the modes
                            env.reset(seed=e["seed"])
                        ok = bool(env.step(variant(v, a, ref))[4]["success"])
                        wins[src, v, b].append(ok)
                        if v == "place height":
                            heights[b].append((float(a[8] - ref[8]) * 100, ok))
            print(f"{key} ({src}, seed {s['seed']}) replayed", file=sys.stderr)
    finally:
        for env in envs.values():
            env.close()
    print("| evaluated in | recorded success | variant | "
          + " | ".join(f"replayed in {b}" for b in BACKENDS) + " |")
    print("|---" * (3 + len(BACKENDS)) + "|")
    for src in BACKENDS:
        if not recorded[src]:
            continue
        for v in variants:
            cells = [wins[src, v, b] for b in BACKENDS]
            print(f"| {src} | {100 * np.mean(recorded[src]):.1f} % | {v} | "
                  + " | ".join(f"{100 * np.mean(c):.1f} % ({sum(c)} / {len(c)})"
                               for c in cells) + " |")
    if heights:
        print("\nThe policy's place height error (cm, its place above the oracle's: +), with "
              "the oracle's pick and the rest of its place; success by bin, every evaluation's "
              "episodes pooled:\n")
        edges = (-np.inf, -1.0, -0.5, -0.25, 0.0, 0.25, 0.5, 1.0, np.inf)
        bins = list(zip(edges[:-1], edges[1:], strict=True))
        print("| replayed in | " + " | ".join(f"[{lo:g}, {hi:g})" for lo, hi in bins) + " |")
        print("|---" * len(edges) + "|")
        for b in BACKENDS:
            cells = [[ok for dz, ok in heights[b] if lo <= dz < hi] for lo, hi in bins]
            print(f"| {b} | " + " | ".join(f"{sum(c)} / {len(c)}" for c in cells) + " |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data_dir", type=Path, help="the coordinator's data folder")
    ap.add_argument("rows", nargs="+", type=Path, help="result-row files")
    ap.add_argument("--demos", type=int, default=30,
                    help="the runs' demonstrations (default 30)")
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help=f"which, comma-separated (default: all: {','.join(VARIANTS)})")
    args = ap.parse_args()
    variants = tuple(args.variants.split(","))
    if unknown := set(variants) - set(VARIANTS):
        ap.error(f"unknown variants {sorted(unknown)}; valid: {', '.join(VARIANTS)}")
    main(args.data_dir, args.rows, args.demos, variants)
