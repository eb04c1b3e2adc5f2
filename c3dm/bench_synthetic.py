"""``c3dm bench synthetic``: every method, the same budget, held-out images, one table.

Each method trains for the same number of Adam steps at the same batch size (the same number
of encoder passes per step for all methods) on N training images (seeds 0..N-1) and is
evaluated on held-out images whose seeds start at 1,000,000 (disjoint from training; settings
were chosen on a validation range starting at 2,000,000, never on these).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

# Each variant's own settings, on top of the synthetic task's (c3dm.spec.TASK_POLICY_SETTINGS,
# the same ones its runs through the coordinator get): see variant_settings.
VARIANTS = {
    "c3dm": ("c3dm", {}),
    "c3dm-drift": ("c3dm", {"drift": True}),
    "c3dm-mask": ("c3dm", {"constrain": "mask"}),
    "c3dm-mask-drift": ("c3dm", {"constrain": "mask", "drift": True}),
    "diffusion-policy": ("diffusion-policy", {}),
    "conv-mlp": ("conv-mlp", {}),
    "ibc": ("ibc", {}),
}
QUICK = ("c3dm", "c3dm-drift", "diffusion-policy")
FULL = ("c3dm", "c3dm-drift", "c3dm-mask", "diffusion-policy", "conv-mlp", "ibc")
QUICK_STEPS, FULL_STEPS = 1500, 1500


def variant_settings(variant: str) -> dict:
    """The policy settings a variant trains with: the synthetic task's, then its own."""
    from c3dm.spec import task_policy_settings

    name, own = VARIANTS[variant]
    return {**task_policy_settings("synthetic", name), **own}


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
                   help="evaluate on the validation seeds instead of the held-out ones")
    p.set_defaults(handler=run)


def _check(args) -> None:
    from c3dm.cli import UsageError

    for name in ("train", "eval", "batch", "timesteps"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps must be >= 1, got {args.steps}")
    if args.size < 16 or args.size % 16:
        raise UsageError(f"--size must be a multiple of 16, >= 16, got {args.size}")
    if not args.lr > 0:
        raise UsageError(f"--lr must be > 0, got {args.lr}")


def run_method(variant: str, train_set, eval_set, steps: int, batch: int, lr: float,
               timesteps: int, seed: int, progress: bool = True) -> dict:
    """Train one method on ``train_set``, score it on ``eval_set``; plain figures."""
    import numpy as np
    import torch

    from c3dm.policies import make_policy
    from c3dm.synthetic import WORKSPACE_SIDE, score
    from c3dm.train import predict_all, train

    torch.manual_seed(seed)
    name = VARIANTS[variant][0]
    settings = variant_settings(variant)
    if name in ("c3dm", "diffusion-policy"):
        settings["timesteps"] = timesteps
    policy = make_policy(name, train_set.space, train_set.frame, train_set.image.shape[-1],
                         **settings)
    def log(message: str) -> None:
        print(f"[bench] {variant} seed {seed}: {message}", file=sys.stderr, flush=True)

    stats = train(policy, train_set, steps, batch, lr, seed, progress, desc=f"{variant} s{seed}",
                  log=None if progress else log)
    pred, ms = predict_all(policy, eval_set, 50, seed)
    s = score(eval_set.space, pred, eval_set.action)
    train_pred, _ = predict_all(policy, train_set, 50, seed)
    s_train = score(train_set.space, train_pred, train_set.action)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    n1 = min(5, len(eval_set))
    for i in range(n1):
        policy.predict({"image": eval_set.image[i], "image_hr": eval_set.image_hr[i]},
                       generator=gen)
    ms1 = 1000 * (time.perf_counter() - t0) / n1
    px = train_set.frame.size / WORKSPACE_SIDE
    return {
        "success": float(s["success"].mean()), "pos_success": float(s["pos_ok"].mean()),
        "yaw_success": float(s["yaw_ok"].mean()),
        "place_pos_success": float(s["place_pos_ok"].mean()),
        "train_success": float(s_train["success"].mean()),
        "median_pos_err_px": float(np.median(s["pos_err"]) * px),
        "median_yaw_err_deg": float(np.median(s["yaw_err_deg"])),
        "train_seconds": stats["seconds"], "train_images_per_s": stats["images_per_s"],
        "infer_ms_per_action": ms, "infer_ms_per_action_batch1": ms1,
        "loss_last": stats["loss_last"],
    }


def summarise(per_seed: list[dict]) -> dict:
    """Median over seeds of every figure, plus min/max of success and the per-seed rows."""
    out = {k: statistics.median(r[k] for r in per_seed) for k in per_seed[0]}
    succ = [r["success"] for r in per_seed]
    out.update(success_min=min(succ), success_max=max(succ), seeds=len(per_seed),
               per_seed=per_seed)
    return out


def _job(job) -> tuple[str, int, dict]:
    """One (method, seed) in a worker process with one thread."""
    from c3dm.synthetic import make_demos
    from c3dm.train import set_threads

    variant, seed, args, steps, seed0 = job
    set_threads(1)
    try:
        train_set = make_demos(range(args.train), args.size)
        eval_set = make_demos(range(seed0, seed0 + args.eval), args.size)
        row = run_method(variant, train_set, eval_set, steps, args.batch, args.lr,
                         args.timesteps, seed, progress=False)
    except Exception as exc:  # reported by the parent as one line, the other runs go on
        return variant, seed, {"error": f"{type(exc).__name__}: {exc}"}
    return variant, seed, row


def _terminate(signum, frame):
    raise SystemExit(128 + signum)


def run(args) -> int:
    _check(args)
    import multiprocessing as mp
    import os
    import signal

    from c3dm.synthetic import EVAL_SEED0, VALIDATION_SEED0

    methods = args.methods or (QUICK if args.quick else FULL)
    steps = args.steps or (QUICK_STEPS if args.quick else FULL_STEPS)
    seed0 = VALIDATION_SEED0 if args.validation else EVAL_SEED0
    jobs = [(v, s, args, steps, seed0) for v in methods for s in args.seeds]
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
    if failed:
        print(f"c3dm: error: {len(failed)} of {len(jobs)} runs failed: " + "; ".join(failed),
              file=sys.stderr)
        return 1
    results = {v: summarise([rows[v, s] for s in args.seeds]) for v in methods}
    threads = 1
    meta = {"train_images": args.train, "eval_images": args.eval, "steps": steps,
            "batch": args.batch, "lr": args.lr, "timesteps": args.timesteps, "size": args.size,
            "seeds": args.seeds, "threads_per_run": threads, "workers": workers,
            "eval_seed0": seed0,
            "settings": {v: variant_settings(v) for v in methods},
            "wall_seconds": time.perf_counter() - t_start,
            "success_def": "pick position error <= 2% of workspace side and yaw error <= 15 deg"}
    if args.json:
        print(json.dumps({"methods": results, "meta": meta}, indent=2))
    else:
        cols = ("success", "pos_success", "yaw_success", "place_pos_success",
                "median_pos_err_px", "median_yaw_err_deg", "train_seconds",
                "train_images_per_s", "infer_ms_per_action")
        print(f"{'method':18s} " + " ".join(f"{c[:12]:>12s}" for c in cols))
        for variant, r in results.items():
            print(f"{variant:18s} " + " ".join(f"{r[c]:12.3f}" for c in cols))
        print(f"({args.train} training images, {args.eval} held-out, {steps} steps x "
              f"{args.batch}, seeds {args.seeds}, {meta['wall_seconds']:.0f} s)")
    return 0
