"""Transporter Networks (Zeng et al., "Transporter Networks: Rearranging the Visual World for
Robotic Manipulation"): pick from a fully convolutional affordance map, place by
cross-correlating features of a crop around the pick with the scene, over discrete rotations.

Shapes (S = the frame's image size, the whole image as every baseline sees it):

* the FCN (:class:`Hourglass`) maps the normalised image ``(B, C, S, S)`` to ``(B, 1 + Rp +
  2 F, S, S)``: the pick logit, ``Rp`` pick-yaw logits per pixel, the key features and the
  query features (``F`` = ``features`` each). Its down path is the shared ResNet encoder's
  stages (:class:`c3dm.nets.Encoder`, the MLP unused); the up path merges them top-down.
* pick: softmax over the ``S*S`` pick logits; the pick yaw: the argmax of the ``Rp`` yaw
  logits at the pick pixel (``Rp = rotations`` when the pick yaw varies, else 1).
* place: the query features in a ``c x c`` crop around the pick, rotated by each of the
  ``R`` relative rotations ``theta_k = k P / R`` (P: the place yaw's period), cross-correlated
  with the key features: ``(B, R, S, S)`` logits, softmax over all of them. The place yaw is
  the pick yaw plus ``theta_k``.
* z: the height map at the chosen pixel (the maximum over the pixel's high-resolution cell)
  plus the demonstrations' mean offset of z above it (``z_from: height``, when the training
  demonstrations carry a height map), else the demonstrations' mean z; roll and pitch: their
  mean demonstrated values. Both kept as buffers (``z_value``, ``z_mode``, ``rp_mean``).

Losses (as in Ravens): cross-entropy of the pick pixel, of the pick-yaw bin at the true pick
pixel, and of the (rotation, pixel) of the place given the true pick.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from c3dm.frames import LAYOUT
from c3dm.policies.base import Policy, PolicyOutput
from c3dm.policies.transporter.configuration import TransporterSettings

Z_MEAN, Z_HEIGHT = 0, 1


class Hourglass(nn.Module):
    """The encoder's ResNet stages (strides 2, 4, 8, 16) merged back top-down (an FPN) to
    stride 2, joined with the input image at the output's stride (1: upsampled to the input's
    size; 2: the input average-pooled): ``(B, C, S, S)`` -> ``(B, out_ch, S/stride,
    S/stride)``."""

    def __init__(self, in_ch: int, widths: tuple[int, ...], out_ch: int, stride: int):
        super().__init__()
        w = widths[0]
        self.stride = stride
        self.lateral = nn.ModuleList(nn.Conv2d(c, w, 1) for c in widths)
        self.merge = nn.Conv2d(w, w, 3, padding=1)
        self.head = nn.Sequential(nn.Conv2d(w + in_ch, w, 3, padding=1), nn.ReLU(),
                                  nn.Conv2d(w, out_ch, 1))

    def forward(self, x: torch.Tensor, encoder) -> torch.Tensor:
        """``encoder``: the policy's :class:`c3dm.nets.Encoder` (its stem and stages, and its
        arithmetic: :meth:`c3dm.nets.Encoder.autocast`)."""
        with encoder.autocast():
            return self._forward(x, encoder).float()

    def _forward(self, x: torch.Tensor, encoder) -> torch.Tensor:
        h = encoder.stem(x)
        stages = []
        for i, block in enumerate(encoder.blocks):
            h = block(h)
            if i % 2 == 1:
                stages.append(h)
        y = self.lateral[-1](stages[-1])
        for lat, feat in zip(reversed(self.lateral[:-1]), reversed(stages[:-1]), strict=True):
            y = F.interpolate(y, size=feat.shape[-2:], mode="bilinear", align_corners=False)
            y = y + lat(feat)
        y = torch.relu(self.merge(y))
        size = x.shape[-1] // self.stride
        y = F.interpolate(y, size=(size, size), mode="bilinear", align_corners=False)
        img = x if self.stride == 1 else F.adaptive_avg_pool2d(x, size)
        return self.head(torch.cat([y, img], 1))


def correlate(key: torch.Tensor, kernels: torch.Tensor) -> torch.Tensor:
    """``out[b, r, y, x] = sum_{f, o} key[b, f, y + o_y, x + o_x] kernels[b, r, f, o]``, the
    kernel's offsets ``o`` centred, the key zero outside: ``key (B, F, M, M)``, ``kernels (B,
    R, F, c, c)`` with c odd -> ``(B, R, M, M)`` (one grouped ``conv2d``, a group a sample;
    at these sizes faster on a CPU than by FFT)."""
    b, f, m, _ = key.shape
    r, c = kernels.shape[1], kernels.shape[-1]
    out = F.conv2d(key.reshape(1, b * f, m, m), kernels.reshape(b * r, f, c, c),
                   padding=c // 2, groups=b)
    return out.reshape(b, r, m, m)


class TransporterPolicy(Policy):
    name = "transporter"

    def __init__(self, space, frame, cfg: TransporterSettings, in_ch):
        super().__init__(space, frame, cfg, in_ch)
        lo, hi = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        per = np.asarray(space.periodic)
        y0, y1 = LAYOUT.yaw(0), LAYOUT.yaw(1)
        self.pick_bins = cfg.rotations if hi[y0] > lo[y0] else 1
        self.place_bins = cfg.rotations if hi[y1] > lo[y1] else 1
        self.yaw_lo, self.yaw_span = (float(lo[y0]), float(lo[y1])), \
            (float(hi[y0] - lo[y0]), float(hi[y1] - lo[y1]))
        self.yaw_periodic = (bool(per[y0]), bool(per[y1]))
        # the relative rotation's period: the place yaw's period if it wraps, else a turn
        self.place_period = self.yaw_span[1] if per[y1] else 2 * math.pi
        if frame.size % 2:
            raise ValueError(f"Transporter needs an even image size, got {frame.size}")
        self.maps_size = frame.size // cfg.stride
        self.crop_px = max(1, int(round(cfg.crop * self.maps_size)) // 2 * 2 + 1)
        self.fcn = Hourglass(in_ch, cfg.widths, 1 + self.pick_bins + 2 * cfg.features,
                             cfg.stride)
        self.register_buffer("z_value", torch.zeros(len(LAYOUT.chains)))
        self.register_buffer("z_mode", torch.tensor(Z_MEAN))
        self.register_buffer("rp_mean", torch.zeros(len(LAYOUT.chains), 2))
        lin = self.grid_from_world[:2, :2]
        self.register_buffer("lin_g", lin.clone())

    # --- statistics kept in the checkpoint ---------------------------------------------------
    def set_image_stats(self, demos) -> None:
        """Image statistics, and z's and roll/pitch's demonstrated means (module docstring)."""
        super().set_image_stats(demos)
        a = np.asarray(demos.action, np.float64)
        n = self.space.normalize(a)
        for k in range(len(LAYOUT.chains)):
            self.rp_mean[k] = torch.as_tensor(n[:, LAYOUT.rotation(k)][:, 1:].mean(0))
        heights = self._heights_of(demos.depth_hr, demos.image_hr)
        use = self.cfg.z_from == "height" and heights is not None
        self.z_mode.fill_(Z_HEIGHT if use else Z_MEAN)
        for k in range(len(LAYOUT.chains)):
            z = a[:, LAYOUT.offset(k) + 2]
            if use:
                xy = torch.as_tensor(n[:, LAYOUT.xy(k)], dtype=torch.float32)
                z = z - self._height_at(heights, self._pixel_of(xy, k)).numpy()
            self.z_value[k] = float(z.mean()) if len(z) else 0.0

    def _heights_of(self, depth_hr, image_hr) -> torch.Tensor | None:
        """The high-res height map ``(B, Hh, Wh)`` an observation or a DemoSet carries."""
        if depth_hr is None and self.in_ch == 1 and np.asarray(image_hr).dtype != np.uint8:
            depth_hr = image_hr  # a depth run: the image is the height map
        if depth_hr is None:
            return None
        h = np.asarray(depth_hr, np.float32)
        h = h[None] if h.ndim == 3 else h
        return torch.as_tensor(h[..., 0])

    def _height_at(self, heights: torch.Tensor, pix: torch.Tensor) -> torch.Tensor:
        """The maximum height over each network pixel's high-res cell: ``(B,)`` metres."""
        f = heights.shape[-1] // self.frame.size
        cells = heights.unfold(1, f, f).unfold(2, f, f)  # (B, S, S, f, f)
        b = torch.arange(heights.shape[0])
        return cells[b, pix[:, 1], pix[:, 0]].flatten(1).amax(1).double()

    # --- frames ---------------------------------------------------------------------------
    def _pixel_of(self, xy: torch.Tensor, chain: int) -> torch.Tensor:
        """Normalised (x, y) ``(B, 2)`` -> network pixel (column, row) ``(B, 2)`` long."""
        g = (self.g_from_a[chain][:2, :2] @ xy.T).T + self.g_from_a[chain][:2, 2]
        s = self.frame.size
        return ((g + 1) * s / 2).floor().long().clamp(0, s - 1)

    def _xy_of(self, pix: torch.Tensor, chain: int) -> torch.Tensor:
        """Network pixel (column, row) -> normalised (x, y) of its centre."""
        g = (pix.float() + 0.5) * 2 / self.frame.size - 1
        m = torch.linalg.inv(self.g_from_a[chain])
        return (m[:2, :2] @ g.T).T + m[:2, 2]

    def _yaw_world(self, yaw_n: torch.Tensor, chain: int) -> torch.Tensor:
        return self.yaw_lo[chain] + (yaw_n.double() + 1) * self.yaw_span[chain] / 2

    def _pick_bin(self, yaw_w: torch.Tensor) -> torch.Tensor:
        if self.pick_bins == 1:
            return torch.zeros_like(yaw_w, dtype=torch.long)
        u = (yaw_w - self.yaw_lo[0]) / self.yaw_span[0]
        u = u % 1.0 if self.yaw_periodic[0] else u.clamp(0, 1 - 1e-9)
        return (u * self.pick_bins).floor().long().clamp(0, self.pick_bins - 1)

    def _pick_yaw_of_bin(self, k: torch.Tensor) -> torch.Tensor:
        if self.pick_bins == 1:
            return torch.full(k.shape, self.yaw_lo[0], dtype=torch.float64)
        return self.yaw_lo[0] + (k.double() + 0.5) * self.yaw_span[0] / self.pick_bins

    def _thetas(self) -> torch.Tensor:
        """The relative rotations ``(R,)`` in radians, wrapped into [-P/2, P/2)."""
        p = self.place_period
        t = torch.arange(self.place_bins, dtype=torch.float64) * p / self.place_bins
        return (t + p / 2) % p - p / 2

    def _place_bin(self, delta_w: torch.Tensor) -> torch.Tensor:
        step = self.place_period / self.place_bins
        return torch.round(delta_w / step).long() % self.place_bins

    # --- the networks -------------------------------------------------------------------------
    def _maps(self, image_hr, background, rot=None):
        """(pick logits (B, S, S), yaw logits (B, Rp, M, M), key (B, F, M, M), query); M =
        S / stride, the pick logits upsampled to the image's size S."""
        out = self.fcn(self.full_view(image_hr, background, rot), self.encoder)
        f, rp = self.cfg.features, self.pick_bins
        return (self._full(out[:, :1])[:, 0], out[:, 1:1 + rp], out[:, 1 + rp:1 + rp + f],
                out[:, 1 + rp + f:])

    def _full(self, logits: torch.Tensor) -> torch.Tensor:
        """``(B, K, M, M)`` logits at the image's size ``(B, K, S, S)`` (bilinear)."""
        if self.cfg.stride == 1:
            return logits
        s = self.frame.size
        return F.interpolate(logits, size=(s, s), mode="bilinear", align_corners=False)

    def _yaw_at(self, yaw_logits, pix) -> torch.Tensor:
        """The pick-yaw logits ``(B, Rp)`` at image pixels ``pix`` (column, row)."""
        cell = pix // self.cfg.stride
        return yaw_logits[torch.arange(pix.shape[0]), :, cell[:, 1], cell[:, 0]]

    def _place_logits(self, key, query, pick_pix) -> torch.Tensor:
        """Cross-correlation of the rotated query crops around the pick (an image pixel) with
        the key: ``(B, R, S, S)`` (computed at M, upsampled to S)."""
        b, f, m, _ = key.shape
        c, r = self.crop_px, self.place_bins
        thetas = self._thetas().float()
        off = (torch.arange(c, dtype=torch.float32) - c // 2) * 2 / m  # grid units
        oy, ox = torch.meshgrid(off, off, indexing="ij")
        o = torch.stack([ox, oy], -1).reshape(-1, 2)  # (c*c, 2)
        # the crop's content at offset o after turning by theta is what lies at R(-theta) o;
        # the rotation is the world's, seen in grid coordinates
        cos, sin = torch.cos(-thetas), torch.sin(-thetas)
        rw = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)
        rg = self.lin_g[None] @ rw @ torch.linalg.inv(self.lin_g)[None]  # (R, 2, 2)
        centre = (pick_pix.float() + 0.5) * 2 / self.frame.size - 1  # (B, 2)
        pts = centre[:, None, None] + torch.einsum("rij,nj->rni", rg, o)[None]  # (B,R,c*c,2)
        crops = F.grid_sample(query, pts.reshape(b, r * c, c, 2), mode="bilinear",
                              padding_mode="zeros", align_corners=False)  # (B, F, R*c, c)
        kernels = crops.reshape(b, f, r, c, c).permute(0, 2, 1, 3, 4)  # (B, R, F, c, c)
        return self._full(correlate(key, kernels))

    # --- training -----------------------------------------------------------------------------
    def compute_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        rot, action = self.augment(batch["action"], generator)
        pick_logits, yaw_logits, key, query = self._maps(batch["image_hr"],
                                                         batch["background"], rot)
        b, s = action.shape[0], self.frame.size
        pick_pix = self._pixel_of(action[:, LAYOUT.xy(0)], 0)
        place_pix = self._pixel_of(action[:, LAYOUT.xy(1)], 1)
        loss = F.cross_entropy(pick_logits.reshape(b, -1), pick_pix[:, 1] * s + pick_pix[:, 0])
        yaw0 = self._yaw_world(action[:, LAYOUT.yaw(0)], 0)
        yaw1 = self._yaw_world(action[:, LAYOUT.yaw(1)], 1)
        if self.pick_bins > 1:
            at = self._yaw_at(yaw_logits, pick_pix)
            loss = loss + F.cross_entropy(at, self._pick_bin(yaw0))
        place = self._place_logits(key, query, pick_pix)
        k = self._place_bin(yaw1 - yaw0)
        target = (k * s + place_pix[:, 1]) * s + place_pix[:, 0]
        return loss + F.cross_entropy(place.reshape(b, -1), target)

    # --- inference ----------------------------------------------------------------------------
    @torch.no_grad()
    def predict(self, obs: dict, *, generator: torch.Generator | None = None,
                options: dict | None = None) -> PolicyOutput:
        """Deterministic (argmax); ``trace``: ``pick_px``, ``place_px`` ``(B, 2)`` (network
        pixels, column and row) and ``place_rotation_rad`` ``(B,)``."""
        self.eval()
        image_hr, background = self.obs_tensors(obs)
        pick_logits, yaw_logits, key, query = self._maps(image_hr, background)
        b, s = pick_logits.shape[0], self.frame.size
        i = pick_logits.reshape(b, -1).argmax(1)
        pick_pix = torch.stack([i % s, i // s], 1)
        yaw0 = self._pick_yaw_of_bin(self._yaw_at(yaw_logits, pick_pix).argmax(1))
        j = self._place_logits(key, query, pick_pix).reshape(b, -1).argmax(1)
        k, place_pix = j // (s * s), torch.stack([j % s, (j // s) % s], 1)
        theta = self._thetas()[k]

        action_n = torch.zeros(b, 12)
        action_n[:, LAYOUT.xy(0)] = self._xy_of(pick_pix, 0)
        action_n[:, LAYOUT.xy(1)] = self._xy_of(place_pix, 1)
        for c in range(len(LAYOUT.chains)):
            action_n[:, LAYOUT.offset(c) + 4:LAYOUT.offset(c) + 6] = self.rp_mean[c]
        world = self.space.denormalize(action_n.double().clamp(-1, 1).numpy())
        world[:, LAYOUT.yaw(0)] = yaw0.numpy()
        world[:, LAYOUT.yaw(1)] = (yaw0 + theta).numpy()
        heights = None
        if int(self.z_mode) == Z_HEIGHT:
            heights = self._heights_of(obs.get("depth_hr"), obs["image_hr"])
            if heights is None:
                raise ValueError("this Transporter was trained with z from the height map: "
                                 "the observation needs 'depth_hr' (or a depth image_hr)")
        for c, pix in enumerate((pick_pix, place_pix)):
            z = torch.full((b,), float(self.z_value[c]), dtype=torch.float64)
            if heights is not None:
                z = z + self._height_at(heights, pix)
            world[:, LAYOUT.offset(c) + 2] = z.numpy()
        world = np.clip(self.space.wrap(world), self.space.low, self.space.high)
        trace = {"pick_px": pick_pix.numpy(), "place_px": place_pix.numpy(),
                 "place_rotation_rad": theta.numpy()}
        return PolicyOutput(world, trace)
