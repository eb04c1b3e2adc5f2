"""Noise schedules over continuous time and the two noising processes (with and without drift).

Time runs over t in [0, T] with T = 1. Schedules are written directly on alpha_bar(t) (the
paper's appendix: tuning alpha_bar rather than a beta schedule avoids identity-training issues):

* ``linear``: alpha_bar(t) = 1 - (1 - ALPHA_BAR_MIN) t, so sigma(t) = sqrt(1 - alpha_bar) ~ sqrt(t);
* ``cos2``:   alpha_bar(t) = cos^2(pi t / 2), floored at ALPHA_BAR_MIN.

Both give alpha_bar(0) = 1 (no noise) and alpha_bar(1) = ALPHA_BAR_MIN = 1e-4 (pure noise with
drift: a_T ~ N(0, I) to within 1 %). The floor keeps the drift process's x0 estimate, which
divides by sqrt(alpha_bar), finite.

Noising (the marginal q(a_t | a_0)):

* drift (DDPM):        a_t = sqrt(alpha_bar) a_0 + sqrt(1 - alpha_bar) eps
* no drift (C3DM):     a_t = a_0 + sqrt(1 - alpha_bar) eps

Reverse step (paper appendix): estimate a_0 from the predicted noise, then re-noise to the
next time with fresh noise using the same process:

* no drift: a0_hat = a_t - sigma_t eps_hat,
            a_{t-1} = a0_hat + sigma_{t-1} eps'
* drift:    a0_hat = (a_t - sigma_t eps_hat) / sqrt(ab_t),
            a_{t-1} = sqrt(ab_{t-1}) a0_hat + sigma_{t-1} eps'

(the drift mean is exactly the appendix's sqrt(ab_{t-1}/ab_t) (a_t - sigma_t eps_hat)).
``a0_hat`` is clipped to the normalised action bounds [-1, 1] (DDPM's ``clip_sample``): the
fixation point taken from it must stay inside the image.
"""

from __future__ import annotations

import math

import torch

ALPHA_BAR_MIN = 1e-4
SCHEDULES = ("linear", "cos2")


def alpha_bar(t: torch.Tensor, schedule: str = "linear") -> torch.Tensor:
    """alpha_bar(t) for t in [0, 1], same shape as ``t``."""
    t = t.clamp(0.0, 1.0)
    if schedule == "linear":
        return 1.0 - (1.0 - ALPHA_BAR_MIN) * t
    if schedule == "cos2":
        return torch.cos(0.5 * math.pi * t).pow(2).clamp_min(ALPHA_BAR_MIN)
    raise ValueError(f"unknown schedule {schedule!r}; valid: {', '.join(SCHEDULES)}")


def sigma(t: torch.Tensor, schedule: str = "linear") -> torch.Tensor:
    """Noise standard deviation sqrt(1 - alpha_bar(t))."""
    return (1.0 - alpha_bar(t, schedule)).clamp_min(0.0).sqrt()


def _col(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return x.reshape(x.shape + (1,) * (like.dim() - x.dim()))


def add_noise(a0: torch.Tensor, eps: torch.Tensor, t: torch.Tensor, drift: bool,
              schedule: str = "linear") -> torch.Tensor:
    """Sample a_t ~ q(a_t | a_0). ``a0, eps: (B, D)``, ``t: (B,)``."""
    ab = _col(alpha_bar(t, schedule), a0)
    scale = ab.sqrt() if drift else torch.ones_like(ab)
    return scale * a0 + (1.0 - ab).sqrt() * eps


def predict_a0(a_t: torch.Tensor, eps_hat: torch.Tensor, t: torch.Tensor, drift: bool,
               schedule: str = "linear", clip: bool = True) -> torch.Tensor:
    """The a_0 estimate that inverts :func:`add_noise` given the predicted noise."""
    ab = _col(alpha_bar(t, schedule), a_t)
    a0 = a_t - (1.0 - ab).sqrt() * eps_hat
    if drift:
        a0 = a0 / ab.sqrt()
    return a0.clamp(-1.0, 1.0) if clip else a0


def inference_times(steps: int) -> torch.Tensor:
    """``steps + 1`` evenly spaced times from T = 1 down to 0 (the last one is noise-free)."""
    if steps < 1:
        raise ValueError(f"timesteps must be >= 1, got {steps}")
    return torch.linspace(1.0, 0.0, steps + 1)


def sample_train_times(n: int, generator: torch.Generator | None, power: float = 1.0,
                       t_min: float = 0.0, small: float = 0.0,
                       small_max: float = 0.3) -> torch.Tensor:
    """Training times t = t_min + (1 - t_min) u**power, u ~ U(0, 1); with ``small`` > 0 that
    share of the times is drawn from U(t_min, small_max) instead (a mixture).

    ``power = 1, t_min = 0`` is the paper's t ~ U(0, T). ``power = 2`` puts more samples at small
    t, where the window is tightest and the target's orientation is readable. ``t_min > 0``
    keeps away from t -> 0, where the eps-MSE weighs an action error by 1 / sigma(t)^2: a few
    near-noise-free samples then dominate the gradient and the large-t steps, which must find
    the target in the whole image, stop learning. Inference never visits t < 1/timesteps.
    The mixture gives the last, small-window steps their own samples without taking the
    large-t ones from the search.
    """
    t = t_min + (1.0 - t_min) * torch.rand(n, generator=generator).pow(power)
    if small > 0:
        low = t_min + (small_max - t_min) * torch.rand(n, generator=generator)
        t = torch.where(torch.rand(n, generator=generator) < small, low, t)
    return t


def timestep_encoding(t: torch.Tensor, size: int = 64) -> torch.Tensor:
    """Sinusoidal encoding ``(B,) -> (B, size)`` of t in [0, 1] (scaled by 1000 like DDPM)."""
    half = size // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    angles = (t.float() * 1000.0)[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=1)
