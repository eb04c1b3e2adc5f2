"""The policy interface and what every policy shares: the frames, the input normalisation,
the whole-image view, save and load.

Interface (every registered method's policy):

* ``compute_loss(batch, generator=None) -> scalar tensor``; ``batch`` from
  :meth:`c3dm.policies.images.DemoTensors.batch`: ``image_hr: (B, C, Hh, Wh)`` float,
  ``background: (B, C)`` float, ``action: (B, 12)`` normalised to [-1, 1].
* ``predict(obs, *, generator=None, options=None) -> PolicyOutput(action, trace)``;
  ``obs["image_hr"]: (B, Hh, Wh, C)`` or ``(Hh, Wh, C)`` as a task returns it (uint8 RGB or
  float height map), ``obs["image"]`` the low-resolution view (optional); ``options``: the
  same for every policy, each ignores what does not apply to it -- ``timesteps`` (inference
  steps T of a diffusion policy, default :data:`DEFAULT_TIMESTEPS`), ``views`` (C3DM: add the
  constrained views to the trace). ``action: (B, 12)`` numpy in world units, inside the
  action bounds (layout :data:`c3dm.frames.LAYOUT`); ``trace``: a dict of numpy arrays (C3DM:
  the fixation trace per chain, see its modeling module).
* ``save(path)``; :func:`c3dm.policies.load_policy` restores it with identical outputs. The
  checkpoint holds the settings, the action space, the image frame and the normalisation.

All policies read the same pixels: one affine sample of the cached high-resolution image
(:func:`c3dm.context.sample_window`), the whole image for the baselines, a window for C3DM.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from c3dm.context import sample_window
from c3dm.data import DemoSet
from c3dm.frames import LAYOUT, ActionSpace, ImageFrame, action_xy_to_grid
from c3dm.methods import PolicySettings
from c3dm.nets import Encoder
from c3dm.policies.augment import RotationAugment
from c3dm.policies.images import background_of, images_to_tensor
from c3dm.policies.yaw import YawCodec

DEFAULT_TIMESTEPS = 10


class PolicyOutput(NamedTuple):
    """``action: (B, 12)`` world units; ``trace``: plain numpy arrays (may be empty)."""

    action: np.ndarray
    trace: dict[str, Any]


class Policy(RotationAugment, nn.Module):
    """Base class: the action space, the image frame, the settings and the normalisation."""

    name = "base"

    def __init__(self, space: ActionSpace, frame: ImageFrame, cfg: PolicySettings, in_ch: int):
        super().__init__()
        self.space, self.frame, self.cfg, self.in_ch = space, frame, cfg, in_ch
        self.encoder = Encoder(in_ch + self.extra_encoder_channels(cfg), frame.size, cfg.widths,
                               cfg.hidden, cfg.embed)
        self.encoder.bf16 = cfg.precision == "bf16"
        self.register_buffer("img_mean", torch.zeros(in_ch))
        self.register_buffer("img_std", torch.ones(in_ch))
        g = np.stack([action_xy_to_grid(space, frame, k) for k in range(len(LAYOUT.chains))])
        self.register_buffer("g_from_a", torch.as_tensor(g, dtype=torch.float32))
        self.register_buffer("active", torch.as_tensor(space.active))
        self.codec = YawCodec(space, cfg.yaw_circle)
        self.pose_dim, self.action_dim = self.codec.pose_dim, self.codec.action_dim
        self.register_buffer("latent_active", torch.as_tensor(space.active[self.codec.source]))
        self.latent_periodic = torch.as_tensor(np.asarray(space.periodic)[self.codec.source])
        lo, hi = np.asarray(space.low), np.asarray(space.high)
        self._yaw_dims = [i for i in LAYOUT.yaws if space.periodic[i]]
        self._yaw_period = {i: float(hi[i] - lo[i]) for i in self._yaw_dims}
        self._yaw_low = {i: float(lo[i]) for i in self._yaw_dims}
        # rotation about the image centre, in grid coordinates, is the same rotation there
        # when imgTreal is a similarity; we conjugate with world->grid to be exact in general
        w2g = action_xy_to_grid(space, frame, 0) @ np.linalg.inv(_denorm_matrix(space, 0))
        self.register_buffer("grid_from_world", torch.as_tensor(w2g, dtype=torch.float32))

    @staticmethod
    def extra_encoder_channels(cfg: PolicySettings) -> int:
        """Input planes a policy adds to the image it encodes (C3DM: the chain id)."""
        return 0

    # --- the interface ------------------------------------------------------------------------
    def compute_loss(self, batch: dict, generator: torch.Generator | None = None
                     ) -> torch.Tensor:
        raise NotImplementedError

    def predict(self, obs: dict, *, generator: torch.Generator | None = None,
                options: dict | None = None) -> PolicyOutput:
        raise NotImplementedError

    # --- the action as the networks see it ----------------------------------------------
    def pose_latent(self, pose: torch.Tensor) -> torch.Tensor:
        return self.codec.pose_latent(pose)

    def action_latent(self, action: torch.Tensor) -> torch.Tensor:
        return self.codec.action_latent(action)

    def action_from_latent(self, z: torch.Tensor) -> torch.Tensor:
        return self.codec.action_from_latent(z)

    def set_inference(self, settings: dict) -> None:
        """Take the inference-only settings (``PolicySettings.inference_settings``) of
        ``settings``: a model trained by one run, evaluated with another run's search."""
        names = type(self.cfg).inference_settings()
        update = {k: v for k, v in settings.items() if k in names}
        if update:
            self.cfg = self.cfg.model_copy(update=update)

    # --- normalisation -------------------------------------------------------------------
    def set_image_stats(self, demos: DemoSet) -> None:
        """Per-channel mean and std of the training images, kept in the checkpoint."""
        x = images_to_tensor(demos.image)
        self.img_mean.copy_(x.mean(dim=(0, 2, 3)))
        self.img_std.copy_(x.std(dim=(0, 2, 3)).clamp_min(1e-3))

    def normalise_image(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.img_mean[None, :, None, None]) / self.img_std[None, :, None, None]

    # --- views -------------------------------------------------------------------------------
    def whole_image(self, image_hr: torch.Tensor, background: torch.Tensor,
                    rot_grid: torch.Tensor | None = None) -> torch.Tensor:
        """The whole (rotated) image at the encoder's input size: ``(B, C, S, S)``."""
        b = image_hr.shape[0]
        return sample_window(image_hr, background, torch.zeros(b, 2), torch.ones(b),
                             self.frame.size, rot_grid, self.cfg.supersample)

    def full_view(self, image_hr: torch.Tensor, background: torch.Tensor,
                  rot_grid: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`whole_image`, normalised for the encoder."""
        return self.normalise_image(self.whole_image(image_hr, background, rot_grid))

    def obs_tensors(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        hr = np.asarray(obs["image_hr"])
        if hr.ndim == 3:
            hr = hr[None]
        image_hr = images_to_tensor(hr)
        lr = obs.get("image")
        if lr is not None:
            lr = np.asarray(lr)
            bg = background_of(images_to_tensor(lr[None] if lr.ndim == 3 else lr))
        else:
            bg = background_of(image_hr)
        return image_hr, bg

    def to_world(self, action_n: torch.Tensor) -> np.ndarray:
        a = self.space.denormalize(action_n.detach().double().clamp(-1, 1).numpy())
        return np.clip(a, self.space.low, self.space.high)

    # --- persistence -------------------------------------------------------------------------
    def save(self, path, extra: dict | None = None) -> None:
        """Weights, settings, action space (the action normaliser), image frame and image
        statistics in one file; ``extra`` (plain JSON-able data, e.g. the run's resolved spec)
        is kept under ``"extra"``."""
        torch.save({"policy": self.name, "config": self.cfg.model_dump(),
                    "space": self.space.to_dict(), "frame": self.frame.to_dict(),
                    "in_ch": self.in_ch, "state": self.state_dict(), "extra": extra or {}}, path)


def timesteps_of(options: dict | None) -> int:
    return int((options or {}).get("timesteps") or DEFAULT_TIMESTEPS)


def _denorm_matrix(space: ActionSpace, off: int) -> np.ndarray:
    centre, half = space._centre_half()
    return np.array([[half[off], 0, centre[off]], [0, half[off + 1], centre[off + 1]], [0, 0, 1]])
