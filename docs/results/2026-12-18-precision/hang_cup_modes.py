"""Hang-cup's place has two valid modes: either arm of the Y hanger holds the cup (its success
check accepts both, and the arms look alike from above, so demonstrations of the hook arm at
hanger yaw y and y + pi are the same image with two answers). The run rows measure the place
error against the oracle's hook arm only, so a policy that hangs the cup on the other arm shows
an 11 cm / 175 deg "error". This script reads each run's rollouts (its actions), rebuilds each
episode's scene, and measures the place error to the nearer arm's release pose (the hook's
pose for the hanger turned by pi); it also checks that the oracle's other-arm pose succeeds.

    .venv/bin/python docs/results/2026-12-18-precision/hang_cup_modes.py DATA_DIR ROWS...

``DATA_DIR``: the coordinator's data folder that ran the rows (its run folders, found by the
run key in their ``metrics.json``); ``ROWS``: result-row files; every hang-cup run among them
is read. Prints a markdown table, a line per cell (``--by``: the spec fields that name one,
default ``method,task_form``; e.g. ``method,eval_backend,eval_depth_noise`` for the sim gap).
"""

import argparse
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from c3dm.sim.env import SimEnv
from c3dm.sim.geometry import quat_to_euler_zxy, yaw_of


def wrap(x: float) -> float:
    return (x + math.pi) % (2 * math.pi) - math.pi


def actions(path: Path) -> list[np.ndarray]:
    out = {}
    with open(path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/c3dm/demo"]):
            out[msg.sequence] = np.asarray(json.loads(msg.data)["action"], float)
    return [out[k] for k in sorted(out)]


def modes(env: SimEnv) -> tuple[np.ndarray, np.ndarray]:
    """The oracle's action (hook arm) and the same with the other arm's place pose."""
    hook = np.asarray(env.oracle_action(), float)
    task = env.task
    hanger = task.scene.body("hanger")
    pos, q = task._place_pose(np.asarray(hanger.pos), yaw_of(hanger.quat) + math.pi)
    other = hook.copy()
    other[6:9], other[9:12] = pos, quat_to_euler_zxy(q)
    return hook, other


def run_folders(data: Path) -> dict[str, Path]:
    """The run folders under ``data`` that have rollouts and episodes, by run key."""
    folders = {}
    for metrics in (data / "runs").glob("*/metrics.json"):
        folder = metrics.parent
        if (folder / "rollouts.mcap").exists() and (folder / "episodes.jsonl").exists():
            folders[json.loads(metrics.read_text())["run_key"]] = folder
    return folders


def main(data: Path, row_files: list[Path], by: tuple[str, ...] = ("method", "task_form")) -> None:
    folders = run_folders(data)
    runs = {}
    for path in row_files:
        for row in map(json.loads, path.read_text().splitlines()):
            if row.get("kind") == "run" and row["spec"]["task"] == "hang-cup":
                runs[row["run_key"]] = row
    cells = defaultdict(list)  # the --by values -> per-episode (success, mode, pos cm, rot deg,
    #                                                        pick cm)
    other_ok = defaultdict(int)
    missing = sorted(set(runs) - set(folders))
    if missing:  # rows imported from another data folder: their rollouts are not here
        print(f"{len(missing)} of {len(runs)} hang-cup runs have no run folder with rollouts "
              f"under {data / 'runs'}; left out: {', '.join(missing)}", file=sys.stderr)
    for key, row in sorted(runs.items()):
        if key not in folders:
            continue
        s, folder = row["spec"], folders[key]
        eps = [json.loads(x) for x in (folder / "episodes.jsonl").open()]
        env = SimEnv(task="hang-cup", backend=s["eval_backend"], form=s["task_form"],
                     views=(), observe_last=False)
        try:
            for a, e in zip(actions(folder / "rollouts.mcap"), eps, strict=True):
                env.reset(seed=e["seed"])
                hook, other = modes(env)
                err = {m: float(np.linalg.norm(a[6:9] - t[6:9])) * 100
                       for m, t in (("hook", hook), ("other", other))}
                mode = min(err, key=err.get)
                ref = hook if mode == "hook" else other
                rot = max(abs(math.degrees(wrap(a[9 + j] - ref[9 + j]))) for j in range(3))
                cells[tuple(str(s.get(k)) for k in by)].append(
                    (e["success"], mode, err[mode], rot, e["pick_pos_err_cm"]))
            if s["seed"] == 0 and not other_ok[s["task_form"], "n"]:  # once a form
                for e in eps[:20]:
                    env.reset(seed=e["seed"])
                    other = modes(env)[1]
                    info = env.step(other)[4]
                    other_ok[s["task_form"]] += int(info["success"])
                other_ok[s["task_form"], "n"] = 20
        finally:
            env.close()
    print(f"| {' | '.join(by)} | episodes | on the other arm | success on the hook / other arm | "
          "place error to the nearer arm (cm / largest Euler angle, deg; medians): successes | "
          "failures | pick error of the failures (cm, median) |")
    print("|---" * (len(by) + 6) + "|")
    for cell, xs in sorted(cells.items()):
        def med(rows, i):
            return f"{np.median([r[i] for r in rows]):.2f}" if rows else "-"
        ok = [r for r in xs if r[0]]
        bad = [r for r in xs if not r[0]]
        by_mode = {m: [r for r in xs if r[1] == m] for m in ("hook", "other")}
        rate = " / ".join(f"{100 * np.mean([r[0] for r in v]):.0f} %" if v else "-"
                          for v in by_mode.values())
        print(f"| {' | '.join(cell)} | {len(xs)} | {100 * len(by_mode['other']) / len(xs):.0f} % "
              f"| {rate} | {med(ok, 2)} / {med(ok, 3)} | {med(bad, 2)} / {med(bad, 3)} "
              f"| {med(bad, 4)} |")
    for form in ("strict", "paper"):
        if other_ok[form, "n"]:
            print(f"\nThe oracle's other-arm place, {form} form: {other_ok[form]} / 20 succeed.")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data_dir", type=Path, help="the coordinator's data folder")
    ap.add_argument("rows", nargs="+", type=Path, help="result-row files")
    ap.add_argument("--by", default="method,task_form",
                    help="the spec fields that name a cell (default: method,task_form)")
    args = ap.parse_args()
    main(args.data_dir, args.rows, tuple(args.by.split(",")))
