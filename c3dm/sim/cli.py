"""Commands: ``c3dm sim check``, ``c3dm sim tolerance``, ``c3dm demos``, ``c3dm bench sim``,
``c3dm bench sim-gap``.

Simulators load inside the handlers, so ``c3dm --help`` stays fast. Bad values raise
``c3dm.errors.UsageError`` (one line, exit 2) naming the valid ones.
"""

from __future__ import annotations

import argparse
import json
import sys

from c3dm.vocab import BACKENDS as BACKEND_NAMES
from c3dm.vocab import DISTRACTOR_SETS, DISTRACTOR_TASKS, FORM_TASKS, OBSERVATIONS, task_info
from c3dm.vocab import SIM_TASKS as TASK_NAMES


def _usage(msg: str):
    from c3dm.errors import UsageError

    return UsageError(msg)


def _int(value: str, what: str, minimum: int) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError):
        v = None
    if v is None or v < minimum:
        raise _usage(f"invalid {what} {value!r}; valid {what}s: integers >= {minimum}")
    return v


def _env_options(args) -> dict:
    """Validate task/backend/options; returns SimEnv keyword arguments (minus task/backend)."""
    from c3dm.sim.backend import check_backend
    from c3dm.sim.tasks import check_task

    try:
        check_task(args.task)
        check_backend(args.backend)
    except ValueError as exc:
        raise _usage(str(exc)) from None
    opts = {"image_size": _int(args.image_size, "image size", 8)}
    if getattr(args, "observation", None) is not None:
        if args.observation not in OBSERVATIONS:
            raise _usage(
                f"unknown observation {args.observation!r}; valid observations: "
                f"{', '.join(OBSERVATIONS)}"
            )
        opts["observation"] = args.observation
    if args.distractors is not None:
        if args.task not in DISTRACTOR_TASKS:
            raise _usage(f"--distractors applies only to {', '.join(DISTRACTOR_TASKS)}")
        if args.distractors not in DISTRACTOR_SETS:
            raise _usage(
                f"unknown distractor set {args.distractors!r}; valid distractor sets: "
                f"{', '.join(DISTRACTOR_SETS)}"
            )
        opts["distractors"] = args.distractors
    if getattr(args, "form", None) is not None:
        if args.task not in FORM_TASKS:
            raise _usage(f"--form applies only to {', '.join(FORM_TASKS)}")
        try:
            opts["form"] = task_info(args.task).form(args.form).name
        except ValueError as exc:
            raise _usage(str(exc)) from None
    if getattr(args, "physics", None) is not None:
        from c3dm.sim.backend import PHYSICS

        if args.physics not in PHYSICS:
            raise _usage(
                f"unknown physics setting {args.physics!r}; valid physics settings: "
                f"{', '.join(PHYSICS)}"
            )
        opts["physics"] = args.physics
    return opts


def _progress(total: int, desc: str):
    from tqdm import tqdm

    bar = tqdm(
        total=total, desc=desc, file=sys.stderr, leave=False, disable=not sys.stderr.isatty()
    )
    return bar


def _print(result: dict, as_json: bool, lines) -> None:
    if as_json:
        print(json.dumps(result, sort_keys=True))
    else:
        for line in lines(result):
            print(line)


def _add_common(p: argparse.ArgumentParser, episodes: bool = True) -> None:
    p.add_argument("--task", required=True, metavar="TASK", help=f"one of {', '.join(TASK_NAMES)}")
    p.add_argument(
        "--backend",
        default="pybullet",
        metavar="BACKEND",
        help=f"one of {', '.join(BACKEND_NAMES)} (default pybullet)",
    )
    p.add_argument(
        "--seed",
        default="0",
        metavar="S",
        help="first episode seed, an integer >= 0; episode i uses S+i (default 0)",
    )
    p.add_argument(
        "--distractors",
        default=None,
        metavar="SET",
        help="tasks with distractors (all but sweeping-piles): seen (default), unseen, mix or "
        "none",
    )
    p.add_argument(
        "--form",
        default=None,
        metavar="FORM",
        help=f"{', '.join(FORM_TASKS)}: strict (default) or paper (the paper's tolerances and "
        "distractor defaults; docs/tasks.md)",
    )
    p.add_argument(
        "--observation", default=None, metavar="OBS", help="rgb (default) or depth (height map)"
    )
    p.add_argument(
        "--physics",
        default=None,
        metavar="P",
        help="reference (default: the settings of every result so far) or fast (cheaper "
        "contacts and sleeping bodies; trajectories differ, see c3dm bench sim)",
    )
    p.add_argument(
        "--image-size",
        default="64",
        metavar="PX",
        help="low-resolution image side in pixels (default 64; high res is 4x)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def cmd_check(args) -> int:
    opts = _env_options(args)
    episodes, seed = _int(args.episodes, "episode count", 1), _int(args.seed, "seed", 0)
    from c3dm.sim.check import oracle_check

    bar = _progress(episodes, f"{args.task}/{args.backend}")
    res = oracle_check(
        args.task, args.backend, episodes, seed, progress=lambda r: bar.update(), **opts
    )
    bar.close()
    _print(
        res,
        args.json,
        lambda r: [
            f"{r['task']} on {r['backend']}: oracle success {100 * r['success_rate']:.1f}% "
            f"over {r['episodes']} episodes, mean reward {r['mean_reward']:.3f}, "
            f"{r['episodes_per_s']:.2f} episodes/s",
            *([f"failed seeds: {r['failed_seeds']}"] if r["failed_seeds"] else []),
        ],
    )
    return 0


def _offsets_mm(text: str) -> list[float]:
    """``--offsets-mm 3,4,5`` -> [0.003, 0.004, 0.005] (metres; magnitudes > 0, at most 20)."""
    try:
        mm = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        mm = []
    if not mm or len(mm) > 20 or not all(0 < v <= 100 for v in mm):
        raise _usage(f"invalid --offsets-mm {text!r}; valid: 1 to 20 comma-separated "
                     "millimetres in (0, 100], e.g. 3,4,5")
    return sorted({v / 1000 for v in mm})


def cmd_tolerance(args) -> int:
    from c3dm.sim.check import GRIPPER_AXES, offset_check

    opts = _env_options(args)
    opts.pop("image_size")  # no images are rendered
    picks = [t for t in TASK_NAMES if task_info(t).tolerance() is not None]
    if args.task not in picks:  # sweeping-piles pushes: no pick or place to move
        raise _usage(f"c3dm sim tolerance applies to the pick-and-place tasks: {', '.join(picks)}")
    episodes, seed = _int(args.episodes, "episode count", 1), _int(args.seed, "seed", 0)
    if args.stage not in ("pick", "place"):
        raise _usage(f"invalid --stage {args.stage!r}; valid stages: pick, place")
    if args.axis not in (*GRIPPER_AXES, "up"):
        raise _usage(f"invalid --axis {args.axis!r}; valid axes: {', '.join(GRIPPER_AXES)}, up")
    mags = _offsets_mm(args.offsets_mm)
    offsets = [-d for d in reversed(mags)] + mags  # both signs
    bar = _progress(episodes * len(offsets), f"{args.task}/{args.backend}")
    res = offset_check(args.task, args.backend, range(seed, seed + episodes), args.stage,
                       args.axis, offsets, progress=lambda r: bar.update(), **opts)
    bar.close()

    def lines(r):
        n = len(r["seeds"])
        form = f" ({r['options'].get('form', 'strict')})" if r["task"] in FORM_TASKS else ""
        seeds = f"seed {seed}" if n == 1 else f"seeds {seed}-{seed + n - 1}"
        yield f"{r['task']}{form} on {r['backend']}, {r['stage']} moved along {r['axis']}, {seeds}:"
        for d, k in r["passes"].items():
            yield f"  {1000 * float(d):+6.1f} mm: {k} / {n} succeed"
        fails = "none failed" if r["fails_m"] is None else \
            f"fails from {1000 * r['fails_m']:.1f} mm"
        yield f"tolerance {1000 * r['tolerance_m']:.1f} mm (every seed, both signs); {fails}"

    _print(res, args.json, lines)
    return 0


def cmd_demos(args) -> int:
    opts = _env_options(args)
    n, seed = _int(args.n, "demonstration count", 1), _int(args.seed, "seed", 0)
    if not args.out.endswith(".mcap"):
        raise _usage(f"--out must name a .mcap file, got {args.out!r}")
    from c3dm.sim.demos import record_demos

    bar = _progress(n, f"demos {args.task}/{args.backend}")
    res = record_demos(
        args.task,
        args.backend,
        n,
        seed,
        args.out,
        progress=lambda r: bar.update(int(r["success"])),
        **opts,
    )
    bar.close()
    _print(
        res,
        args.json,
        lambda r: [
            f"wrote {r['records']} records from {r['episodes']} episodes "
            f"({r['successful_episodes']} successful) to {r['out']}"
        ],
    )
    return 0


def _choices(values, valid, what: str) -> tuple[str, ...]:
    """Comma-separated and/or repeated values, checked; order kept, duplicates dropped."""
    out = [v for item in values for v in item.split(",") if v]
    for v in out:
        if v not in valid:
            raise _usage(f"unknown {what} {v!r}; valid {what}s: {', '.join(valid)}")
    return tuple(dict.fromkeys(out))


def cmd_bench(args) -> int:
    episodes, frames = _int(args.episodes, "episode count", 1), _int(args.frames, "frame count", 1)
    size = _int(args.image_size, "image size", 8)
    rounds, seed = _int(args.rounds, "round count", 1), _int(args.seed, "seed", 0)
    tasks = args.task or list(TASK_NAMES)
    backends = args.backend or list(BACKEND_NAMES)
    for t in tasks:
        if t not in TASK_NAMES:
            raise _usage(f"unknown task {t!r}; valid tasks: {', '.join(TASK_NAMES)}")
    for b in backends:
        if b not in BACKEND_NAMES:
            raise _usage(f"unknown backend {b!r}; valid backends: {', '.join(BACKEND_NAMES)}")
    from c3dm.sim.backend import PHYSICS

    physics = _choices(args.physics or ["reference"], PHYSICS, "physics setting")
    renders = _choices(args.render or ["rendered"], ("rendered", "unrendered"), "render mode")
    from c3dm.sim.bench import bench_sim

    bar = _progress(len(tasks) * len(backends), "bench sim")
    res = bench_sim(
        tasks,
        backends,
        episodes,
        frames,
        size,
        progress=lambda r: bar.update(),
        physics=physics,
        renders=renders,
        rounds=rounds,
        seed=seed,
    )
    bar.close()

    def lines(r):
        names = r["variants"]
        yield f"{'task':20} {'backend':9} " + " ".join(f"{n:>22}" for n in names) + (
            f" {'fps low':>9} {'fps high':>9}"
        )
        for row in r["results"]:
            cells = []
            for n in names:
                v = row["variants"][n]
                cells.append(f"{v['episodes_per_s']:9.2f} ep/s x{v['ratio']:<6.2f}".rjust(22))
            yield (
                f"{row['task']:20} {row['backend']:9} " + " ".join(cells)
                + f" {row['frames_per_s_low']:9.1f} {row['frames_per_s_high']:9.1f}"
            )

    _print(res, args.json, lines)
    return 0


GAP_TASKS = ("kitting-part", "hang-cup")


def cmd_gap(args) -> int:
    from c3dm.vocab import DEPTH_NOISE, task_info

    episodes, size = _int(args.episodes, "episode count", 1), _int(args.image_size, "image size", 8)
    both = [t for t in TASK_NAMES if set(BACKEND_NAMES) <= set(task_info(t).backends)]
    tasks = _choices(args.tasks or [",".join(GAP_TASKS)], both, "task")
    noise = _choices(args.noise or ["camera"], DEPTH_NOISE[1:], "depth noise model")
    from c3dm.sim.gap import sim_gap

    bar = _progress(len(tasks) * episodes, "bench sim-gap")
    res = sim_gap(list(tasks), episodes, noise, size, progress=lambda t, s: bar.update())
    bar.close()

    def lines(r):
        yield (f"{'task':18} {'comparison':18} {'view':8} {'median':>7} {'p95':>7} {'>1mm':>6} "
               f"{'>5mm':>6} {'edge >1mm':>9} {'edge >5mm':>9} {'flat >1mm':>9}   "
               f"(mm; fractions of pixels; {r['episodes']} episodes)")
        for task, t in r["tasks"].items():
            for comp, views in t.items():
                if comp == "seeds":
                    continue
                for view in ("depth", "depth_hr"):
                    v = views[view]
                    yield (f"{task:18} {comp:18} {view:8} {v['median_mm']:7.2f} "
                           f"{v['p95_mm']:7.2f} {v['frac_gt_1mm']:6.3f} {v['frac_gt_5mm']:6.3f} "
                           f"{v['edge']['frac_gt_1mm']:9.3f} {v['edge']['frac_gt_5mm']:9.3f} "
                           f"{v['flat']['frac_gt_1mm']:9.3f}")
            p = t["pybullet_vs_mujoco"]["poses"]
            yield (f"{task:18} settled poses: initial poses equal: {p['initial_poses_equal']}, "
                   f"position difference median {p['median_pos_mm']:.2f} mm, max "
                   f"{p['max_pos_mm']:.2f} mm; rotation median {p['median_rot_deg']:.2f} deg, "
                   f"max {p['max_rot_deg']:.2f} deg")

    _print(res, args.json, lines)
    return 0


def register(commands, bench) -> None:
    sim = commands.add_parser(
        "sim",
        help="simulated tasks: check the oracle, measure a task's tolerance",
        description="Simulated tasks on pybullet and MuJoCo.",
    )
    sim_cmds = sim.add_subparsers(dest="sim", metavar="SUBCOMMAND")
    sim.set_defaults(handler=lambda args: sim.print_help() or 2)
    check = sim_cmds.add_parser(
        "check",
        help="run the oracle for N seeded episodes: success rate and mean reward",
        description="Run the oracle on seeds S..S+N-1 and print its success rate and mean "
        "reward (pick-and-place tasks: 1 on success; sweeping-piles: final fraction "
        "of cubes in the zone).",
    )
    _add_common(check)
    check.add_argument("--episodes", default="50", metavar="N", help="episodes (default 50)")
    check.set_defaults(handler=cmd_check)
    tol = sim_cmds.add_parser(
        "tolerance",
        help="a task's positional tolerance, measured with the oracle",
        description="Move the oracle's pick or place by each offset (both signs) along one "
        "axis of the gripper's frame at that pose (x: the pads' width, y: the closing axis, "
        "z: the approach axis) or the world's vertical (up), on seeds S..S+N-1; print how "
        "many succeed at each, the largest offset up to which every seed succeeds at both "
        "signs, and the smallest that fails (docs/tasks.md's measured tolerances: "
        "--distractors none --episodes 3 --seed 1).",
    )
    _add_common(tol)
    tol.add_argument("--stage", required=True, metavar="STAGE", help="pick or place")
    tol.add_argument("--axis", required=True, metavar="AXIS", help="x, y, z or up")
    tol.add_argument("--offsets-mm", required=True, metavar="MM,...",
                     help="offset magnitudes in millimetres, each tried at + and -, e.g. 3,4,5")
    tol.add_argument("--episodes", default="3", metavar="N", help="seeds per offset (default 3)")
    tol.set_defaults(handler=cmd_tolerance)

    demos = commands.add_parser(
        "demos",
        help="record oracle demonstrations into an MCAP file",
        description="Run the oracle on seeds S, S+1, ... until N episodes succeeded and record "
        "every observation/action (failed episodes flagged, skipped by the reader) "
        "into MCAP: low/high-res RGB, height maps, action, imgTreal, task, seed. "
        "Read back with c3dm.sim.read_demos(path) -> DemoSet.",
    )
    _add_common(demos)
    demos.add_argument("--n", required=True, metavar="N", help="successful episodes to record")
    demos.add_argument("--out", required=True, metavar="FILE.mcap", help="output file")
    demos.set_defaults(handler=cmd_demos)

    b = bench.add_parser(
        "sim",
        help="oracle episodes/s and rendered frames/s per task and backend",
        description="Oracle episodes per second and rendered frames per second at low and "
        "high resolution, per task and backend, in one run; --physics and --render variants "
        "side by side (interleaved rounds, medians and ratios).",
    )
    b.add_argument(
        "--task", action="append", metavar="TASK", help="task to include (repeatable; default all)"
    )
    b.add_argument(
        "--backend",
        action="append",
        metavar="BACKEND",
        help="backend to include (repeatable; default both)",
    )
    b.add_argument(
        "--episodes",
        default="2",
        metavar="N",
        help="oracle episodes per task and backend (default 2)",
    )
    b.add_argument(
        "--frames", default="20", metavar="F", help="frames rendered per resolution (default 20)"
    )
    b.add_argument("--image-size", default="64", metavar="PX", help="low-res side (default 64)")
    b.add_argument(
        "--physics",
        action="append",
        metavar="P[,P]",
        help="physics settings to run side by side: reference (default), fast (repeatable)",
    )
    b.add_argument(
        "--render",
        action="append",
        metavar="R[,R]",
        help="rendered (default: every observation view but the unread last one, as demos "
        "and evaluation render them) and/or unrendered (views=(), as an oracle check runs)",
    )
    b.add_argument(
        "--rounds",
        default="1",
        metavar="R",
        help="rounds; each runs every variant's episodes in turn; figures are medians over "
        "rounds, ratios against the first variant (default 1)",
    )
    b.add_argument("--seed", default="0", metavar="S", help="first episode seed (default 0)")
    b.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    b.set_defaults(handler=cmd_bench)

    g = bench.add_parser(
        "sim-gap",
        help="how far apart pybullet's and MuJoCo's height maps of one scene are, against "
        "a depth camera's noise",
        description="Reset the same test-split episodes in pybullet and MuJoCo with depth "
        "observations and compare their height maps (depth, depth_hr): median and 95th "
        "percentile absolute difference (mm), fractions of pixels over 1 mm and 5 mm, on all, "
        "edge (depth discontinuity) and flat pixels, and the settled bodies' pose differences; "
        "beside the same statistics between a clean pybullet render and its render through a "
        "depth noise model (docs/tasks.md).",
    )
    g.add_argument(
        "--tasks",
        "--task",
        action="append",
        metavar="TASK[,TASK]",
        help="tasks with both backends (repeatable; default kitting-part,hang-cup)",
    )
    g.add_argument("--episodes", default="5", metavar="N", help="episodes per task (default 5)")
    g.add_argument(
        "--noise",
        action="append",
        metavar="MODEL",
        help="depth noise models to compare against (repeatable; default camera; choices: "
        "camera)",
    )
    g.add_argument("--image-size", default="64", metavar="PX", help="low-res side (default 64)")
    g.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    g.set_defaults(handler=cmd_gap)
