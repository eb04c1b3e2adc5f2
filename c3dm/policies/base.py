"""The policy interface, its checked configs, and what every policy shares: input
normalisation, rotation augmentation, the full-view sampler, save and load.

Interface (every registered policy):

* ``compute_loss(batch, generator) -> scalar tensor``; ``batch`` from :meth:`DemoTensors.batch`:
  ``image_hr: (B, C, Hh, Wh)`` float, ``background: (B, C)`` float, ``action: (B, 12)``
  normalised to [-1, 1].
* ``predict(obs, generator=None) -> (action, trace)``; ``obs["image_hr"]: (B, Hh, Wh, C)`` or
  ``(Hh, Wh, C)`` as a task returns it (uint8 RGB or float height map); ``action: (B, 12)``
  numpy in world units, inside the action bounds; ``trace``: a dict of numpy arrays (for C3DM
  the fixation trace, see ``c3dm_policy``).
* ``save(path)``; :func:`c3dm.policies.load_policy` restores it with identical outputs. The
  checkpoint holds the config, the action space, the image frame and the normalisation.

All policies read the same pixels: one affine sample of the cached high-resolution image
(:func:`c3dm.context.sample_window`), the whole image for the baselines, a window for C3DM.

The networks see the normalised action through :meth:`Policy.action_latent`: the identity by
default; with ``yaw_circle`` each periodic dimension y (one period spans [-1, 1]) becomes the
pair (cos pi y, sin pi y), so the two ends of a yaw's range are one point (``pose_dim`` 7,
``action_dim`` 14). Off by default: on the synthetic validation images it did not lift yaw
success and lowered position success (``docs/experiments/2026-12-15-synthetic-yaw``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch
from torch import nn

from c3dm.context import affine, rotation_matrix, sample_window
from c3dm.data import DemoSet
from c3dm.frames import POSE_DIM, ActionSpace, ImageFrame, action_xy_to_grid
from c3dm.nets import Encoder


class ConfigError(ValueError):
    """A bad policy setting; the message quotes the value and the valid ones."""


@dataclasses.dataclass
class BaseConfig:
    """Settings every policy has. ``CHOICES`` lists the allowed values of string fields."""

    widths: tuple[int, ...] = (16, 32, 64, 128)
    hidden: int = 256
    embed: int = 256
    rotate_aug: bool = True
    supersample: int = 2
    yaw_circle: bool = False

    CHOICES = {}

    def validate(self) -> None:
        for name, allowed in self.CHOICES.items():
            value = getattr(self, name)
            if value not in allowed:
                raise ConfigError(f"{name}={value!r} is not valid; valid: "
                                  + ", ".join(repr(a) for a in allowed))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or f.type in ("bool",):
                if not isinstance(value, bool):
                    raise ConfigError(f"{f.name}={value!r} must be true or false")
            elif isinstance(value, int | float) and value < 0:
                raise ConfigError(f"{f.name}={value!r} must be >= 0")
        if not self.widths or any(int(w) < 4 for w in self.widths):
            raise ConfigError(f"widths={self.widths!r} must be a non-empty list of ints >= 4")

    @classmethod
    def build(cls, overrides: dict[str, Any] | None = None):
        names = {f.name for f in dataclasses.fields(cls)}
        overrides = dict(overrides or {})
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ConfigError(f"unknown setting(s) {', '.join(unknown)}; valid: "
                              + ", ".join(sorted(names)))
        if "widths" in overrides:
            overrides["widths"] = tuple(overrides["widths"])
        cfg = cls(**overrides)
        cfg.validate()
        return cfg


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """``(B, H, W, C)`` uint8 or float -> ``(B, C, H, W)`` float32 (uint8 scaled to [0, 1])."""
    t = torch.as_tensor(np.ascontiguousarray(images))
    t = t.float() / 255.0 if t.dtype == torch.uint8 else t.float()
    return t.permute(0, 3, 1, 2).contiguous()


def background_of(images: torch.Tensor) -> torch.Tensor:
    """Per-image, per-channel median ``(B, C)``: the table's colour (or height)."""
    return images.flatten(2).median(dim=2).values


class DemoTensors:
    """A DemoSet held as tensors once, so batches are cheap (small sets kept as float)."""

    FLOAT_LIMIT = 256 * 2**20  # keep float copies of the high-res images below this size

    def __init__(self, demos: DemoSet):
        hr = torch.as_tensor(np.ascontiguousarray(demos.image_hr)).permute(0, 3, 1, 2)
        if hr.dtype == torch.uint8 and hr.numel() * 4 <= self.FLOAT_LIMIT:
            hr = hr.float() / 255.0
        self.image_hr = hr.contiguous()
        self.background = background_of(images_to_tensor(demos.image))
        self.action = torch.as_tensor(demos.space.normalize(demos.action), dtype=torch.float32)

    def __len__(self) -> int:
        return len(self.action)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        hr = self.image_hr[idx]
        hr = hr.float() / 255.0 if hr.dtype == torch.uint8 else hr.float()
        return {"image_hr": hr, "background": self.background[idx], "action": self.action[idx]}


class Policy(nn.Module):
    """Base class: holds the action space, the image frame, the config and the normalisation."""

    name = "base"
    Config = BaseConfig

    def __init__(self, space: ActionSpace, frame: ImageFrame, cfg: BaseConfig, in_ch: int):
        super().__init__()
        self.space, self.frame, self.cfg, self.in_ch = space, frame, cfg, in_ch
        self.encoder = Encoder(in_ch + self.extra_encoder_channels(cfg), frame.size, cfg.widths,
                               cfg.hidden, cfg.embed)
        self.register_buffer("img_mean", torch.zeros(in_ch))
        self.register_buffer("img_std", torch.ones(in_ch))
        g = np.stack([action_xy_to_grid(space, frame, 0), action_xy_to_grid(space, frame, 6)])
        self.register_buffer("g_from_a", torch.as_tensor(g, dtype=torch.float32))
        self.register_buffer("active", torch.as_tensor(space.active))
        per = np.asarray(space.periodic)
        if cfg.yaw_circle and (per[:POSE_DIM] != per[POSE_DIM:]).any():
            raise ConfigError("yaw_circle=True needs the same periodic dimensions in the pick "
                              f"and the place pose; this task's are {list(space.periodic)}")
        self._circle = [i for i in range(POSE_DIM) if cfg.yaw_circle and per[i]]
        self.pose_dim = POSE_DIM + len(self._circle)
        self.action_dim = 2 * self.pose_dim
        # the normalised action dimension each latent dimension comes from
        src = [i for i in range(POSE_DIM) for _ in range(2 if i in self._circle else 1)]
        src = src + [i + POSE_DIM for i in src]
        self.register_buffer("latent_active", torch.as_tensor(space.active[src]))
        self.latent_periodic = torch.as_tensor(per[src])
        lo, hi = np.asarray(space.low), np.asarray(space.high)
        self._yaw_dims = [i for i in (3, 9) if space.periodic[i]]
        self._yaw_period = {i: float(hi[i] - lo[i]) for i in self._yaw_dims}
        self._yaw_low = {i: float(lo[i]) for i in self._yaw_dims}
        # rotation about the image centre, in grid coordinates, is the same rotation there
        # when imgTreal is a similarity; we conjugate with world->grid to be exact in general
        w2g = action_xy_to_grid(space, frame, 0) @ np.linalg.inv(_denorm_matrix(space, 0))
        self.register_buffer("grid_from_world", torch.as_tensor(w2g, dtype=torch.float32))

    @staticmethod
    def extra_encoder_channels(cfg: BaseConfig) -> int:
        """Input planes a policy adds to the image it encodes (C3DM: the chain id)."""
        return 0

    # --- the action as the networks see it ----------------------------------------------
    def pose_latent(self, pose: torch.Tensor) -> torch.Tensor:
        """A normalised pose ``(B, 6)`` -> ``(B, pose_dim)``: each periodic dimension y (one
        period spans [-1, 1]) becomes (cos pi y, sin pi y); x, y stay the first two."""
        if not self._circle:
            return pose
        cols = []
        for i in range(POSE_DIM):
            y = pose[:, i]
            cols += [torch.cos(math.pi * y), torch.sin(math.pi * y)] if i in self._circle else [y]
        return torch.stack(cols, 1)

    def pose_from_latent(self, z: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`pose_latent` (a periodic dimension is the angle of its pair,
        whatever the pair's length)."""
        if not self._circle:
            return z
        cols, j = [], 0
        for i in range(POSE_DIM):
            if i in self._circle:
                cols.append(torch.atan2(z[:, j + 1], z[:, j]) / math.pi)
                j += 2
            else:
                cols.append(z[:, j])
                j += 1
        return torch.stack(cols, 1)

    def action_latent(self, action: torch.Tensor) -> torch.Tensor:
        """``(B, 12)`` -> ``(B, action_dim)``, pose by pose."""
        return torch.cat([self.pose_latent(action[:, :POSE_DIM]),
                          self.pose_latent(action[:, POSE_DIM:])], 1)

    def action_from_latent(self, z: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.pose_from_latent(z[:, :self.pose_dim]),
                          self.pose_from_latent(z[:, self.pose_dim:])], 1)

    # --- normalisation -------------------------------------------------------------------
    def set_image_stats(self, demos: DemoSet) -> None:
        """Per-channel mean and std of the training images, kept in the checkpoint."""
        x = images_to_tensor(demos.image)
        self.img_mean.copy_(x.mean(dim=(0, 2, 3)))
        self.img_std.copy_(x.std(dim=(0, 2, 3)).clamp_min(1e-3))

    def normalise_image(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.img_mean[None, :, None, None]) / self.img_std[None, :, None, None]

    # --- augmentation ----------------------------------------------------------------------
    def augment(self, action: torch.Tensor, generator: torch.Generator | None
                ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Rotation augmentation of image and action together.

        Draws theta ~ U(-pi, pi) per sample, rotates the scene about the image centre (about
        +z in the world), and returns ``(rot_grid (B, 3, 3), rotated normalised action)``. A
        sample whose rotated pick or place would leave the image keeps theta = 0. Disabled
        (returns ``None``) unless the config asks for it and the yaw dims are periodic.
        """
        if not self.cfg.rotate_aug or not self._yaw_dims:
            return None, action
        b = action.shape[0]
        theta = (torch.rand(b, generator=generator) * 2 - 1) * math.pi
        rot_g, new = self._rotate(action, theta)
        xy = torch.cat([new[:, 0:2], new[:, 6:8]], 1)
        act_xy = torch.cat([self.active[0:2], self.active[6:8]])
        bad = ((xy.abs() > 1.0) & act_xy).any(1)
        theta = torch.where(bad, torch.zeros_like(theta), theta)
        return self._rotate(action, theta)

    def _rotate(self, action: torch.Tensor, theta: torch.Tensor):
        w2g = self.grid_from_world[None]
        g2w = torch.linalg.inv(self.grid_from_world)[None]
        centre = affine(g2w, torch.zeros(1, 2))
        shift = torch.eye(3).repeat(theta.shape[0], 1, 1)
        shift[:, :2, 2] = centre
        unshift = torch.eye(3).repeat(theta.shape[0], 1, 1)
        unshift[:, :2, 2] = -centre
        rot_g = w2g @ shift @ rotation_matrix(theta) @ unshift @ g2w
        new = action.clone()
        for k, off in enumerate((0, 6)):
            g = self.g_from_a[k]
            m = torch.linalg.inv(g)[None] @ rot_g @ g[None]
            new[:, off:off + 2] = affine(m, action[:, off:off + 2])
        half = (torch.as_tensor(self.space.high) - torch.as_tensor(self.space.low)) / 2
        for i in self._yaw_dims:
            centre_i = self._yaw_low[i] + self._yaw_period[i] / 2
            yaw = action[:, i] * half[i] + centre_i + theta
            yaw = (yaw - self._yaw_low[i]) % self._yaw_period[i] + self._yaw_low[i]
            new[:, i] = ((yaw - centre_i) / half[i]).float()
        new = torch.where(self.active[None], new, torch.zeros_like(new))
        return rot_g, new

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
        """Weights, config, action space (the action normaliser), image frame and image
        statistics in one file; ``extra`` (plain JSON-able data, e.g. the run's resolved spec)
        is kept under ``"extra"``."""
        cfg = dataclasses.asdict(self.cfg)
        torch.save({"policy": self.name, "config": cfg, "space": self.space.to_dict(),
                    "frame": self.frame.to_dict(), "in_ch": self.in_ch,
                    "state": self.state_dict(), "extra": extra or {}}, path)


def _denorm_matrix(space: ActionSpace, off: int) -> np.ndarray:
    centre, half = space._centre_half()
    return np.array([[half[off], 0, centre[off]], [0, half[off + 1], centre[off + 1]], [0, 0, 1]])
