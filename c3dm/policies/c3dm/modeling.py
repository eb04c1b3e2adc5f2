"""C3DM and C3DM-Mask: fixation-while-denoising diffusion (paper algorithms 1 and 2).

The action is predicted as two chains, pick then place, each a 6-D pose with its own fixation
point (the pose's x, y). One encoder and one denoiser serve both chains: the denoiser also
sees a one-hot chain id and a condition pose (zeros for the pick; the pick pose for the place,
ground truth in training, the predicted pick at inference; in the global frame).

``chain_input`` says where the chain id goes. ``planes`` (default): also into the encoder, as
two constant image planes, so the view's embedding is the chain's own. With the id only at the
denoiser (``onehot``) the chains swapped on about half of the synthetic validation images (94
and 107 of 200 picks on the place target, seeds 0 and 1; position-only success 40 %): at the
whole-image steps the embedding holds both targets and a diffusion model can fit "either
target" as a two-mode posterior. Planes: 0 of 200 swapped, position-only 87.5 %, place 100 %.
One denoiser per chain, tried at commit 2b87248, lost the pick chain (0.5 % position-only)
and was removed.

Training (algorithm 1), per sample: t from the training-time law (``t_power``, ``t_min``,
``t_small``), eps ~ N(0, I), the noisy pose a_t = q(a_t | a_0) (with or without drift), the
fixation p = G pos(a_0), a jittered window around p of half-side s(t), the constrained context
cut from the cached high-res image (zoom) or the whole image masked outside the window (mask);
for zoom the noisy pose's x, y are re-expressed in the window's frame; ``noise_draws`` noisy
poses share each encoded view; the loss is the MSE between eps_theta and eps, which stays in
the global frame.

Inference (algorithm 2, fDDP): a_T ~ U(bounds) (no drift; N(0, I) with drift), then for each
of ``timesteps`` evenly spaced times: constrain around the last fixation point, encode,
predict the noise, estimate a_0, take its x, y as the next fixation point, re-noise to the
next time with fresh noise. Returns a_0 and the trace.

Feature-space zoom (``zoom_space: features``, not in the paper; default off): the whole image is
resampled to ``feature_size`` pixels and passed through the encoder's convolutions once per
chain (the chain planes included), and each step cuts its window from that feature map
(bilinear, like the pixel window) at the cells a ``size`` px view would give, then runs only
the encoder's MLP. The view is then not strictly constrained: a feature cell's receptive field
reaches outside the window. Its measured cost and success: ``docs/speed.md``.

Every setting, its default and the measurement that chose it: ``docs/method.md``; the settings
themselves: :mod:`c3dm.policies.c3dm.configuration`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from c3dm import context as ctx
from c3dm.diffusion import (
    add_noise,
    inference_times,
    predict_a0,
    sample_train_times,
    timestep_encoding,
)
from c3dm.frames import LAYOUT
from c3dm.nets import SkipMLP
from c3dm.policies.base import Policy, PolicyOutput, timesteps_of
from c3dm.policies.c3dm.configuration import C3DMSettings

CHAINS = LAYOUT.chains


class C3DMPolicy(Policy):
    name = "c3dm"

    def __init__(self, space, frame, cfg: C3DMSettings, in_ch):
        super().__init__(space, frame, cfg, in_ch)
        d = self.pose_dim
        window = 3 if cfg.window_input else 0  # the window's centre and half-side
        self.denoiser = SkipMLP(cfg.embed + d + cfg.time_embed + len(CHAINS) + d + window, d,
                                cfg.hidden)
        # the noise's scale per latent pose dimension: yaw_noise on the periodic (yaw) ones
        per = self.latent_periodic[:d] | self.latent_periodic[d:]
        self.noise_scale = torch.where(per, cfg.yaw_noise, 1.0)
        self.loss_weight = torch.where(per, cfg.yaw_weight, 1.0)

    @staticmethod
    def extra_encoder_channels(cfg: C3DMSettings) -> int:
        return len(CHAINS) if cfg.chain_input == "planes" else 0

    # --- one denoiser evaluation ----------------------------------------------------------
    def _half(self, t: torch.Tensor) -> torch.Tensor:
        if self.cfg.constrain == "zoom":
            return ctx.zoom_half(t, self.cfg.zoom_ratio)
        return ctx.mask_half(t, self.cfg.mask_floor)

    def _whole(self, image_hr, background, rot_grid=None):
        """What the mask cuts from: the whole (rotated) image, resampled once per image (it is
        the same at every step and for each of its K copies); None for the zoom."""
        if self.cfg.constrain == "mask":
            return self.whole_image(image_hr, background, rot_grid)
        return None

    def _context(self, image_hr, background, c, half, rot_grid, whole=None):
        """Constrained observation (B, C, S, S), normalised: the zoom's window of
        ``image_hr``, or the mask over ``whole`` (:meth:`_whole`)."""
        if self.cfg.constrain == "zoom":
            img = ctx.sample_window(image_hr, background, c, half, self.frame.size, rot_grid,
                                    self.cfg.supersample)
        else:
            img = ctx.apply_mask(whole, background, c, half)
        return self.normalise_image(img)

    def _with_chain(self, img, chain):
        """With ``chain_input: planes`` the chain id enters the encoder as image planes."""
        if self.cfg.chain_input == "planes":
            planes = F.one_hot(chain, len(CHAINS)).float()[:, :, None, None]
            img = torch.cat([img, planes.expand(-1, -1, *img.shape[2:])], 1)
        return img

    def _embed(self, img, chain):
        """The view's embedding ``(B, embed)``."""
        return self.encoder(self._with_chain(img, chain))

    # --- feature-space zoom (zoom_space: features) ----------------------------------------
    def _feature_map(self, image_hr, background, chain, rot_grid):
        """The whole (rotated) image at ``feature_size``, through the encoder's convolutions
        once: ``(B, C, F/16, F/16)``."""
        b = image_hr.shape[0]
        img = ctx.sample_window(image_hr, background, torch.zeros(b, 2), torch.ones(b),
                                self.cfg.feature_size, rot_grid, self.cfg.supersample)
        return self.encoder.features(self._with_chain(self.normalise_image(img), chain))

    def _feature_embed(self, fmap, c, half):
        """The window ``(c, half)`` cut from the feature map (bilinear, ``supersample`` samples
        per output cell, averaged) at the cells a ``frame.size`` view would give, then the
        encoder's MLP: ``(B, embed)``."""
        s = self.cfg.supersample
        n = self.frame.size // 16 * s
        theta = ctx.window_matrix(c.to(fmap.dtype), half.to(fmap.dtype))[:, :2]
        grid = F.affine_grid(theta, (fmap.shape[0], 1, n, n), align_corners=False)
        win = F.grid_sample(fmap, grid, mode="bilinear", padding_mode="border",
                            align_corners=False)
        return self.encoder.mlp(F.avg_pool2d(win, s) if s > 1 else win)

    def _denoise(self, emb, a_t, t, chain, cond, g, c, half):
        """eps_theta in the global frame; the noisy pose goes in in the window's frame (zoom)."""
        a_in = a_t
        if self.cfg.constrain == "zoom":
            a_in = torch.cat([ctx.xy_global_to_window(a_t[:, :2], g, c, half), a_t[:, 2:]], 1)
        parts = [emb, a_in, timestep_encoding(t, self.cfg.time_embed),
                 F.one_hot(chain, len(CHAINS)).float(), cond]
        if self.cfg.window_input:
            parts.append(torch.cat([c, half[:, None]], 1))
        return self.denoiser(torch.cat(parts, 1))

    # --- training ---------------------------------------------------------------------------
    def compute_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        rot, action = self.augment(batch["action"], generator)
        k = self.cfg.noisy_samples
        image_hr, background = batch["image_hr"], batch["background"]
        features = self.cfg.zoom_space == "features"
        if features:  # one chain per image, its feature map shared by the image's K copies
            chain = torch.randint(0, len(CHAINS), (action.shape[0],), generator=generator)
            fmap = self._feature_map(image_hr, background, chain, rot)
        whole = self._whole(image_hr, background, rot)
        if k > 1:  # K copies of each image (at K = 1 no copy of the high-res batch)
            idx = torch.arange(action.shape[0]).repeat_interleave(k)
            action = action[idx]
            if features:
                fmap, chain = fmap[idx], chain[idx]
            elif whole is not None:
                whole, background = whole[idx], background[idx]
            else:
                image_hr, background = image_hr[idx], background[idx]
                rot = None if rot is None else rot[idx]
        n = action.shape[0]
        if not features:
            chain = torch.randint(0, len(CHAINS), (n,), generator=generator)
        poses = self.action_latent(action).view(n, len(CHAINS), self.pose_dim)
        a0 = poses[torch.arange(n), chain]
        cond = torch.where(chain[:, None] == 1, poses[:, 0], torch.zeros_like(a0))
        t = sample_train_times(n, generator, self.cfg.t_power, self.cfg.t_min, self.cfg.t_small,
                               self.cfg.t_small_max)
        g = self.g_from_a[chain]
        p = ctx.affine(g, a0[:, :2])
        half = self._half(t)
        offset = ctx.jitter(t, half, self.cfg.jitter0, self.cfg.jitter1, generator,
                            self.cfg.jitter_max)
        c = ctx.window_centre(p, half, offset)
        if features:
            emb = self._feature_embed(fmap, c, half)
        else:
            emb = self._embed(self._context(image_hr, background, c, half, rot, whole), chain)
        # noise_draws noisy poses per view: the window depends on a_0 and t, not on the
        # noise, so they share one encoder pass
        m = self.cfg.noise_draws
        rep = torch.arange(n).repeat(m)
        eps = torch.randn(n * m, self.pose_dim, generator=generator)
        a_t = add_noise(a0[rep], eps * self.noise_scale, t[rep], self.cfg.drift,
                        self.cfg.schedule)
        eps_hat = self._denoise(emb[rep], a_t, t[rep], chain[rep], cond[rep], g[rep], c[rep],
                                half[rep])
        return ((eps_hat - eps).pow(2) * self.loss_weight).mean()

    # --- inference --------------------------------------------------------------------------
    @torch.no_grad()
    def predict(self, obs: dict, *, generator: torch.Generator | None = None,
                options: dict | None = None) -> PolicyOutput:
        """``options["views"]`` adds to the trace, per chain, the constrained observation each
        step saw: ``view (steps, B, C, S, S)`` in [0, 1] (RGB) or metres (height map)."""
        self.eval()
        views = bool((options or {}).get("views"))
        image_hr, background = self.obs_tensors(obs)
        b = image_hr.shape[0]
        times = inference_times(timesteps_of(options))
        poses, trace = [], {}
        d = self.pose_dim
        cond = torch.zeros(b, d)
        whole = self._whole(image_hr, background)
        for k, name in enumerate(CHAINS):
            chain = torch.full((b,), k, dtype=torch.long)
            g = self.g_from_a[k]
            if self.cfg.drift:
                a_t = torch.randn(b, d, generator=generator) * self.noise_scale
            else:
                a_t = torch.rand(b, d, generator=generator) * 2 - 1
            p = ctx.affine(g[None], a_t[:, :2].clamp(-1, 1))
            steps = {"t": [], "fixation_px": [], "window_centre_px": [], "window_half": [],
                     "a_t": [], "a0_hat": [], "view": []}
            fmap = (self._feature_map(image_hr, background, chain, None)
                    if self.cfg.zoom_space == "features" else None)
            for i in range(len(times) - 1):
                t, t_next = times[i].expand(b), times[i + 1].expand(b)
                half = self._half(t)
                c = ctx.window_centre(p, half)
                if fmap is None:
                    img = self._context(image_hr, background, c, half, None, whole)
                    emb = self._embed(img, chain)
                else:
                    emb = self._feature_embed(fmap, c, half)
                    # the strip shows the pixels the window covers
                    img = self._context(image_hr, background, c, half, None) if views else None
                eps_hat = self._denoise(emb, a_t, t, chain, cond, g, c, half)
                if views:
                    steps["view"].append(img * self.img_std[None, :, None, None]
                                         + self.img_mean[None, :, None, None])
                a0 = predict_a0(a_t, eps_hat * self.noise_scale, t, self.cfg.drift,
                                self.cfg.schedule)
                for key, val in (("t", t[:1]), ("fixation_px", p), ("window_centre_px", c),
                                 ("window_half", half), ("a_t", a_t), ("a0_hat", a0)):
                    steps[key].append(val)
                p = ctx.affine(g[None], a0[:, :2])
                noise = torch.randn(b, d, generator=generator) * self.noise_scale
                a_t = add_noise(a0, noise, t_next, self.cfg.drift, self.cfg.schedule)
            poses.append(a0)
            cond = a0
            trace[name] = {key: torch.stack(v).numpy() for key, v in steps.items() if v}
            size = self.frame.size
            for key in ("fixation_px", "window_centre_px"):
                trace[name][key] = ctx.grid_to_pixel(torch.as_tensor(trace[name][key]),
                                                     size).numpy()
            trace[name]["t"] = trace[name]["t"][:, 0]
        action = self.to_world(self.action_from_latent(torch.cat(poses, 1)))
        return PolicyOutput(action, trace)

