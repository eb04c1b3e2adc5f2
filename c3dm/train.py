"""Training and batched prediction, shared by every policy and task."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import torch
from tqdm import tqdm

from c3dm.data import DemoSet
from c3dm.policies.base import DemoTensors, Policy


def set_threads(n: int | None = None) -> int:
    """Use the cores this process owns (``C3DM_THREADS`` or all of them)."""
    n = n or int(os.environ.get("C3DM_THREADS", 0)) or len(os.sched_getaffinity(0))
    torch.set_num_threads(n)
    return n


def train(policy: Policy, demos: DemoSet, steps: int, batch_size: int = 64, lr: float = 1e-4,
          seed: int = 0, progress: bool = True, desc: str = "train", ema: float = 0.999,
          warmup: int = 50, log=None, log_every: int = 250) -> dict:
    """Adam on ``policy.compute_loss`` for ``steps`` steps of ``batch_size`` demonstrations.

    As in Diffusion Policy's training: a linear warm-up (``warmup`` steps, at most a tenth of
    the run), then cosine decay of the learning rate to 0, and an exponential moving average of
    the weights (decay ``min(ema, (1 + k) / (10 + k))`` at step k; 0 turns it off) that is
    loaded into the policy at the end. Batches are drawn with replacement from ``demos``;
    ``log(message)``, if given, hears about progress every ``log_every`` steps (for processes
    that cannot show a bar). Returns the loss curve and timings.
    """
    if steps < 1 or batch_size < 1:
        raise ValueError("steps and batch_size must be >= 1")
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    policy.set_image_stats(demos)
    data = DemoTensors(demos)
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: min(1.0, (k + 1) / max(1, min(warmup, steps // 10)))
        * 0.5 * (1 + math.cos(math.pi * min(k, steps) / steps)))
    params = [p for p in policy.parameters()]
    averaged = [p.detach().clone() for p in params] if ema > 0 else None
    policy.train()
    losses = []
    t0 = time.perf_counter()
    bar = tqdm(range(steps), desc=desc, disable=not progress, leave=False, mininterval=2.0)
    for _ in bar:
        idx = torch.randint(0, len(data), (batch_size,), generator=gen)
        loss = policy.compute_loss(data.batch(idx), gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if averaged is not None:
            decay = min(ema, (1 + len(losses)) / (10 + len(losses)))
            with torch.no_grad():
                torch._foreach_lerp_(averaged, [p.detach() for p in params], 1 - decay)
        losses.append(loss.item())
        if len(losses) % 20 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
        if log is not None and len(losses) % log_every == 0:
            log(f"step {len(losses)}/{steps}, loss {np.mean(losses[-20:]):.4f}, "
                f"{time.perf_counter() - t0:.0f} s")
    seconds = time.perf_counter() - t0
    if averaged is not None:
        with torch.no_grad():
            for p, a in zip(params, averaged, strict=True):
                p.copy_(a)
    policy.eval()
    return {"steps": steps, "batch_size": batch_size, "seconds": seconds,
            "images_per_s": steps * batch_size / seconds, "loss_first": float(np.mean(losses[:20])),
            "loss_last": float(np.mean(losses[-20:])), "losses": losses}


def predict_all(policy: Policy, demos: DemoSet, batch_size: int = 50, seed: int = 0,
                **kwargs) -> tuple[np.ndarray, float]:
    """Predict a world action for every demo; returns (actions (N, 12), ms per action)."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    t0 = time.perf_counter()
    for i in range(0, len(demos), batch_size):
        sl = slice(i, i + batch_size)
        action, _ = policy.predict({"image": demos.image[sl], "image_hr": demos.image_hr[sl]},
                                   generator=gen, **kwargs)
        out.append(action)
    ms = 1000 * (time.perf_counter() - t0) / max(1, len(demos))
    return np.concatenate(out), ms
