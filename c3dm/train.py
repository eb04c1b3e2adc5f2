"""Training and batched prediction, shared by every policy and task."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

import numpy as np
import torch
from tqdm import tqdm

from c3dm.data import DemoSet
from c3dm.policies.base import Policy
from c3dm.policies.images import DemoTensors


def set_threads(n: int | None = None) -> int:
    """Use the cores this process owns (``C3DM_THREADS`` or all of them)."""
    n = n or int(os.environ.get("C3DM_THREADS", 0)) or len(os.sched_getaffinity(0))
    torch.set_num_threads(n)
    return n


def steps_per_epoch(n_demos: int, batch_size: int) -> int:
    """An epoch is one pass's worth of samples: ``ceil(n_demos / batch_size)`` steps."""
    return max(1, math.ceil(n_demos / batch_size))


class Trainer:
    """Adam on ``policy.compute_loss`` for ``steps`` steps of ``batch_size`` demonstrations,
    resumable: :meth:`state_dict` holds everything (weights, optimiser, schedule, EMA, the batch
    generator's state, the loss curve), so a run restored from it continues exactly.

    As in Diffusion Policy's training: a linear warm-up (``warmup`` steps, at most a tenth of
    the run), then cosine decay of the learning rate to 0, and an exponential moving average of
    the weights (decay ``min(ema, (1 + k) / (10 + k))`` at step k; 0 turns it off) that is
    loaded into the policy at the end. Batches are drawn with replacement from ``demos``.
    ``depth_noise`` (a model of :mod:`c3dm.sim.depth_noise`; height-map demonstrations only):
    every batch's height maps get a fresh draw of that sensor noise (:class:`DepthAugment`).
    """

    def __init__(self, policy: Policy, demos: DemoSet, steps: int, batch_size: int = 64,
                 lr: float = 1e-4, seed: int = 0, ema: float = 0.999, warmup: int = 50,
                 epoch_steps: int | None = None, depth_noise: str = "none"):
        if steps < 1 or batch_size < 1:
            raise ValueError("steps and batch_size must be >= 1")
        self.policy, self.steps, self.batch_size, self.ema = policy, steps, batch_size, ema
        self.epoch_steps = epoch_steps or steps_per_epoch(len(demos), batch_size)
        torch.manual_seed(seed)
        self.gen = torch.Generator().manual_seed(seed)
        policy.set_image_stats(demos)
        self.data = DemoTensors(demos)
        self.noise = DepthAugment(demos, depth_noise) if depth_noise != "none" else None
        self.opt = torch.optim.Adam(policy.parameters(), lr=lr)
        ramp = max(1, min(warmup, steps // 10))
        self.sched = torch.optim.lr_scheduler.LambdaLR(
            self.opt, lambda k: min(1.0, (k + 1) / ramp)
            * 0.5 * (1 + math.cos(math.pi * min(k, steps) / steps)))
        self.params = list(policy.parameters())
        self.averaged = [p.detach().clone() for p in self.params] if ema > 0 else None
        self.losses: list[float] = []
        self.seconds = 0.0

    @property
    def step(self) -> int:
        return len(self.losses)

    def state_dict(self) -> dict:
        return {"step": self.step, "losses": list(self.losses), "seconds": self.seconds,
                "policy": self.policy.state_dict(), "opt": self.opt.state_dict(),
                "sched": self.sched.state_dict(), "gen": self.gen.get_state(),
                "averaged": self.averaged}

    def load_state_dict(self, state: dict) -> None:
        self.policy.load_state_dict(state["policy"])
        self.opt.load_state_dict(state["opt"])
        self.sched.load_state_dict(state["sched"])
        self.gen.set_state(state["gen"])
        self.losses, self.seconds = list(state["losses"]), float(state["seconds"])
        if self.averaged is not None:
            for a, s in zip(self.averaged, state["averaged"], strict=True):
                a.copy_(s)

    def run(self, progress: bool = True, desc: str = "train",
            on_epoch: Callable[[int, int, float], None] | None = None) -> dict:
        """Train to the end (from wherever a restored state left off).

        ``on_epoch(epoch, epochs, mean_loss)`` is called after each epoch (1-based), e.g. to
        log it and write a checkpoint. Returns the loss curve and timings; the policy ends
        holding the averaged weights, in eval mode.
        """
        policy, data = self.policy, self.data
        epochs = math.ceil(self.steps / self.epoch_steps)
        policy.train()
        t0 = time.perf_counter() - self.seconds
        bar = tqdm(range(self.step, self.steps), desc=desc, disable=not progress, leave=False,
                   mininterval=2.0)
        for _ in bar:
            idx = torch.randint(0, len(data), (self.batch_size,), generator=self.gen)
            batch = data.batch(idx)
            if self.noise is not None:
                batch["image_hr"] = self.noise(batch["image_hr"], idx, self.gen)
            loss = policy.compute_loss(batch, self.gen)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            self.sched.step()
            if self.averaged is not None:
                decay = min(self.ema, (1 + self.step) / (10 + self.step))
                with torch.no_grad():
                    torch._foreach_lerp_(self.averaged, [p.detach() for p in self.params],
                                         1 - decay)
            self.losses.append(loss.item())
            self.seconds = time.perf_counter() - t0
            if self.step % 20 == 0:
                bar.set_postfix(loss=f"{np.mean(self.losses[-20:]):.4f}")
            if on_epoch is not None and (self.step % self.epoch_steps == 0
                                         or self.step == self.steps):
                epoch = math.ceil(self.step / self.epoch_steps)
                on_epoch(epoch, epochs, float(np.mean(self.losses[-self.epoch_steps:])))
        if self.averaged is not None:
            with torch.no_grad():
                for p, a in zip(self.params, self.averaged, strict=True):
                    p.copy_(a)
        policy.eval()
        n = len(self.losses)
        return {"steps": self.steps, "batch_size": self.batch_size, "seconds": self.seconds,
                "images_per_s": n * self.batch_size / max(self.seconds, 1e-9),
                "loss_first": float(np.mean(self.losses[:20])),
                "loss_last": float(np.mean(self.losses[-20:])), "losses": self.losses}


class DepthAugment:
    """Training-side depth noise (RunSpec ``train_depth_noise``; domain randomisation): the
    evaluation's sensor model (:mod:`c3dm.sim.depth_noise`, the same function) on every
    batch's high-resolution height maps ``(B, 1, Hh, Wh)``, metres, a fresh draw each step.

    The edge bands come from the clean maps and are computed once per demonstration. The draws
    come from a numpy generator seeded from the trainer's torch generator, so a run restored
    from its checkpoint continues with the same noise. Policies see only ``image_hr`` in
    training (their whole view is resampled from it), so no low-resolution map is needed.

    ``MODEL-mix`` (e.g. ``camera-mix``): each sample of a batch is noised with probability 1/2,
    drawn from the same generator, and the rest are left exact, so the policy keeps seeing the
    clean domain (trained on noise alone it fails on exact maps: docs/results/2026-12-18-sim-gap).
    """

    def __init__(self, demos: DemoSet, model: str):
        from c3dm.sim.camera import Camera
        from c3dm.sim.depth_noise import edge_band
        from c3dm.sim.env import MAX_HEIGHT

        hr = demos.image_hr
        if hr.shape[-1] != 1 or hr.dtype != np.float32:
            raise ValueError(f"depth noise {model!r} needs height-map demonstrations "
                             f"(float32, 1 channel), got {hr.dtype} with {hr.shape[-1]} channels")
        self.mix = model.endswith("-mix")
        self.model = model.removesuffix("-mix")
        self.camera_height, self.max_height = Camera.height, MAX_HEIGHT
        mpp = demos.frame.metres_per_px(0.0)  # window 0: the high-resolution image's pixel
        self.band = np.stack([edge_band(h[..., 0], self.model, mpp) for h in hr])

    def __call__(self, image_hr: torch.Tensor, idx: torch.Tensor,
                 gen: torch.Generator) -> torch.Tensor:
        from c3dm.sim.depth_noise import noise_with_band

        seed = int(torch.randint(0, 2**62, (1,), generator=gen))
        rng = np.random.default_rng(seed)
        clean = image_hr[:, 0].numpy()
        noisy = noise_with_band(clean, self.band[idx.numpy()], rng, self.model,
                                camera_height=self.camera_height,
                                max_height=self.max_height).astype(np.float32)
        if self.mix:
            keep = rng.random(len(noisy)) < 0.5  # these samples stay exact
            noisy[keep] = clean[keep]
        return torch.from_numpy(noisy)[:, None]


def train(policy: Policy, demos: DemoSet, steps: int, batch_size: int = 64, lr: float = 1e-4,
          seed: int = 0, progress: bool = True, desc: str = "train", ema: float = 0.999,
          warmup: int = 50, log=None, log_every: int = 250) -> dict:
    """:class:`Trainer` in one call; ``log(message)``, if given, hears about progress every
    ``log_every`` steps (for processes that cannot show a bar)."""
    trainer = Trainer(policy, demos, steps, batch_size, lr, seed, ema, warmup, epoch_steps=1)
    t0 = time.perf_counter()

    def on_epoch(step, _steps, _loss):
        if log is not None and step % log_every == 0:
            log(f"step {step}/{steps}, loss {np.mean(trainer.losses[-20:]):.4f}, "
                f"{time.perf_counter() - t0:.0f} s")

    return trainer.run(progress, desc, on_epoch)


def predict_all(policy: Policy, demos: DemoSet, batch_size: int = 50, seed: int = 0,
                options: dict | None = None) -> tuple[np.ndarray, float]:
    """Predict a world action for every demo; returns (actions (N, 12), ms per action)."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    t0 = time.perf_counter()
    for i in range(0, len(demos), batch_size):
        sl = slice(i, i + batch_size)
        action, _ = policy.predict({"image": demos.image[sl], "image_hr": demos.image_hr[sl]},
                                   generator=gen, options=options)
        out.append(action)
    ms = 1000 * (time.perf_counter() - t0) / max(1, len(demos))
    return np.concatenate(out), ms
