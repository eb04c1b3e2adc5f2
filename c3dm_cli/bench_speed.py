"""``c3dm bench speed``: training and inference speed of every method, side by side.

In one process of one thread (``torch.set_num_threads(1)``: a worker's share of a core), for
each method of the catalogue and each ``--precision`` (the setting every method has), at the
quick profile (the synthetic task's 64 px images and the method's settings for it, exactly as
``c3dm.spec.resolve`` gives them; batch 32):

* ``train``: images/s over ``--steps`` Adam steps per round, the median of ``--rounds`` rounds
  interleaved across the variants (so that load on the machine hits them alike); the FLOPs of
  one step counted by ``torch.utils.flop_counter`` and the ``fraction_of_peak``: achieved
  FLOP/s over the fp32 matmul peak of one thread, measured in the same run (``peak``);
* ``inference``: ms per action (pick and place, ``--timesteps`` steps) at batch 1 and 50;
* C3DM runs once per ``--zoom-space``: ``c3dm`` crops pixels (the paper's), ``c3dm:features``
  is feature-space zoom (``policy.zoom_space: features``, see docs/speed.md);
* ``evaluation_share``: the estimated cost of a quick run's evaluation (50 episodes at batch 1)
  over its training (1500 steps x 32), per method, from the two figures above (simulation time
  left out: ``c3dm bench sim`` gives it);
* ``sim`` (with ``--sim``): oracle episodes/s per task and backend, ``c3dm bench sim``'s figure.

Figures are for this machine at its load when run: quote ratios between the variants of one
run, and the load average (``load``) it was measured at.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

QUICK_STEPS, QUICK_BATCH, QUICK_EVAL = 1500, 32, 50


def register(commands, bench) -> None:
    from c3dm.methods import PolicySettings, methods

    precisions = PolicySettings.model_fields["precision"].annotation.__args__
    p = bench.add_parser("speed", help="training and inference speed of every method "
                         "(images/s, fraction of peak, ms per action)", description=__doc__,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--methods", nargs="+", choices=sorted(methods()), metavar="METHOD",
                   help=f"methods (default all: {', '.join(sorted(methods()))})")
    p.add_argument("--precision", nargs="+", choices=precisions, default=list(precisions),
                   help="the precision variants to run side by side (default: all)")
    p.add_argument("--zoom-space", nargs="+", choices=("pixels", "features"),
                   default=["pixels", "features"], help="C3DM's zoom spaces side by side "
                   "(default both; features is reported as c3dm:features)")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    p.add_argument("--steps", type=int, default=10, help="training steps a round (default 10)")
    p.add_argument("--timesteps", type=int, default=10, help="inference steps T (default 10)")
    p.add_argument("--sim", action="store_true", help="also oracle episodes/s per task and "
                   "backend (c3dm bench sim, 2 episodes each)")
    p.set_defaults(handler=run)


def _check(args) -> None:
    from c3dm.errors import UsageError

    for name in ("rounds", "steps", "timesteps"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name} must be >= 1, got {getattr(args, name)}")


def matmul_peak(seconds: float = 1.0, n: int = 512) -> float:
    """fp32 GFLOP/s of one thread on an ``n x n`` matmul (the best of a few repeats)."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    best, t_end = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t0 = time.perf_counter()
        for _ in range(10):
            a @ b
        best = max(best, 10 * 2 * n**3 / (time.perf_counter() - t0) / 1e9)
    return best


class Variant:
    """One (method, precision, settings): a policy at the quick profile, its optimiser and
    batches."""

    def __init__(self, name: str, precision: str, demos, settings: dict | None = None):
        import torch

        from c3dm.policies import make_policy
        from c3dm.policies.images import DemoTensors
        from c3dm.spec import policy_settings, resolve

        spec = resolve({"task": "synthetic", "method": name,
                        "policy": {"precision": precision, **(settings or {})}})
        torch.manual_seed(0)
        self.policy = make_policy(name, demos.space, demos.frame, demos.image.shape[-1],
                                  policy_settings(spec))
        self.policy.set_image_stats(demos)
        self.data, self.demos = DemoTensors(demos), demos
        self.opt = torch.optim.Adam(self.policy.parameters(), lr=1e-3)
        self.gen = torch.Generator().manual_seed(0)
        self.rates: list[float] = []

    def step(self) -> None:
        import torch

        idx = torch.randint(0, len(self.data), (QUICK_BATCH,), generator=self.gen)
        self.policy.train()
        loss = self.policy.compute_loss(self.data.batch(idx), self.gen)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()

    def flops_per_step(self) -> int:
        from torch.utils.flop_counter import FlopCounterMode

        with FlopCounterMode(display=False) as counter:
            self.step()
        return counter.get_total_flops()

    def infer_ms(self, batch: int, timesteps: int, repeats: int) -> float:
        """Median ms per action over ``repeats`` calls at ``batch`` observations."""
        import torch

        d = self.demos
        idx = [i % len(d) for i in range(batch)]
        obs = {"image": d.image[idx], "image_hr": d.image_hr[idx]}
        gen = torch.Generator().manual_seed(0)
        out = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            self.policy.predict(obs, generator=gen, options={"timesteps": timesteps})
            out.append(1000 * (time.perf_counter() - t0) / batch)
        return statistics.median(out)


def run(args) -> int:
    _check(args)
    import torch

    from c3dm import synthetic
    from c3dm.methods import methods

    torch.set_num_threads(1)
    names = args.methods or sorted(methods())
    demos = synthetic.make_demos(range(30))
    peak = matmul_peak()
    variants = {}
    for m in names:
        for p in args.precision:
            for space in (args.zoom_space if m == "c3dm" else ["pixels"]):
                label = m if space == "pixels" else f"{m}:{space}"
                extra = {} if space == "pixels" else {"zoom_space": space}
                variants[label, p] = Variant(m, p, demos, extra)
    flops = {}
    for key, v in variants.items():
        v.step()  # warm-up: first-call allocations and oneDNN kernel choice
        flops[key] = v.flops_per_step()
    for r in range(args.rounds):
        for v in variants.values():
            t0 = time.perf_counter()
            for _ in range(args.steps):
                v.step()
            v.rates.append(args.steps * QUICK_BATCH / (time.perf_counter() - t0))
        print(f"[speed] round {r + 1}/{args.rounds}", file=sys.stderr)
    train, inference, share = {}, {}, {}
    for (m, p), v in variants.items():
        ips = statistics.median(v.rates)
        gflops = ips / QUICK_BATCH * flops[(m, p)] / 1e9
        train.setdefault(m, {})[p] = {
            "images_per_s": ips, "gflop_per_image": flops[(m, p)] / QUICK_BATCH / 1e9,
            "gflop_per_s": gflops, "fraction_of_peak": gflops / peak,
            "rounds": [round(x, 1) for x in v.rates]}
        ms1 = v.infer_ms(1, args.timesteps, max(3, args.rounds))
        ms50 = v.infer_ms(50, args.timesteps, max(1, args.rounds // 2))
        inference.setdefault(m, {})[p] = {"ms_batch1": ms1, "ms_batch50": ms50}
        train_s = QUICK_STEPS * QUICK_BATCH / ips
        share.setdefault(m, {})[p] = QUICK_EVAL * ms1 / 1000 / train_s
        print(f"[speed] {m} {p}: {ips:.0f} img/s, {gflops / peak:.0%} of peak, "
              f"{ms1:.1f} / {ms50:.1f} ms per action", file=sys.stderr)
    out = {"benchmark": "speed", "threads": 1, "load": os.getloadavg(),
           "peak": {"fp32_matmul_gflop_per_s": peak}, "train": train, "inference": inference,
           "evaluation_share": share,
           "meta": {"task": "synthetic", "batch": QUICK_BATCH, "steps_per_round": args.steps,
                    "rounds": args.rounds, "timesteps": args.timesteps,
                    "torch": torch.__version__}}
    if args.sim:
        from c3dm.sim.bench import bench_sim
        from c3dm.vocab import BACKENDS, TASKS

        tasks = [t for t, info in TASKS.items() if info.backends]
        out["sim"] = {t: {b: {"episodes_per_s": v["reference"]["episodes_per_s"]}
                          for b, v in per.items()}
                      for t, per in bench_sim(tasks, BACKENDS)["sim"].items()}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for m in train:
            for p in train[m]:
                t, i = train[m][p], inference[m][p]
                print(f"{m:18s} {p:5s} train {t['images_per_s']:7.1f} img/s "
                      f"({t['fraction_of_peak']:.0%} of peak)  infer {i['ms_batch1']:7.1f} / "
                      f"{i['ms_batch50']:6.1f} ms per action (batch 1 / 50)  eval share "
                      f"{share[m][p]:.1%}")
        print(f"fp32 matmul peak, one thread: {peak:.0f} GFLOP/s; load {os.getloadavg()[0]:.1f}")
    return 0
