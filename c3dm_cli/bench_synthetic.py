"""``c3dm bench synthetic``: every method, the same budget, the synthetic task's test images.

A thin front end over the one pipeline: each (method, seed) is a RunSpec of the synthetic task
(``demos`` training images of the run seed's training split, ``epochs`` chosen so that every
method takes the same number of Adam steps at the same batch size, ``eval_episodes`` images of
the test split, or of the validation split with ``--validation``), run by
:func:`workers.run.execute` in a worker process of one thread, exactly as the coordinator
runs it (this front end, like the rest of the console entry point, may name methods; the
pipeline itself does not); the figures are the runs' ``metrics.json`` (the synthetic task's
own metrics: position-only, yaw-only and place success, training-set success, median errors).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

# Each variant's own run fields, on top of the synthetic task's preset for its method (the
# method's ``task_presets``, the same one its runs through the coordinator get).
VARIANTS = {
    "c3dm": ("c3dm", {}),
    "c3dm-drift": ("c3dm", {"drift": True}),
    "c3dm-mask": ("c3dm", {"constrain": "mask"}),
    "c3dm-mask-drift": ("c3dm", {"constrain": "mask", "drift": True}),
    "diffusion-policy": ("diffusion-policy", {}),
    "conv-mlp": ("conv-mlp", {}),
    "ibc": ("ibc", {}),
    # the convolutions in bfloat16 (issue 14's named option), against the fp32 rows above
    "c3dm-bf16": ("c3dm", {"policy": {"precision": "bf16"}}),
    "diffusion-policy-bf16": ("diffusion-policy", {"policy": {"precision": "bf16"}}),
    "c3dm-features": ("c3dm", {"policy": {"zoom_space": "features"}}),
}
QUICK = ("c3dm", "c3dm-drift", "diffusion-policy")
FULL = ("c3dm", "c3dm-drift", "c3dm-mask", "diffusion-policy", "conv-mlp", "ibc")
QUICK_STEPS, FULL_STEPS = 1500, 1500
# metrics.json key -> the bench's figure
FIGURES = {"success_rate": "success", "pos_ok": "pos_success", "yaw_ok": "yaw_success",
           "place_pos_ok": "place_pos_success", "train_success_rate": "train_success",
           "median_pos_err_px": "median_pos_err_px",
           "median_yaw_err_deg": "median_yaw_err_deg", "train_seconds": "train_seconds",
           "train_images_per_s": "train_images_per_s",
           "infer_ms_per_action": "infer_ms_per_action_batch1", "final_loss": "loss_last"}


def spec_for(variant: str, seed: int, args, steps: int) -> dict:
    """The RunSpec of one (variant, seed), resolved."""
    from c3dm.spec import drop_inapplicable, resolve

    name, own = VARIANTS[variant]
    epochs = math.ceil(steps / math.ceil(args.train / args.batch))
    return resolve(drop_inapplicable({
        "task": "synthetic", "method": name, **own, "demos": args.train, "epochs": epochs,
        "batch_size": args.batch, "lr": args.lr, "timesteps": args.timesteps,
        "image_size": args.size, "eval_episodes": args.eval, "seed": seed,
        "eval_split": "validation" if args.validation else "test"}))


def register(commands, bench) -> None:
    p = bench.add_parser(
        "synthetic", help="train and evaluate every method on the synthetic fixation task",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help=f"C3DM with and without drift and Diffusion Policy only "
                        f"({QUICK_STEPS} steps; under 15 minutes on 2 cores)")
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by method")
    p.add_argument("--methods", nargs="+", choices=sorted(VARIANTS), metavar="METHOD",
                   help=f"methods to run (default: all, or the quick set); valid: "
                        f"{', '.join(VARIANTS)}")
    p.add_argument("--train", type=int, default=30, help="training images (default 30)")
    p.add_argument("--eval", type=int, default=200, help="held-out images (default 200)")
    p.add_argument("--steps", type=int, help=f"Adam steps per method (default {FULL_STEPS}, "
                                             f"{QUICK_STEPS} with --quick)")
    p.add_argument("--batch", type=int, default=32, help="images per step (default 32)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    p.add_argument("--timesteps", type=int, default=10, help="inference steps T (default 10)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0],
                   help="training seeds (network init and batches); figures are medians")
    p.add_argument("--size", type=int, default=64, help="low-res image side in px (default 64)")
    p.add_argument("--workers", type=int, help="parallel worker processes (default: the cores)")
    p.add_argument("--validation", action="store_true",
                   help="evaluate on the validation split instead of the test split")
    p.add_argument("--out", help="keep the run folders here (default: a temporary folder)")
    p.add_argument("--cache", help="the stage cache (default: inside the runs' folder)")
    p.set_defaults(handler=run)


def _check(args) -> None:
    from c3dm.errors import UsageError

    for name in ("train", "eval", "batch", "timesteps"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps must be >= 1, got {args.steps}")
    if args.size < 32 or args.size % 16:
        raise UsageError(f"--size must be a multiple of 16, >= 32, got {args.size}")
    if not args.lr > 0:
        raise UsageError(f"--lr must be > 0, got {args.lr}")


def summarise(per_seed: list[dict]) -> dict:
    """Median over seeds of every figure, plus min/max of success and the per-seed rows."""
    out = {k: statistics.median(r[k] for r in per_seed) for k, v in per_seed[0].items()
           if isinstance(v, int | float) and all(r[k] is not None for r in per_seed)}
    succ = [r["success"] for r in per_seed]
    out.update(success_min=min(succ), success_max=max(succ), seeds=len(per_seed),
               per_seed=per_seed)
    return out


def _job(job) -> tuple[str, int, dict]:
    """One (variant, seed) in a worker process with one thread."""
    import os

    variant, seed, spec, out, cache = job
    os.environ["C3DM_THREADS"] = "1"
    from workers.run import execute

    try:
        metrics = execute(spec, Path(out) / f"{variant}-s{seed}", cache)
    except Exception as exc:  # reported by the parent as one line, the other runs go on
        return variant, seed, {"error": f"{type(exc).__name__}: {exc}"}
    return variant, seed, {**{v: metrics.get(k) for k, v in FIGURES.items()},
                           "run_key": metrics["run_key"]}


def _terminate(signum, frame):
    raise SystemExit(128 + signum)


def run(args) -> int:
    _check(args)
    import multiprocessing as mp
    import os
    import signal

    methods = args.methods or (QUICK if args.quick else FULL)
    steps = args.steps or (QUICK_STEPS if args.quick else FULL_STEPS)
    tmp = None if args.out else tempfile.TemporaryDirectory(prefix="c3dm-bench-")
    out = Path(args.out or tmp.name)
    cache = args.cache or str(out / "cache")
    specs = {(v, s): spec_for(v, s, args, steps) for v in methods for s in args.seeds}
    jobs = [(v, s, specs[v, s], str(out), cache) for v in methods for s in args.seeds]
    workers = min(args.workers or len(os.sched_getaffinity(0)), len(jobs))
    t_start = time.perf_counter()
    rows: dict[tuple[str, int], dict] = {}
    failed: list[str] = []
    print(f"[bench] {len(jobs)} run(s) ({', '.join(methods)} x seeds {args.seeds}), {steps} "
          f"steps x {args.batch}, {workers} worker process(es) of 1 thread", file=sys.stderr,
          flush=True)
    signal.signal(signal.SIGTERM, _terminate)  # so the workers go down with us
    pool = mp.get_context("spawn").Pool(workers, maxtasksperchild=1)
    try:
        for variant, seed, row in pool.imap_unordered(_job, jobs):
            if "error" in row:
                failed.append(f"{variant} seed {seed}: {row['error']}")
                print(f"[bench] {variant} seed {seed} failed: {row['error']}", file=sys.stderr,
                      flush=True)
                continue
            rows[variant, seed] = row
            print(f"[bench] {len(rows)}/{len(jobs)} {variant} seed {seed}: success "
                  f"{row['success']:.3f} (pos {row['pos_success']:.3f}, yaw "
                  f"{row['yaw_success']:.3f}), trained in {row['train_seconds']:.0f} s, "
                  f"{time.perf_counter() - t_start:.0f} s elapsed", file=sys.stderr, flush=True)
        pool.close()
    finally:
        pool.terminate()
        pool.join()
        if tmp is not None:
            tmp.cleanup()
    if failed:
        print(f"c3dm: error: {len(failed)} of {len(jobs)} runs failed: " + "; ".join(failed),
              file=sys.stderr)
        return 1
    results = {v: summarise([rows[v, s] for s in args.seeds]) for v in methods}
    threads = 1
    meta = {"train_images": args.train, "eval_images": args.eval, "steps": steps,
            "batch": args.batch, "lr": args.lr, "timesteps": args.timesteps, "size": args.size,
            "seeds": args.seeds, "threads_per_run": threads, "workers": workers,
            "eval_split": "validation" if args.validation else "test",
            "settings": {v: specs[v, args.seeds[0]]["policy"] for v in methods},
            "runs": str(out) if args.out else None,
            "wall_seconds": time.perf_counter() - t_start,
            "success_def": "pick position error <= 2% of workspace side and yaw error <= 15 deg",
            "infer_ms_def": "median ms per action at batch 1 over the evaluation episodes"}
    if args.json:
        print(json.dumps({"methods": results, "meta": meta}, indent=2))
    else:
        cols = ("success", "pos_success", "yaw_success", "place_pos_success",
                "median_pos_err_px", "median_yaw_err_deg", "train_seconds",
                "train_images_per_s", "infer_ms_per_action_batch1")
        print(f"{'method':18s} " + " ".join(f"{c[:12]:>12s}" for c in cols))
        for variant, r in results.items():
            print(f"{variant:18s} " + " ".join(f"{r[c]:12.3f}" for c in cols))
        print(f"({args.train} training images, {args.eval} held-out, {steps} steps x "
              f"{args.batch}, seeds {args.seeds}, {meta['wall_seconds']:.0f} s)")
    return 0
